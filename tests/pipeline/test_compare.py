"""`dsnvo compare`: cells, medians, reuse of finished cells, local pool and Ray."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dsnvo.pipeline import PipelineOptions, compare, parse_seqs


def test_parse_seqs():
    assert parse_seqs("00-03") == ["00", "01", "02", "03"]
    assert parse_seqs("06,07") == ["06", "07"]
    assert parse_seqs("sim00-sim02") == ["sim00", "sim01", "sim02"]


def _base(root):
    cfg = PipelineOptions()
    cfg.data.root = str(root)
    cfg.run.progress = False
    # 480x144 frames: a 20 px grid gives about the feature density of the default 30 px grid at
    # KITTI's 1241x376, as the front-end tests use. With 30 px only ~25 features are tracked, and
    # since WEAK keyframes no longer get unfiltered depth points (CNN-SVO) the S-curve's
    # gt run starts 1-2 new maps in 25 frames and its cell is reported failed.
    cfg.frontend.grid_size = 20
    return cfg


def _check_table(res, names, out):
    results = res.cells
    assert len(results) == 2 * 2 * 2
    for s in names:
        for meth in ("gt + BA", "none + BA"):
            ok = [r for r in results if r.cell.seq == s and r.cell.method == meth and not r.failed]
            if res.ate[s][meth] is not None:
                assert res.ate[s][meth] == pytest.approx(float(np.median([r.ate for r in ok])))
                assert res.median_run(s, meth) in {r.run_dir for r in results if r.cell.seq == s}
                # the after-BA table: the median of each run's trajectory_ba evaluation in its metrics.json
                after = [json.loads((Path(r.run_dir) / "metrics.json").read_text())["eval_ba"]["ate"]["rmse"] for r in ok]
                assert res.rows("ate_ba")[s][meth] == pytest.approx(float(np.median(after)))
    md = (out / "table_ate.md").read_text()
    assert "gt + BA" in md and "none + BA" in md and names[0] in md
    assert (out / "table_ate.csv").exists() and (out / "table_ate.tex").exists()
    assert "gt + BA" in (out / "table_ate_ba.md").read_text()
    assert (out / f"trajectories_{names[0]}.png").exists()


COMPARE_ARGS = dict(depths=["gt", "none"], runs=2, frames="0:25")


@pytest.fixture(scope="module")
def local_cmp(synth_root, tmp_path_factory):
    """The local-executor sweep (a pool of 2 processes), shared with the Ray test as its reference."""
    root, names = synth_root
    out = tmp_path_factory.mktemp("cmp_local")
    res = compare(_base(root), seqs=names, out=str(out), jobs=2, **COMPARE_ARGS)
    return res, out


def test_compare_local_then_reuse(synth_root, local_cmp):
    root, names = synth_root
    res, out = local_cmp
    _check_table(res, names, out)
    assert res.reused == 0
    # gt-depth cells must succeed: the table cell is a number, not "-".
    assert all(res.ate[s]["gt + BA"] is not None for s in names)
    again = compare(_base(root), seqs=names, out=str(out), jobs=1, **COMPARE_ARGS)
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


def test_compare_runs_the_classical_baseline(synth_root, tmp_path):
    """``classical`` in the depth list is the OpenCV baseline: one BA-off cell per run, a run folder
    of its own, a column of the table."""
    root, names = synth_root
    res = compare(_base(root), seqs=names[:1], depths=["classical"], ba_modes=[True, False], out=str(tmp_path),
                  runs=1, frames="0:15", jobs=1)
    (cell,) = res.cells
    assert cell.cell.depth == "classical" and not cell.cell.ba and cell.error is None
    assert cell.run_dir.endswith("classical-noba-r0")
    meta = json.loads((tmp_path / names[0] / "classical-noba-r0" / "metrics.json").read_text())
    assert meta["depth"] == "none"
    assert "classical" in (tmp_path / "table_ate.md").read_text()


def _cell_values(res) -> dict:
    """Per cell, everything compare reports except where it was written and whether it was reused."""
    return {(c.cell.seq, c.cell.depth, c.cell.ba, c.cell.run): (c.failed, c.ate, c.scale, c.tracked, c.t_rel, c.r_rel, c.error)
            for c in res.cells}


def test_compare_on_ray_local_instance(synth_root, local_cmp, tmp_path):
    """The same sweep on a local Ray instance gives exactly the local executor's values (same cells,
    same seeds: every metric and every trajectory byte-identical). Skipped only when Ray cannot start
    here; any error of the sweep itself fails the test."""
    ray = pytest.importorskip("ray", reason="ray not installed")
    root, names = synth_root
    out = tmp_path / "cmp_ray"
    try:
        res = compare(_base(root), seqs=names, out=str(out), executor="ray", jobs=2, **COMPARE_ARGS)
    except Exception as err:
        # was it Ray that could not start? the same init compare does, on its own
        if ray.is_initialized():
            ray.shutdown()
        try:
            ray.init(num_cpus=1, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
        except Exception as e:
            pytest.skip(f"Ray could not start a local instance here: {type(e).__name__}: {e}")
        ray.shutdown()
        raise err
    assert not ray.is_initialized()  # compare shut down the instance it started
    _check_table(res, names, out)
    ref, ref_out = local_cmp
    assert _cell_values(res) == _cell_values(ref)
    assert res.ate == ref.ate and res.scale == ref.scale and res.t_rel == ref.t_rel
    for c in res.cells:
        name = f"{c.cell.depth}-ba-r{c.cell.run}"
        assert (out / c.cell.seq / name / "trajectory.kitti.txt").read_bytes() == \
            (ref_out / c.cell.seq / name / "trajectory.kitti.txt").read_bytes(), name
