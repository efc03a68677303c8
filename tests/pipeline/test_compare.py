"""`dsnvo compare`: cells, medians, reuse of finished cells, local pool and Ray."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dsnvo.pipeline import PipelineConfig, compare, parse_seqs


def test_parse_seqs():
    assert parse_seqs("00-03") == ["00", "01", "02", "03"]
    assert parse_seqs("06,07") == ["06", "07"]
    assert parse_seqs("sim00-sim02") == ["sim00", "sim01", "sim02"]


def _base(root):
    cfg = PipelineConfig()
    cfg.data.root = str(root)
    cfg.run.progress = False
    # 480x144 frames: a 20 px grid gives about the feature density of the default 30 px grid at
    # KITTI's 1241x376, as the front-end tests use. With 30 px only ~25 features are tracked, and
    # since WEAK keyframes no longer get unfiltered depth points (issue 12, CNN-SVO) the S-curve's
    # gt run starts 1-2 new maps in 25 frames and its cell is reported failed.
    cfg.frontend.grid_size = 20
    return cfg


def _check_table(res, names, out):
    results = res.cells
    assert len(results) == 2 * 2 * 2
    for s in names:
        for meth in ("gt + BA", "none + BA"):
            vals = [r.ate for r in results if r.cell.seq == s and r.cell.method == meth and not r.failed]
            if res.ate[s][meth] is not None:
                assert res.ate[s][meth] == pytest.approx(float(np.median(vals)))
                assert res.median_run(s, meth) in {r.run_dir for r in results if r.cell.seq == s}
    md = (out / "table_ate.md").read_text()
    assert "gt + BA" in md and "none + BA" in md and names[0] in md
    assert (out / "table_ate.csv").exists() and (out / "table_ate.tex").exists()
    assert (out / f"trajectories_{names[0]}.png").exists()


def test_compare_local_then_reuse(synth_root, tmp_path):
    root, names = synth_root
    out = tmp_path / "cmp"
    res = compare(_base(root), seqs=names, depths=["gt", "none"], out=str(out), runs=2, frames="0:25", jobs=2)
    _check_table(res, names, out)
    assert res.reused == 0
    # gt-depth cells must succeed: the table cell is a number, not "-".
    assert all(res.ate[s]["gt + BA"] is not None for s in names)
    again = compare(_base(root), seqs=names, depths=["gt", "none"], out=str(out), runs=2, frames="0:25", jobs=1)
    assert again.reused == 8
    assert again.ate == res.ate


def test_compare_interrupted_sweep_completes_only_missing_cells(synth_root, tmp_path):
    root, names = synth_root
    out = tmp_path / "cmp"
    compare(_base(root), seqs=names[:1], depths=["gt"], out=str(out), runs=2, frames="0:20", jobs=1)
    # Simulate an interrupted sweep: one finished cell lost its metrics (killed before writing them).
    (out / names[0] / "gt-ba-r1" / "metrics.json").unlink()
    res = compare(_base(root), seqs=names[:1], depths=["gt"], out=str(out), runs=2, frames="0:20", jobs=1)
    assert res.reused == 1


def test_compare_on_ray_local_instance(synth_root, tmp_path):
    ray = pytest.importorskip("ray", reason="ray not installed")
    root, names = synth_root
    out = tmp_path / "cmp_ray"
    try:
        res = compare(_base(root), seqs=names, depths=["gt", "none"], out=str(out), runs=2, frames="0:25", executor="ray", jobs=2)
    except Exception as e:  # pragma: no cover - environment without a working Ray
        if "ray" in type(e).__module__.lower():
            pytest.skip(f"Ray could not start a local instance: {e}")
        raise
    _check_table(res, names, out)
    assert not ray.is_initialized()
