"""Typed results serialise to the JSON the pipeline has always written, keys in the same order."""

from __future__ import annotations

import dataclasses
import json

import pytest

from dsnvo.pipeline import Cell, CellResult, CompareResult, EvalReport, MethodSummary, RunMetrics


def _eval_dict(failed=False):
    # the key order of dsnvo.eval.metrics.evaluate
    return {"ate": {"rmse": 0.5, "scale": 1.02}, "rpe": {"trans_rmse": 0.1}, "kitti": {"t_rel": 2.5, "r_rel": 0.8},
            "scale_drift": {"scale": 1.01}, "scale": 1.01, "n_gt": 10, "n_est": 10, "n_matched": 10,
            "tracked_fraction": 1.0, "failed": failed, "align": "sim3", "notes": []}


def _metrics_dict():
    return {"sequence": "06", "frames": 10, "frame_range": [0, 10], "keyframes": 3, "depth": "none", "ba_enabled": True,
            "seed": 0, "tracked_fraction": 1.0, "initializing_frames": 1, "lost_frames": 0, "dropped_frames": 0,
            "new_maps": 0, "relocalized": 0, "map_points": 100,
            "timing_ms_per_frame": {"read": 1.0, "depth": 0.0, "frontend": 5.0, "ba": 2.0},
            "fps": {"frontend": 200.0, "total": 125.0}, "wall_s": 0.1, "ba": {"runs": 2, "mean_final_px": 0.7},
            "notes": ["a note"], "dsnvo_version": "0.1.0", "eval": _eval_dict(), "eval_ba": _eval_dict(),
            "ate_se3": {"rmse": 0.6}, "viz": {"report": {"path": "r.html", "bytes": 1}}}


def test_run_metrics_round_trip_keeps_keys_and_order():
    d = _metrics_dict()
    m = RunMetrics.from_json(json.loads(json.dumps(d)))
    assert json.dumps(m.to_json()) == json.dumps(d)
    assert m.ate_rmse == 0.5 and m.eval.t_rel == 2.5 and m.eval.r_rel == 0.8 and m.eval.ate_scale == 1.02
    assert m.ate_keyframes is None and "ate_keyframes" not in m.to_json()


def test_failed_and_impossible_evaluations():
    failed = EvalReport.from_json(_eval_dict(failed=True))
    assert failed.ate_rmse is None and failed.t_rel == 2.5  # t_rel is still reported for a failed run
    imp = EvalReport.impossible("no pose")
    assert imp.to_json() == {"failed": True, "error": "no pose"}
    assert EvalReport.from_json({"failed": True, "error": "no pose"}).error == "no pose"
    assert EvalReport.from_json({}) is None


def test_cell_result_json_forms():
    c = Cell("06", "none", True, 1)
    assert c.method == "none + BA" and c.name() == "none-ba-r1"
    ok = CellResult.from_metrics(c, RunMetrics.from_json(_metrics_dict()), "/x", reused=True)
    assert list(ok.to_json()) == ["cell", "failed", "reused", "ate", "scale", "tracked", "t_rel", "r_rel", "ate_se3",
                                  "ate_ba", "run_dir"]
    assert ok.to_json()["cell"] == dataclasses.asdict(c) and ok.ate == 0.5 and ok.scale == 1.02 and ok.ate_se3 == 0.6
    assert ok.ate_ba == 0.5  # eval_ba is the same evaluation here
    err = CellResult(cell=c, failed=True, error="bad")
    assert list(err.to_json()) == ["cell", "failed", "error", "reused"]
    crash = CellResult(cell=c, failed=True, error="ValueError: x", traceback="tb")
    assert list(crash.to_json()) == ["cell", "failed", "reused", "error", "traceback"]
    no_gt = dict(_metrics_dict())
    del no_gt["eval"]
    assert CellResult.from_metrics(c, RunMetrics.from_json(no_gt), "/x", reused=False).failed


def test_compare_result_rows_and_median_run():
    res = CompareResult(seqs=["06", "07"], methods=["none", "gt"], cells=[],
                        summaries=[MethodSummary("06", "none", ate=1.0, median_run="/r/06"), MethodSummary("06", "gt"),
                                   MethodSummary("07", "none", ate=2.0), MethodSummary("07", "gt", ate=0.5)])
    assert res.ate == {"06": {"none": 1.0, "gt": None}, "07": {"none": 2.0, "gt": 0.5}}
    assert res.median_run("06", "none") == "/r/06" and res.median_run("06", "gt") is None
    assert res.median_run("99", "none") is None and res.reused == 0


def test_train_parser_defaults_are_train_config_defaults():
    """One source of truth: every ``dsnvo train`` default is TrainOptions's; --workers is gone."""
    from dsnvo.cli import build_parser
    from dsnvo.cli.depth import train_config_from_args
    from dsnvo.depth.train.config import TrainOptions

    args = build_parser().parse_args(["train", "--data", "D", "--out", "O"])
    cfg = train_config_from_args(args)
    ref = TrainOptions(data="D", out="O")
    for f in dataclasses.fields(TrainOptions):
        if f.name != "command":
            assert getattr(cfg, f.name) == getattr(ref, f.name), f.name
    assert cfg.command.startswith("dsnvo train ") and "--workers" not in cfg.command
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--data", "D", "--out", "O", "--workers", "2"])
