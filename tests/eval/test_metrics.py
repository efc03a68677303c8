"""dsnvo.eval.metrics against evo's command line, analytic values and an independent devkit loop."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from dsnvo.core.errors import EvalError
from dsnvo.core.lie import Sim3, so3_exp
from dsnvo.core.types import TrackStatus, Trajectory
from dsnvo.eval import metrics as M


# --------------------------------------------------------------------------- helpers
def random_walk(n=300, seed=0) -> Trajectory:
    """Smooth, non-planar random trajectory (1 m/frame, 10 Hz), seeded."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.03, n))
    pitch = 0.05 * np.sin(np.linspace(0, 6, n))
    poses = np.tile(np.eye(4), (n, 1, 1))
    p = np.zeros(3)
    for i in range(n):
        R = so3_exp([0, yaw[i], 0]) @ so3_exp([pitch[i], 0, 0])
        p = p + R @ np.array([0, 0.1 * rng.normal(), 1.0])
        poses[i, :3, :3], poses[i, :3, 3] = R, p
    return Trajectory(np.arange(n) * 0.1, poses)


def apply_sim3(S: Sim3, traj: Trajectory) -> Trajectory:
    M4 = S.matrix()
    poses = traj.poses.copy()
    poses[:, :3, :3] = S.R @ traj.poses[:, :3, :3]
    poses[:, :3, 3] = (M4[:3, :3] @ traj.poses[:, :3, 3].T).T + M4[:3, 3]
    return Trajectory(traj.timestamps, poses, traj.keyframe, traj.status)


def straight_line(n=1000) -> Trajectory:
    """GT along +z, exactly 1 m per frame (integer cumulative distances)."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n, dtype=float)
    return Trajectory(np.arange(n) * 0.1, poses)


def devkit_segments(n_frames: int, lengths, step=10):
    """(L, n_segments) with exactly 1 m/frame: last frame = first + L + 1."""
    out = []
    for L in lengths:
        cnt = len([f for f in range(0, n_frames, step) if f + int(L) + 1 < n_frames])
        out.append((L, cnt))
    return out


# --------------------------------------------------------------------------- ATE / Sim(3)
def test_ate_of_sim3_copy_is_zero_and_scale_recovered():
    gt = random_walk()
    s = 2.5
    S = Sim3(so3_exp([0.3, -1.2, 0.7]), np.array([10.0, -4.0, 3.0]), s)
    est = apply_sim3(S, gt)
    r = M.ate(gt, est, align="sim3")
    assert r["rmse"] < 1e-9 and r["max"] < 1e-9
    # module convention: scale is the factor applied to the estimate -> 1/s
    assert r["scale"] == pytest.approx(1.0 / s, rel=1e-9)
    assert r["n"] == len(gt)
    # the same copy without scale correction is far off: alignment really acts
    assert M.ate(gt, est, align="se3")["rmse"] > 10.0
    assert M.ate(gt, est, align="none")["rmse"] > 10.0


def test_ate_se3_rigid_copy_zero_and_scale_one():
    gt = random_walk(seed=3)
    est = apply_sim3(Sim3(so3_exp([0.0, 2.0, 0.1]), np.array([1.0, 2.0, 3.0]), 1.0), gt)
    r = M.ate(gt, est, align="se3")
    assert r["rmse"] < 1e-9 and r["scale"] == 1.0


def test_ate_orb00_equals_evo_ape_command_line(kitti00, tmp_path):
    gt, est, gp, ep = kitti00
    evo_ape = Path(sys.executable).with_name("evo_ape")
    assert evo_ape.is_file(), f"evo_ape not found next to {sys.executable}"
    zp = tmp_path / "ape.zip"
    proc = subprocess.run(
        [str(evo_ape), "kitti", str(gp), str(ep), "-as", "--no_warnings", "--save_results", str(zp)],
        capture_output=True,
        text=True,
        timeout=120,
        env={"HOME": str(tmp_path), "PATH": str(evo_ape.parent), "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 0, proc.stderr
    printed = {k: float(v) for k, v in re.findall(r"^\s*(rmse|mean|median|max)\s+([0-9.eE+-]+)", proc.stdout, re.M)}
    assert set(printed) == {"rmse", "mean", "median", "max"}, proc.stdout
    with zipfile.ZipFile(zp) as z:
        stats = json.loads(z.read("stats.json"))
    r = M.ate(gt, est, align="sim3")
    for k in ("rmse", "mean", "median", "max"):
        assert r[k] == pytest.approx(printed[k], rel=1e-6, abs=0), k  # printed with 6 decimals
        assert r[k] == pytest.approx(stats[k], rel=1e-9), k
    assert 0.9 < r["rmse"] < 1.0  # ORB-SLAM2 (with loop closure) on 00


# --------------------------------------------------------------------------- KITTI devkit
def test_kitti_constant_scale_drift_is_analytic():
    gt = straight_line(1000)
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.poses[:, 2, 3] *= 1.02  # estimate advances 1.02 m per GT metre
    r = M.kitti_segment_errors(gt, est, align="none")
    # per segment |t_err| = 0.02 * (L + 1) (the devkit's last frame is the first with dist > L), / L
    segs = devkit_segments(len(gt), M.KITTI_LENGTHS)
    n = sum(c for _, c in segs)
    expect = 100 * sum(c * 0.02 * (L + 1) / L for L, c in segs) / n
    assert r["n_segments"] == n
    assert r["t_rel"] == pytest.approx(expect, rel=1e-9)
    assert r["t_rel"] == pytest.approx(2.0, abs=0.02)
    assert r["r_rel"] == pytest.approx(0.0, abs=1e-9)
    assert r["note"] == ""  # 999 m path: all standard lengths fit
    # with Sim(3) alignment a constant scale error is removed (on a curved path:
    # Umeyama is degenerate on an exactly straight line)
    g2 = random_walk(1000, seed=7)
    e2 = Trajectory(g2.timestamps, g2.poses.copy())
    e2.poses[:, :3, 3] *= 1.02
    assert M.kitti_segment_errors(g2, e2, align="none")["t_rel"] > 1.5  # chords are shorter than L
    r3 = M.kitti_segment_errors(g2, e2, align="sim3")
    assert r3["t_rel"] < 1e-6 and r3["scale"] == pytest.approx(1 / 1.02, rel=1e-9)


def test_kitti_constant_yaw_drift_is_analytic():
    gt = straight_line(1000)
    w = 2e-4  # rad per frame of spurious yaw
    est = Trajectory(gt.timestamps, gt.poses.copy())
    for i in range(len(est)):
        est.poses[i, :3, :3] = so3_exp([0.0, w * i, 0.0])
    r = M.kitti_segment_errors(gt, est, align="none")
    segs = devkit_segments(len(gt), M.KITTI_LENGTHS)
    n = sum(c for _, c in segs)
    expect = np.degrees(sum(c * w * (L + 1) / L for L, c in segs) / n) * 100  # deg / 100 m
    assert r["r_rel"] == pytest.approx(expect, rel=1e-7)
    assert r["r_rel"] == pytest.approx(np.degrees(w) * 100, rel=0.02)


def devkit_loop(P_gt: np.ndarray, P_est: np.ndarray, lengths=(100, 200, 300, 400, 500, 600, 700, 800), step=10):
    """Straightforward transcription of the devkit's calcSequenceErrors (plain loops)."""
    n = len(P_gt)
    dist = [0.0]
    for i in range(1, n):
        dx = P_gt[i][:3, 3] - P_gt[i - 1][:3, 3]
        dist.append(dist[-1] + float(np.sqrt(dx @ dx)))
    t_errs, r_errs = [], []
    for first in range(0, n, step):
        for L in lengths:
            last = -1
            for i in range(first, n):
                if dist[i] > dist[first] + L:
                    last = i
                    break
            if last == -1:
                continue
            dg = np.linalg.inv(P_gt[first]) @ P_gt[last]
            de = np.linalg.inv(P_est[first]) @ P_est[last]
            E = np.linalg.inv(de) @ dg
            d = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
            r_errs.append(np.arccos(max(min(d, 1.0), -1.0)) / L)
            t_errs.append(np.sqrt(E[0, 3] ** 2 + E[1, 3] ** 2 + E[2, 3] ** 2) / L)
    return 100 * np.mean(t_errs), np.degrees(np.mean(r_errs)) * 100, len(t_errs)


