"""recording.rrd: written with --record and read back with Rerun's own Python API (rerun.chunk)."""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest

from dsnvo.cli import main

rr = pytest.importorskip("rerun", reason="rerun-sdk not installed (pip install 'dsnvo[viz]')")
chunk = pytest.importorskip("rerun.chunk", reason="this rerun-sdk has no rerun.chunk reader (needs >= 0.46)")


def read_back(path):
    """entity path -> list of (frame or None, record-batch row as dict)."""
    out = defaultdict(list)
    for ch in chunk.RrdReader(path).stream():
        rb = ch.to_record_batch()
        cols = rb.to_pylist()
        for row in cols:
            out[ch.entity_path].append((row.get("frame"), row))
    return out


def last_value(rows, column):
    rows = [r for r in rows if r[1].get(column) is not None]
    return max(rows, key=lambda r: -1 if r[0] is None else r[0])[1][column]


def test_recording_has_trajectory_map_and_series_with_the_right_counts(recorded_run):
    rd = recorded_run
    m = json.loads((rd / "metrics.json").read_text())
    ents = read_back(rd / "recording.rrd")
    n = m["frames"]
    # the camera pose on every frame, on the frame-index timeline
    cam = [f for f, r in ents["/world/camera"] if r.get("Transform3D:translation") is not None]
    assert sorted(cam) == list(range(n))
    # the estimated trajectory at the end: one strip through every frame's position
    strips = last_value(ents["/world/trajectory/estimate"], "LineStrips3D:strips")
    assert len(strips) == 1 and len(strips[0]) == n
    est = np.loadtxt(rd / "trajectory.kitti.txt").reshape(-1, 3, 4)[:, :, 3]
    assert np.allclose(np.array(strips[0]), est, atol=1e-3)
    # ground truth, Sim(3)-aligned onto the estimate at the end: as many points as GT poses
    gt = last_value(ents["/world/trajectory/gt"], "LineStrips3D:strips")
    assert len(gt) == 1 and len(gt[0]) == m["eval"]["n_gt"]
    # the converged map points at the end: as many as the run reports (and map.ply holds)
    pts = last_value(ents["/world/map"], "Points3D:positions")
    assert len(pts) == m["map_points"] > 0
    # keyframes as frusta: one 10-point strip (image rectangle + 4 edges to the apex) per keyframe
    kf = last_value(ents["/world/keyframes"], "LineStrips3D:strips")
    assert len(kf) == m["keyframes"] and all(len(s) == 10 for s in kf)
    # images, features coloured by status, depth (gt provider), scalar series
    assert any(r.get("EncodedImage:blob") is not None for _, r in ents["/world/camera/image"])
    assert any(r.get("Pinhole:image_from_camera") is not None for _, r in ents["/world/camera/image"])
    # features with every image (--record-images 3): frames 0, 3, 6, ...
    img_frames = sorted(f for f, r in ents["/world/camera/image"] if r.get("EncodedImage:blob") is not None)
    feat_frames = sorted(f for f, r in ents["/world/camera/image/features"] if r.get("Points2D:positions") is not None)
    assert img_frames == feat_frames == list(range(0, n, 3))
    classes = np.concatenate([np.asarray(r["Points2D:class_ids"]) for f, r in ents["/world/camera/image/features"]
                              if r.get("Points2D:class_ids") is not None])
    # 0 tracked, 1 lost since the previous frame, 2 new seeds (only where an image frame is a keyframe)
    assert (classes == 0).sum() > 0 and set(np.unique(classes)) <= {0, 1, 2}
    assert any(r.get("DepthImage:buffer") is not None for _, r in ents["/world/camera/depth"])
    tracked = {f: r["Scalars:scalars"] for f, r in ents["/stats/tracked"] if f is not None}
    assert len(tracked) == n
    ba = [r for f, r in ents["/stats/ba_reprojection_px"] if f is not None]
    assert len(ba) == m["ba"]["runs"]
    assert ents["/stats/ms/frontend/reproject_pose"] and ents["/stats/status"]
    assert m["viz"]["record"]["frames"] == n and m["viz"]["record"]["error"] == ""


def test_view_prints_the_rerun_command_without_a_display(recorded_run, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(recorded_run)]) == 0
    out = capsys.readouterr().out
    assert f"rerun {(recorded_run / 'recording.rrd').resolve()}" in out


def test_view_without_a_recording_is_one_line_error(tmp_path, capsys):
    code = main(["view", str(tmp_path)])
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1 and "--record" in err


def test_record_without_rerun_sdk_is_one_line_error_before_the_run(viz_root, tmp_path):
    """A Python without rerun-sdk (its import blocked in a child interpreter) gets one line and exit 2."""
    import subprocess
    import sys

    root, seq = viz_root
    code = ("import sys; sys.modules['rerun'] = None\n"  # `import rerun` now raises ImportError
            "from dsnvo.cli import main\n"
            f"sys.exit(main(['run', '--seq', {seq!r}, '--data', {str(root)!r}, '--depth', 'gt', "
            f"'--out', {str(tmp_path)!r}, '--quiet', '--record']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().count("\n") == 0 and "pip install 'dsnvo[viz]'" in p.stderr
    assert not (tmp_path / seq).exists()  # failed before anything was written


def test_recording_does_not_change_the_run(recorded_run, compared):
    """The compare cell gt-ba-r0 has the recorded run's configuration (gt depth, BA, seed 0) without --record."""
    cdir, seq = compared
    plain = cdir / seq / "gt-ba-r0"
    assert (recorded_run / "trajectory.kitti.txt").read_text() == (plain / "trajectory.kitti.txt").read_text()
    assert not (plain / "recording.rrd").exists() and (plain / "report.html").exists()
