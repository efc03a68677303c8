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


def test_snapshots_wait_for_their_minimum_interval(synth_root, tmp_path, monkeypatch):
    """``run.snapshot_min_s``: with 0 a snapshot follows every ``snapshot_every`` keyframes; with a
    long interval a short run writes none (and its outputs are the same)."""
    from dsnvo.pipeline import run as run_mod

    root, names = synth_root
    calls = []
    real = run_mod.save_snapshot
    monkeypatch.setattr(run_mod, "save_snapshot", lambda path, state: (calls.append(path), real(path, state)))
    outs = {}
    for min_s in (0, 3600):
        calls.clear()
        out = tmp_path / f"s{min_s}"
        assert main(["run", "--seq", names[1], "--data", str(root), "--depth", "gt", "--out", str(out), "--quiet",
                     "--set", "run.snapshot_every=1", "--set", f"run.snapshot_min_s={min_s}"]) == 0
        outs[min_s] = (len(calls), (out / names[1] / "gt-ba-s0" / "trajectory.kitti.txt").read_bytes())
    assert outs[0][0] >= 2 and outs[3600][0] == 0
    assert outs[0][1] == outs[3600][1]
    assert main(["run", "--seq", names[1], "--data", str(root), "--depth", "gt", "--out", str(tmp_path / "bad"),
                 "--quiet", "--set", "run.snapshot_min_s=-1"]) != 0


def test_standby_klt_started_from_the_read_ahead_changes_nothing(synth_root, tmp_path, monkeypatch):
    """Without depth the standby's KLT into the next frame starts from the read-ahead while this frame
    is still processed (``SemiDirectVO.peek_next``); the run is byte-identical to one read in line."""
    from dsnvo.frontend import two_view as initializer

    root, names = synth_root
    started, klts = [], []
    real = initializer.TwoViewInitialiser.prefetch
    monkeypatch.setattr(initializer.TwoViewInitialiser, "prefetch",
                        lambda self, image, index: (started.append(index), real(self, image, index)))
    real_klt = initializer._klt
    monkeypatch.setattr(initializer, "_klt", lambda *a: (klts.append(1), real_klt(*a))[1])
    runs = {}
    for pf in (0, 3):
        started.clear()
        klts.clear()
        out = tmp_path / f"p{pf}"
        assert main(["run", "--seq", names[1], "--data", str(root), "--depth", "none", "--out", str(out), "--quiet",
                     "--frames", "0:60", "--set", f"run.prefetch={pf}",
                     "--set", "frontend.mono_standby_below=100000"]) == 0  # the standby runs at every frame
        runs[pf] = (list(started), out / names[1] / "none-ba-s0", len(klts))
    # with read-ahead most frames' KLT is asked for twice (early, then by the frame itself), and
    # computed once: the frame finds the early one running and its result is taken
    assert len(runs[3][0]) > len(runs[0][0]) + 5
    assert runs[3][2] == runs[0][2] > 5
    for f in ("trajectory.kitti.txt", "keyframes.kitti.txt", "map.ply"):
        assert (runs[0][1] / f).read_bytes() == (runs[3][1] / f).read_bytes(), f