def test_kitti_orb00_matches_independent_devkit_loop(kitti00):
    gt, est, _, _ = kitti00
    t_ref, r_ref, n_ref = devkit_loop(gt.poses, est.poses)
    r = M.kitti_segment_errors(gt, est, align="none")
    assert r["n_segments"] == n_ref
    assert r["t_rel"] == pytest.approx(t_ref, rel=1e-9)
    assert r["r_rel"] == pytest.approx(r_ref, rel=1e-9)
    # Sim(3): only the scale changes the errors; scale from evo's ATE alignment
    s = M.ate(gt, est, "sim3")["scale"]
    scaled = est.poses.copy()
    scaled[:, :3, 3] *= s
    t_ref3, r_ref3, _ = devkit_loop(gt.poses, scaled)
    r3 = M.kitti_segment_errors(gt, est)  # default align="sim3"
    assert r3["t_rel"] == pytest.approx(t_ref3, rel=1e-7)
    assert r3["r_rel"] == pytest.approx(r_ref3, rel=1e-7)
    assert 0.3 < r3["t_rel"] < 2.0


def test_kitti_short_sequences_say_so():
    gt = straight_line(351)  # 350 m
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.poses[:, 2, 3] *= 1.05
    r = M.kitti_segment_errors(gt, est, align="none")
    assert r["lengths_used"] == [100.0, 200.0, 300.0]
    assert "400, 500, 600, 700, 800" in r["note"] and "not used" in r["note"]
    assert r["t_rel"] == pytest.approx(5.0, abs=0.06)
    tiny = straight_line(51)  # 50 m: no standard length fits
    est2 = Trajectory(tiny.timestamps, tiny.poses.copy())
    est2.poses[:, 2, 3] *= 1.05
    r2 = M.kitti_segment_errors(tiny, est2, align="none")
    assert r2["lengths_used"] == pytest.approx([5.0 * k for k in range(1, 9)])
    assert "10%-80%" in r2["note"] and "not comparable" in r2["note"]
    assert r2["t_rel"] > 5.0


