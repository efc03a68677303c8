"""``run.prefetch``: frames read ahead in a thread, in order, with the reader's errors at their frame."""

from __future__ import annotations

import threading

import pytest

from dsnvo.cli import main
from dsnvo.pipeline.prefetch import Prefetcher, read_ahead


def test_prefetcher_keeps_order_and_raises_where_the_reader_failed():
    assert list(Prefetcher(range(100), depth=3)) == list(range(100))

    def items():
        yield from range(5)
        raise ValueError("frame 5: broken file")

    it = Prefetcher(items(), depth=2)
    assert [next(it) for _ in range(5)] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="frame 5"):
        next(it)
    with pytest.raises(StopIteration):
        next(it)
    assert not isinstance(read_ahead([1, 2], 0), Prefetcher) and list(read_ahead([1, 2], 0)) == [1, 2]


def test_prefetcher_close_stops_the_reader():
    produced = []

    def items():
        for i in range(10_000):
            produced.append(i)
            yield i

    it = Prefetcher(items(), depth=2)
    assert next(it) == 0
    it.close()
    assert not any(t.name == "dsnvo-prefetch" and t.is_alive() for t in threading.enumerate())
    assert len(produced) < 10  # it stopped reading ahead, at most the queue's depth beyond the consumer


def test_run_with_and_without_read_ahead_is_identical(synth_root, tmp_path):
    root, names = synth_root
    for pf in (0, 3):
        assert main(["run", "--seq", names[1], "--data", str(root), "--depth", "gt", "--out", str(tmp_path / f"p{pf}"),
                     "--quiet", "--set", f"run.prefetch={pf}"]) == 0
    a, b = (tmp_path / f"p{pf}" / names[1] / "gt-ba-s0" for pf in (0, 3))
    for f in ("trajectory.kitti.txt", "keyframes.kitti.txt", "map.ply"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert main(["run", "--seq", names[1], "--data", str(root), "--depth", "gt", "--out", str(tmp_path / "bad"),
                 "--quiet", "--set", "run.prefetch=-1"]) != 0
