"""Frames read ahead in a background thread (``run.prefetch``).

Reading a KITTI frame (PNG decode of one or two 1241x376 images, ~4-9 ms) is
I/O and OpenCV work that releases the GIL, so a reader thread overlaps it with
tracking on the other core. The frames arrive in the reader's order, unchanged,
so a run with read-ahead is byte-identical to one without. An exception raised
by the reader reaches the consumer at the frame where it happened.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator

_END = object()


class Prefetcher(Iterator):
    """Iterate over ``items`` with up to ``depth`` of them produced ahead by a daemon thread.

    Parameters
    ----------
    items : the iterable to read ahead (e.g. ``KittiOdometry.iter_frames()``).
    depth : how many items may wait in the queue (>= 1).

    ``close()`` stops the thread after the item it is producing (the run calls it
    when its frame loop ends, also on an error); the thread is a daemon, so an
    abandoned iterator never keeps the process alive.
    """

    def __init__(self, items: Iterable, depth: int = 2):
        self._q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._produce, args=(iter(items),), daemon=True, name="dsnvo-prefetch")
        self._thread.start()

    def _put(self, x) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(x, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self, it: Iterator) -> None:
        try:
            for x in it:
                if not self._put((x, None)):
                    return
        except BaseException as e:  # handed to the consumer, raised there
            self._put((_END, e))
            return
        self._put((_END, None))

    def __next__(self):
        if self._done:
            raise StopIteration
        x, err = self._q.get()
        if x is _END:
            self._done = True
            self._thread.join()
            if err is not None:
                raise err
            raise StopIteration
        return x

    def peek(self):
        """The next item if the reader has produced it already, else None (never blocks; an item
        that is the end of the stream or the reader's error is not shown)."""
        with self._q.mutex:
            if not self._q.queue:
                return None
            x, err = self._q.queue[0]
        return None if x is _END or err is not None else x

    def close(self) -> None:
        """Stop reading ahead (the thread ends after its current item)."""
        self._done = True
        self._stop.set()
        self._thread.join(timeout=5.0)


def read_ahead(items: Iterable, depth: int) -> Iterator:
    """``items`` itself when ``depth <= 0``, else a :class:`Prefetcher` over it."""
    return iter(items) if depth <= 0 else Prefetcher(items, depth)
