"""Asynchronous BA (backend.async_merge_frames = K): deterministic, close to synchronous, merges map changes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dsnvo.cli import main


def _run(root, seq, out: Path, k: int) -> Path:
    code = main(["run", "--seq", seq, "--data", str(root), "--depth", "gt", "--out", str(out), "--quiet",
                 "--frames", "0:28", "--set", f"backend.async_merge_frames={k}"])
    assert code == 0
    return out / seq / "gt-ba-s0"


@pytest.fixture(scope="module")
def runs(synth_root, tmp_path_factory):
    root, names = synth_root
    base = tmp_path_factory.mktemp("async")
    return {k: _run(root, names[1], base / f"k{k}", k) for k in (0, 1, 2)}


def test_k1_equals_synchronous_and_k2_is_reproducible(runs, synth_root, tmp_path):
    # K=1 merges before the next frame is tracked: nothing changed in between, so it is the synchronous run
    for f in ("trajectory.kitti.txt", "keyframes.kitti.txt"):
        assert (runs[1] / f).read_bytes() == (runs[0] / f).read_bytes(), f
    root, names = synth_root
    again = _run(root, names[1], tmp_path, 2)
    for f in ("trajectory.kitti.txt", "keyframes.kitti.txt"):
        assert (again / f).read_bytes() == (runs[2] / f).read_bytes(), f


def test_k2_accuracy_close_to_synchronous(runs):
    m0 = json.loads((runs[0] / "metrics.json").read_text())
    m2 = json.loads((runs[2] / "metrics.json").read_text())
    assert m2["frames"] == 28
    # a keyframe every ~2 frames on this clip: K=2 refines later; one re-initialisation was seen (0.975 tracked)
    assert m2["tracked_fraction"] >= 0.95 and m2["ba"]["runs"] >= m0["ba"]["runs"] - 3
    a0, a2 = m0["eval"]["ate"]["rmse"], m2["eval"]["ate"]["rmse"]
    assert a2 <= 1.25 * a0 + 0.02  # synthetic 40-frame clip: a few cm either way


def test_apply_ba_moves_keyframes_made_after_the_snapshot(synth_root):
    """A BA result merged after a new keyframe: that keyframe keeps its pose relative to the problem's newest."""
    from dsnvo.backend.ba import optimize
    from dsnvo.core.bundle import BAResult
    from dsnvo.data.kitti import KittiOdometry
    from dsnvo.frontend.vo import SemiDirectVO

    root, names = synth_root
    ds = KittiOdometry(root, names[1])
    vo = SemiDirectVO(ds.camera)
    problem = None
    for fr in ds.iter_frames(0, 40):
        res = vo.process(fr, fr.depth_gt)
        if res.is_keyframe and problem is None and len(vo.map.keyframes) >= 4:
            problem = vo.ba_problem(window=10)
            next_pid = vo.map._next_pid
        elif res.is_keyframe and problem is not None:
            break
    assert problem is not None
    newest = int(problem.kf_ids.max())
    newer = [k for k in vo.map.keyframes.values() if k.id > newest]
    assert newer, "no keyframe after the snapshot"
    result = optimize(problem)
    # move the whole window by a known rigid correction on top of the optimisation
    D = np.eye(4)
    D[:3, 3] = [0.3, -0.1, 0.2]
    moved = BAResult(kf_poses=D @ result.kf_poses, points=result.points, obs_inlier=result.obs_inlier,
                     point_valid=result.point_valid, initial_error=result.initial_error,
                     final_error=result.final_error, iterations=result.iterations, time_s=result.time_s)
    i_new = int(np.argmax(problem.kf_ids))
    rel_before = [np.linalg.inv(problem.kf_poses[i_new]) @ k.T_w_c for k in newer]
    last_before = np.linalg.inv(vo.map.last_keyframe.T_w_c) @ vo.T_w_last
    new_pts = {p.id: (min(p.obs), p.pos.copy()) for p in vo.map.points.values() if p.id >= next_pid and p.obs}
    assert new_pts, "no point created after the snapshot"
    vo.apply_ba(problem, moved, snapshot_next_pid=next_pid)
    kf_new = vo.map.keyframes[newest]
    assert np.allclose(kf_new.T_w_c, moved.kf_poses[i_new])
    for k, rel in zip(newer, rel_before):
        assert np.allclose(np.linalg.inv(kf_new.T_w_c) @ k.T_w_c, rel, atol=1e-9)
    assert np.allclose(np.linalg.inv(vo.map.last_keyframe.T_w_c) @ vo.T_w_last, last_before, atol=1e-9)
    # points made after the snapshot keep their position in their oldest keyframe
    T_old = {int(k): T for k, T in zip(problem.kf_ids, problem.kf_poses)}
    T_old.update({k.id: problem.kf_poses[i_new] @ r for k, r in zip(newer, rel_before)})
    for pid, (k0, pos0) in new_pts.items():
        p = vo.map.points.get(pid)
        if p is None or k0 not in T_old:
            continue
        T_now = vo.map.keyframes[k0].T_w_c
        a = np.linalg.inv(T_old[k0]) @ np.r_[pos0, 1.0]
        b = np.linalg.inv(T_now) @ np.r_[p.pos, 1.0]
        assert np.allclose(a, b, atol=1e-8)
