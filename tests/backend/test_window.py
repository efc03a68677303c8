"""Local window selection and write-back (dsnvo.backend.window)."""

from __future__ import annotations

import numpy as np

from dsnvo.backend import BAOptions, optimize, window_problem
from dsnvo.backend.synthetic import make_scene, perturb


def test_window_selects_newest_keyframes_and_their_observers():
    sc = make_scene(seed=10, n_keyframes=14, n_points=300, max_track=3)
    full = sc.problem
    win = window_problem(full, n_window=5)
    p = win.problem
    newest = set(np.argsort(full.kf_ids)[-5:].tolist())
    assert newest <= set(win.kf_index.tolist())
    # window keyframes free, older observers fixed
    for i, k in enumerate(win.kf_index.tolist()):
        assert p.kf_fixed[i] == (k not in newest)
    # every window point is seen by a window keyframe; all its observations are kept
    seen = set(full.obs_point[np.isin(full.obs_kf, list(newest))].tolist())
    assert set(win.point_index.tolist()) == seen
    assert len(win.obs_index) == np.isin(full.obs_point, list(seen)).sum()
    np.testing.assert_array_equal(p.obs_uv, full.obs_uv[win.obs_index])
    np.testing.assert_array_equal(win.kf_index[p.obs_kf], full.obs_kf[win.obs_index])
    assert len(win.kf_index) < full.num_keyframes  # short tracks: the oldest keyframes drop out


def test_window_optimise_and_scatter():
    sc = make_scene(seed=11, n_keyframes=12, n_points=400, max_track=4)
    start = perturb(sc, seed=17, keep=np.arange(12) < 7, pose_m=0.1, pose_deg=1.0, point_m=0.2)
    win = window_problem(start, n_window=5)
    res = optimize(win.problem, BAOptions(n_gauge_kfs=0, use_depth_priors=False))
    poses, points, inl, valid = win.scatter(start, res)
    np.testing.assert_array_equal(poses[:7], start.kf_poses[:7])  # outside the window / fixed
    e0 = np.linalg.norm(start.kf_poses[7:, :3, 3] - sc.poses_gt[7:, :3, 3], axis=1).mean()
    e1 = np.linalg.norm(poses[7:, :3, 3] - sc.poses_gt[7:, :3, 3], axis=1).mean()
    assert e1 * 5 < e0
    outside = np.setdiff1d(np.arange(start.num_points), win.point_index)
    np.testing.assert_array_equal(points[outside], start.points[outside])
    assert inl.shape == (start.num_observations,) and valid.shape == (start.num_points,)