# --------------------------------------------------------------------------- association, RPE, scale, failure
def test_associate_no_overlap_raises_and_mismatch_warns():
    gt = random_walk(100)
    late = Trajectory(gt.timestamps + 1000.0, gt.poses)
    with pytest.raises(EvalError, match="no overlap"):
        M.associate(gt, late)
    with pytest.warns(UserWarning, match="pose counts differ"):
        g, e = M.associate(gt, gt.subset(np.arange(20, 60)))
    assert len(g) == len(e) == 40
    assert np.allclose(g.timestamps, e.timestamps)


def test_keyframe_only_estimate_associated_by_timestamp():
    gt = random_walk(300, seed=5)
    S = Sim3(so3_exp([0.1, 0.5, -0.2]), np.array([3.0, 1.0, 0.0]), 0.4)
    kf_idx = np.sort(np.random.default_rng(1).choice(300, 60, replace=False))
    kf_idx[0], kf_idx[-1] = 0, 299
    est = apply_sim3(S, gt).subset(kf_idx)
    est.keyframe[:] = True
    est.timestamps = est.timestamps + 0.003  # small clock offset, within max_dt
    with pytest.warns(UserWarning):
        res = M.evaluate(gt, est)
    assert res["n_matched"] == 60
    assert res["ate"]["rmse"] < 1e-9
    assert res["scale"] == pytest.approx(1 / 0.4, rel=1e-9)
    assert res["tracked_fraction"] == 1.0 and not res["failed"]


def test_lost_tracking_reported_failed_with_fraction():
    gt = random_walk(200, seed=2)
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.status[150:] = int(TrackStatus.LOST)
    with pytest.warns(UserWarning):
        res = M.evaluate(gt, est, align="se3")
    assert res["tracked_fraction"] == pytest.approx(0.75)
    assert res["failed"] and any("FAILED" in n for n in res["notes"])
    assert M.table_value(res) is None
    est.status[:] = int(TrackStatus.GOOD)
    res2 = M.evaluate(gt, est, align="se3")
    assert not res2["failed"] and M.table_value(res2) == pytest.approx(0.0, abs=1e-9)


def test_rpe_of_constant_drift_and_units():
    gt = straight_line(400)
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.poses[:, 2, 3] *= 1.1
    r = M.rpe(gt, est, delta=1, unit="frames", align="none")
    assert r["trans_rmse"] == pytest.approx(0.1, rel=1e-9)  # 0.1 m per 1 m frame step
    assert r["rot_rmse_deg"] == pytest.approx(0.0, abs=1e-6)
    r10 = M.rpe(gt, est, delta=10, unit="m", align="none")
    assert r10["trans_rmse"] == pytest.approx(1.0, rel=1e-6)
    g2 = random_walk(200, seed=8)
    e2 = Trajectory(g2.timestamps, g2.poses.copy())
    e2.poses[:, :3, 3] *= 1.1
    assert M.rpe(g2, e2, delta=1, align="none")["trans_rmse"] > 0.09
    assert M.rpe(g2, e2, delta=1, align="sim3")["trans_rmse"] < 1e-9


def test_scale_drift_per_window_follows_changing_scale():
    gt = straight_line(600)
    # estimate scale halves after 300 m: window Sim(3) scales ~1 then ~2
    z = np.arange(600, dtype=float)
    ez = np.where(z < 300, z, 300 + 0.5 * (z - 300))
    est = Trajectory(gt.timestamps, gt.poses.copy())
    est.poses[:, 2, 3] = ez
    est.poses[:, 0, 3] = 0.01 * np.sin(z / 7.0)  # keep Umeyama non-degenerate
    gt.poses[:, 0, 3] = 0.01 * np.sin(z / 7.0)
    sd = M.scale_drift(gt, est, window_m=100)
    per = dict(sd["per_window"])
    assert per[50.0] == pytest.approx(1.0, abs=0.05)
    assert per[450.0] == pytest.approx(2.0, abs=0.1)
    assert 1.0 < sd["scale"] < 2.0


def test_to_evo_round_trip():
    t = random_walk(20)
    back = M.from_evo(M.to_evo(t))
    assert np.allclose(back.poses, t.poses) and np.allclose(back.timestamps, t.timestamps)


def test_initialising_frames_are_not_counted_as_tracking_failures():
    from dsnvo.core.types import TrackStatus, Trajectory
    from dsnvo.eval.metrics import tracked_fraction

    ts = np.arange(20) * 0.1
    poses = np.tile(np.eye(4), (20, 1, 1))
    gt = Trajectory(ts, poses)
    status = np.full(20, int(TrackStatus.GOOD), np.int8)
    status[1:5] = int(TrackStatus.INITIALIZING)
    status[10] = int(TrackStatus.LOST)
    est = Trajectory(ts, poses, status=status)
    assert tracked_fraction(gt, est) == pytest.approx(15 / 16)
