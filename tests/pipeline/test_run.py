"""End to end: `dsnvo run` writes every output, agrees with `dsnvo eval`, reproduces and resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dsnvo.cli import main

OUTPUTS = ["trajectory.kitti.txt", "trajectory.tum.txt", "frames.csv", "keyframes.kitti.txt", "keyframes.tum.txt",
           "metrics.json", "trajectory.png", "map.ply", "config.toml", "meta.json"]


def _run_dir(out: Path, seq: str, name: str) -> Path:
    return out / seq / name


@pytest.fixture(scope="module")
def gt_run(synth_root, tmp_path_factory):
    root, names = synth_root
    out = tmp_path_factory.mktemp("runs")
    code = main(["run", "--seq", names[0], "--data", str(root), "--depth", "gt", "--out", str(out), "--quiet"])
    assert code == 0
    return root, names[0], out, _run_dir(out, names[0], "gt-ba-s0")


def test_run_writes_every_output(gt_run):
    root, seq, out, rd = gt_run
    for f in OUTPUTS:
        assert (rd / f).is_file() and (rd / f).stat().st_size > 0, f
    m = json.loads((rd / "metrics.json").read_text())
    assert m["frames"] == 40 and m["tracked_fraction"] == 1.0
    assert m["keyframes"] >= 2 and m["map_points"] > 0
    for k in ("ate", "rpe", "kitti", "scale"):
        assert k in m["eval"]
    assert set(m["timing_ms_per_frame"]) == {"read", "depth", "frontend", "ba"}
    assert m["fps"]["frontend"] > 0
    meta = json.loads((rd / "meta.json").read_text())
    assert meta["dsnvo_version"] and {"numpy", "gtsam", "torch"} <= set(meta["packages"])
    # the notes name what the defaults resolved to for this 480x144 gt run
    resolved = [n for n in m["notes"] if n.startswith("front end options resolved")]
    assert len(resolved) == 1 and "grid_size 0 -> 20" in resolved[0], m["notes"]
    assert "first_map 'learned' -> 'depth'" in resolved[0] and "ba_prior_range_provider 'learned' -> 'never'" in resolved[0]
    lines = (rd / "trajectory.kitti.txt").read_text().splitlines()
    assert len(lines) == 40 and all(len(l.split()) == 12 for l in lines)


def test_metrics_agree_with_dsnvo_eval_on_the_written_trajectory(gt_run, capsys):
    root, seq, out, rd = gt_run
    m = json.loads((rd / "metrics.json").read_text())
    js = rd / "eval.json"
    assert main(["eval", "--gt", str(root / "poses" / f"{seq}.txt"), "--est", str(rd / "trajectory.kitti.txt"),
                 "--json", str(js)]) == 0
    ev = json.loads(js.read_text())
    rmse = ev["ate"]["rmse"] if "ate" in ev else ev["eval"]["ate"]["rmse"]
    assert rmse == pytest.approx(m["eval"]["ate"]["rmse"], rel=1e-6, abs=1e-9)


def test_gt_depth_run_has_metric_scale(gt_run):
    root, seq, out, rd = gt_run
    m = json.loads((rd / "metrics.json").read_text())
    # measured at de806b1 on this 40-frame, 32.1 m sequence: ATE SE3 0.272 m, Sim3 scale 0.9718
    # (ground-truth depth, yet 2.8 % short); bounds 2x the error and 2x |1 - scale|
    # (was: SE3 < 5 % of an assumed 40 m path, scale +-0.1)
    assert m["ate_se3"]["rmse"] <= 2 * 0.272, m["ate_se3"]["rmse"]
    assert abs(m["eval"]["ate"]["scale"] - 1.0) <= 2 * 0.0282, m["eval"]["ate"]["scale"]


def test_same_config_and_seed_give_byte_identical_trajectory(gt_run, tmp_path):
    root, seq, out, rd = gt_run
    assert main(["run", "--seq", seq, "--config", str(rd / "config.toml"), "--out", str(tmp_path), "--quiet"]) == 0
    again = _run_dir(tmp_path, seq, "gt-ba-s0")
    for f in ("trajectory.kitti.txt", "trajectory.tum.txt", "keyframes.kitti.txt"):
        assert (again / f).read_bytes() == (rd / f).read_bytes(), f


def test_resume_after_sigkill_equals_uninterrupted_run(gt_run, tmp_path):
    root, seq, out, rd = gt_run
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "dsnvo", "run", "--seq", seq, "--data", str(root), "--depth", "gt", "--out",
           str(tmp_path), "--quiet", "--set", "run.snapshot_every=1", "--set", "run.snapshot_min_s=0"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    run = _run_dir(tmp_path, seq, "gt-ba-s0")
    snap = run / "state" / "snapshot.pkl"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        rows = (run / "frames.csv").read_text().count("\n") - 1 if (run / "frames.csv").exists() else 0
        if snap.exists() and rows >= 15:
            break
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.fail(f"run finished before it could be killed: {proc.stderr.read().decode()[-500:]}")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run / "metrics.json").exists()
    partial = (run / "trajectory.kitti.txt").read_text().splitlines()
    assert 0 < len(partial) < 40
    r = subprocess.run(cmd + ["--resume"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads((run / "meta.json").read_text())["resumed"] is True
    for f in ("trajectory.kitti.txt", "trajectory.tum.txt", "keyframes.kitti.txt"):
        assert (run / f).read_bytes() == (rd / f).read_bytes(), f


def test_kitti06_clip_with_stereo_depth(kitti_root, tmp_path):
    """``dsnvo run --depth stereo`` (BA on) on the 51-frame, 59.9 m real clip. Measured at de806b1
    (idle machine): 51/51 tracked, no new map; ATE Sim3 0.0234 m, scale 0.9844, ATE SE3 0.280 m,
    t_rel 0.714 %; after BA Sim3 0.0233 m. Bounds: 2x each error (scale: 2x its distance from 1)."""
    code = main(["run", "--seq", "06", "--data", str(kitti_root), "--depth", "stereo", "--out", str(tmp_path),
                 "--quiet"])
    assert code == 0
    rd = _run_dir(tmp_path, "06", "stereo-ba-s0")
    for f in OUTPUTS:
        assert (rd / f).is_file(), f
    m = json.loads((rd / "metrics.json").read_text())
    assert m["frames"] == 51
    assert m["tracked_fraction"] == 1.0 and m["new_maps"] == 0  # measured 51/51, 0 new maps
    ev = m["eval"]
    assert ev["ate"]["align"] == "sim3" and ev["ate"]["n"] == 51
    assert ev["ate"]["rmse"] <= 2 * 0.0234, ev["ate"]["rmse"]  # measured 0.0234 m; bound 2x
    assert abs(ev["ate"]["scale"] - 1.0) <= 2 * 0.0156, ev["ate"]["scale"]  # measured 0.9844; bound 2x |1 - s|
    assert m["ate_se3"]["rmse"] <= 2 * 0.280, m["ate_se3"]["rmse"]  # measured 0.280 m; bound 2x
    assert ev["kitti"]["t_rel"] <= 2 * 0.714, ev["kitti"]["t_rel"]  # measured 0.714 %; bound 2x
    assert m["eval_ba"]["ate"]["rmse"] <= 2 * 0.0233, m["eval_ba"]["ate"]["rmse"]  # measured 0.0233 m; bound 2x
    est = np.loadtxt(rd / "trajectory.kitti.txt")
    assert est.shape == (51, 12) and np.isfinite(est).all()


def test_map_ply_round_trips_through_open3d_also_when_empty(tmp_path):
    import open3d as o3d

    from dsnvo.pipeline import write_map

    pts = np.random.default_rng(0).normal(size=(50, 3))
    write_map(tmp_path / "m.ply", pts)
    back = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "m.ply")).points)
    np.testing.assert_allclose(back, pts)
    write_map(tmp_path / "e.ply", np.zeros((0, 3)))
    assert len(o3d.io.read_point_cloud(str(tmp_path / "e.ply")).points) == 0


def test_run_seed_reaches_ransac_of_none_runs(synth_root, tmp_path):
    """The run seed reaches the two-view initialisation's RANSAC: two ``none`` runs with different
    seeds differ, two with the same seed are byte-identical (``gt`` runs have no random draw)."""
    root, names = synth_root
    traj = {}
    for seed, name in ((0, "a"), (0, "b"), (7, "c")):
        assert main(["run", "--seq", names[1], "--data", str(root), "--depth", "none", "--no-ba", "--seed", str(seed),
                     "--name", name, "--out", str(tmp_path), "--quiet"]) == 0
        traj[name] = (tmp_path / names[1] / name / "trajectory.kitti.txt").read_bytes()
    assert traj["a"] == traj["b"]
    assert traj["a"] != traj["c"]


def test_preset_paper_layers_under_flags_and_set():
    """``--preset paper`` (the alias of ``cnn-svo``): CNN-SVO's parameters and no BA depth priors;
    --set still wins."""
    from dsnvo.cli import build_parser
    from dsnvo.cli.pipeline import config_from_args

    args = build_parser().parse_args(["run", "--seq", "07", "--preset", "paper", "--set", "frontend.max_features=150"])
    cfg = config_from_args(args)
    assert cfg.backend.depth_priors is False and cfg.backend.window == 5
    assert cfg.frontend.kf_min_dist == 0.01 and cfg.frontend.corner_score == "shi_tomasi"
    assert cfg.frontend.corner_min_score == 30.0 and cfg.frontend.corner_n_levels == 4
    assert cfg.frontend.align_max_level == 4 and cfg.frontend.first_map == "depth"
    assert cfg.frontend.max_features == 150  # --set over the preset
    plain = config_from_args(build_parser().parse_args(["run", "--seq", "07"]))
    assert plain.backend.depth_priors is True and plain.frontend.kf_min_dist != 0.01


def test_standby_with_depth_learned_is_resolved_per_provider():
    """``frontend.standby_with_depth = "learned"``: on for network depth, off for metric sensors;
    explicit values pass through unchanged."""
    from dsnvo.pipeline import PipelineOptions
    from dsnvo.pipeline.run import frontend_options

    cfg = PipelineOptions()
    assert cfg.frontend.standby_with_depth == "never"  # the default: measured worse on 07 and a 4 km drive
    cfg.frontend.standby_with_depth = "learned"
    for spec, want in (("dsn", "always"), ("dsn:/x/model.pt,engine=torch", "always"), ("torchscript:/x.pt", "always"),
                       ("folder:/d", "always"), ("stereo,scale=0.5", "never"), ("gt", "never"), ("none", "never")):
        cfg.depth.provider = spec
        assert frontend_options(cfg).standby_with_depth == want, spec
    cfg.frontend.standby_with_depth = "always"
    cfg.depth.provider = "stereo"
    assert frontend_options(cfg).standby_with_depth == "always"
    # first_map = "learned": the CNN-SVO two-view first map for network depth only
    assert PipelineOptions().frontend.first_map == "learned"  # the default: measured better on 06, sim04, sim05
    for spec, want in (("dsn", "two_view"), ("torchscript:/x.pt", "two_view"), ("folder:/d", "two_view"),
                       ("stereo", "depth"), ("gt", "depth"), ("none", "depth")):
        cfg.depth.provider = spec
        o = frontend_options(cfg)
        assert (o.first_map, o.standby_with_depth) == (want, "always"), spec
    # init_ransac_method = "learned": USAC for the two-view maps of network depth only
    assert PipelineOptions().frontend.init_ransac_method == "learned"
    for spec, want in (("dsn", "usac_accurate"), ("folder:/d", "usac_accurate"), ("stereo", "ransac"),
                       ("gt", "ransac"), ("none", "ransac")):
        cfg.depth.provider = spec
        assert frontend_options(cfg).init_ransac_method == want, spec
    cfg.frontend.init_ransac_method = "usac_accurate"
    cfg.depth.provider = "none"
    assert frontend_options(cfg).init_ransac_method == "usac_accurate"
    # ba_prior_range_provider = "learned": a network's own sigma and stereo's are range-weighted
    assert PipelineOptions().frontend.ba_prior_range_provider == "learned"
    for spec, want in (("dsn", "always"), ("torchscript:/x.pt", "always"), ("stereo", "always"),
                       ("stereo,corners=0", "always"), ("gt", "never"), ("none", "never")):
        cfg.depth.provider = spec
        assert frontend_options(cfg).ba_prior_range_provider == want, spec
    # ba_prior_mode = "learned": one scale prior per keyframe for a network's correlated errors,
    # independent per-point priors for stereo's
    assert PipelineOptions().frontend.ba_prior_mode == "learned"
    for spec, want in (("dsn", "keyframe"), ("onnx:/x.onnx", "keyframe"), ("stereo", "point"),
                       ("stereo,corners=0", "point"), ("lidar", "keyframe"), ("gt", "keyframe")):
        cfg.depth.provider = spec
        assert frontend_options(cfg).ba_prior_mode == want, spec


def test_mono_standby_mode_auto_is_resolved_by_the_backend():
    """``frontend.mono_standby_mode = "auto"`` (the default): the standby's points join the map
    with the keyframe BA on, the two-view map replaces it without; explicit values pass through."""
    from dsnvo.pipeline import PipelineOptions
    from dsnvo.pipeline.run import frontend_options

    cfg = PipelineOptions()
    assert cfg.frontend.mono_standby_mode == "auto"
    assert frontend_options(cfg).mono_standby_mode == "points"
    cfg.backend.enabled = False
    assert frontend_options(cfg).mono_standby_mode == "swap"
    cfg.frontend.mono_standby_mode = "points"
    assert frontend_options(cfg).mono_standby_mode == "points"
    assert cfg.frontend.mono_standby_mode == "points"  # the config itself is not changed


def test_strict_refuses_a_colour_network_on_a_grey_only_sequence(kitti_root, tmp_path, capsys):
    """A colour-trained checkpoint on KITTI 06 (no image_2): a warning in the notes by default,
    a one-line error naming the missing folder with ``--strict`` (exit code of a data error)."""
    from dsnvo.depth.net.checkpoint import model_meta, save_model
    from dsnvo.depth.net.dsn import build_dsn

    net = build_dsn("model1", 16)
    ckpt = save_model(tmp_path / "rgb.pt", net, model_meta(net, (64, 160), input_mode="rgb"))
    args = ["run", "--seq", "06", "--data", str(kitti_root), "--depth", f"dsn:{ckpt}", "--frames", "0:3",
            "--no-ba", "--out", str(tmp_path / "runs"), "--quiet"]
    assert main(args + ["--strict"]) != 0
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "image_2" in err and "missing" in err and "--strict" in err, err
    assert main(args) == 0
    notes = json.loads(next((tmp_path / "runs" / "06").glob("*/metrics.json")).read_text())["notes"]
    assert any("no image_2" in n for n in notes), notes
