"""Bundle adjustment against synthetic ground truth (dsnvo.backend.ba)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dsnvo.backend import BAOptions, full_ba, optimize
from dsnvo.backend.synthetic import make_scene, perturb
from dsnvo.core.lie import so3_log


def pose_errors(poses, gt):
    """Translation (m) and rotation (rad) error per keyframe."""
    dt = np.linalg.norm(poses[:, :3, 3] - gt[:, :3, 3], axis=1)
    dr = np.array([np.linalg.norm(so3_log(a[:3, :3].T @ b[:3, :3])) for a, b in zip(poses, gt)])
    return dt, dr


def baseline_scale(poses, gt):
    """Ratio of summed keyframe distances from keyframe 0, estimate / truth."""
    est = np.linalg.norm(poses[1:, :3, 3] - poses[0, :3, 3], axis=1).sum()
    tru = np.linalg.norm(gt[1:, :3, 3] - gt[0, :3, 3], axis=1).sum()
    return est / tru


@pytest.fixture(scope="module")
def scene():
    return make_scene(seed=3, n_keyframes=10, n_points=400, noise_px=0.7)


@pytest.mark.parametrize("solver", ["schur", "lm"])
def test_recovers_perturbed_window(scene, solver):
    keep = np.zeros(10, bool)
    keep[:2] = True  # default gauge: the two oldest keyframes
    start = perturb(scene, seed=11, pose_m=0.3, pose_deg=2.0, point_m=0.5, keep=keep)
    res = optimize(start, BAOptions(use_depth_priors=False, solver=solver))
    dt0, dr0 = pose_errors(start.kf_poses[2:], scene.poses_gt[2:])
    dt1, dr1 = pose_errors(res.kf_poses[2:], scene.poses_gt[2:])
    assert dt0.mean() > 0.2 and dr0.mean() > np.deg2rad(1.5)  # really started away
    assert dt1.mean() * 10 <= dt0.mean()
    assert dr1.mean() * 10 <= dr0.mean()
    # gauge keyframes bit for bit
    assert np.array_equal(res.kf_poses[:2], start.kf_poses[:2])
    # final RMS of the 2-D residual at the noise level (0.7 * sqrt(2) = 0.99 px expected, minus fitted dof)
    assert 0.7 < res.final_error < 1.1
    assert res.initial_error > 20 * res.final_error
    ok = res.point_valid
    e0 = np.linalg.norm(start.points - scene.points_gt, axis=1)[ok].mean()
    e1 = np.linalg.norm(res.points - scene.points_gt, axis=1)[ok].mean()
    assert e1 < 0.6 * e0
    # points seen once are unobservable without priors and are reported invalid
    once = np.bincount(start.obs_point, minlength=start.num_points) < 2
    assert not res.point_valid[once].any()
    assert res.point_valid[~once].mean() > 0.98
    assert res.obs_inlier.mean() > 0.99
    assert res.iterations >= 2 and res.time_s > 0



def test_dogleg_recovers_perturbed_window(scene):
    """``solver="dogleg"`` from the same wrong start as the LM test reaches the same optimum.

    Measured (seed 3 scene, seed 11 start): mean free-pose error 0.432 m -> 0.0108 m
    (LM 0.0106 m) in 7 iterations (LM 4), final RMS 0.900 px (= LM), largest pose
    difference to LM 2.9e-4. Bounds: the LM test's 10x reduction and residual band,
    and LM agreement within 2e-3 (7x the measured difference).
    """
    keep = np.zeros(10, bool)
    keep[:2] = True
    start = perturb(scene, seed=11, pose_m=0.3, pose_deg=2.0, point_m=0.5, keep=keep)
    res = optimize(start, BAOptions(use_depth_priors=False, solver="dogleg"))
    lm = optimize(start, BAOptions(use_depth_priors=False, solver="lm"))
    dt0, dr0 = pose_errors(start.kf_poses[2:], scene.poses_gt[2:])
    dt1, dr1 = pose_errors(res.kf_poses[2:], scene.poses_gt[2:])
    assert dt0.mean() > 0.2 and dr0.mean() > np.deg2rad(1.5)  # really started away
    assert dt1.mean() * 10 <= dt0.mean()
    assert dr1.mean() * 10 <= dr0.mean()
    assert np.array_equal(res.kf_poses[:2], start.kf_poses[:2])  # gauge keyframes bit for bit
    assert 0.7 < res.final_error < 1.1
    assert np.abs(res.kf_poses - lm.kf_poses).max() < 2e-3
    assert res.obs_inlier.mean() > 0.99 and res.iterations >= 2


def test_unknown_solver_is_an_error(scene):
    from dsnvo.core.errors import BackendError

    with pytest.raises(BackendError, match="solver"):
        optimize(perturb(scene, seed=1), BAOptions(solver="gauss-newton"))

@pytest.mark.parametrize("solver", ["schur", "lm"])
def test_outliers_detected_and_removed(scene, solver):
    rng = np.random.default_rng(5)
    keep = np.zeros(10, bool)
    keep[:2] = True
    start = perturb(scene, seed=12, keep=keep)
    M = start.num_observations
    bad = rng.random(M) < 0.10
    ang = rng.uniform(0, 2 * np.pi, bad.sum())
    mag = rng.uniform(20, 50, bad.sum())
    uv = start.obs_uv.copy()
    uv[bad] += np.stack([np.cos(ang), np.sin(ang)], 1) * mag[:, None]
    start = replace(start, obs_uv=uv)
    res = optimize(start, BAOptions(use_depth_priors=False, solver=solver))
    rejected = ~res.obs_inlier
    recall = (rejected & bad).sum() / bad.sum()
    false_rej = (rejected & ~bad).sum() / (~bad).sum()
    assert recall >= 0.9
    assert false_rej <= 0.02
    dt1, dr1 = pose_errors(res.kf_poses, scene.poses_gt)
    assert dt1.mean() < 0.03 and dr1.mean() < np.deg2rad(0.2)
    assert res.final_error < 1.1


def _scaled_start(scene, s, seed):
    """Scale points and non-fixed keyframe positions about keyframe 0 by ``s``, plus small noise."""
    rng = np.random.default_rng(seed)
    p = scene.problem
    c0 = p.kf_poses[0, :3, 3]
    poses = p.kf_poses.copy()
    poses[1:, :3, 3] = c0 + s * (poses[1:, :3, 3] - c0) + rng.normal(0, 0.02, (p.num_keyframes - 1, 3))
    pts = c0 + s * (p.points - c0) + rng.normal(0, 0.05, p.points.shape)
    return replace(p, kf_poses=poses, points=pts)


def test_scale_free_without_priors_held_with_priors(scene):
    start = _scaled_start(scene, 1.10, seed=21)
    assert baseline_scale(start.kf_poses, scene.poses_gt) == pytest.approx(1.10, abs=0.01)
    one = BAOptions(n_gauge_kfs=1, use_depth_priors=False)
    res = optimize(start, one)
    assert np.array_equal(res.kf_poses[0], start.kf_poses[0])
    assert res.final_error < 1.1  # a perfectly good (scaled) optimum...
    assert baseline_scale(res.kf_poses, scene.poses_gt) > 1.05  # ...that does not know the scale
    res_p = optimize(start, replace(one, use_depth_priors=True))
    assert baseline_scale(res_p.kf_poses, scene.poses_gt) == pytest.approx(1.0, abs=0.02)
    assert res_p.final_error < 1.1


def test_range_and_custom_depth_priors_agree():
    sc = make_scene(seed=4, n_keyframes=6, n_points=120, noise_px=0.7)
    start = _scaled_start(sc, 1.10, seed=22)
    opts = BAOptions(n_gauge_kfs=1, depth_prior_factor="range")
    a = optimize(start, opts)
    b = optimize(start, replace(opts, depth_prior_factor="custom"))
    assert np.abs(a.kf_poses - b.kf_poses).max() < 5e-3
    assert baseline_scale(b.kf_poses, sc.poses_gt) == pytest.approx(1.0, abs=0.03)


def test_smart_factors_recover(scene):
    keep = np.zeros(10, bool)
    keep[:2] = True
    start = perturb(scene, seed=13, keep=keep)
    res = optimize(start, BAOptions(use_depth_priors=False, factor="smart"))
    dt0, _ = pose_errors(start.kf_poses[2:], scene.poses_gt[2:])
    dt1, _ = pose_errors(res.kf_poses[2:], scene.poses_gt[2:])
    assert dt1.mean() * 10 <= dt0.mean()
    assert np.array_equal(res.kf_poses[:2], start.kf_poses[:2])
    assert res.final_error < 1.1


def test_fixed_points_and_levels():
    sc = make_scene(seed=6, n_keyframes=8, n_points=300, noise_px=0.5, levels=3)
    start = perturb(sc, seed=14, keep=np.arange(8) < 2)
    fixed = np.zeros(300, bool)
    fixed[::10] = True
    pts = start.points.copy()
    pts[fixed] = sc.points_gt[fixed]
    start = replace(start, points=pts, point_fixed=fixed)
    res = optimize(start, BAOptions(sigma_px=0.5, use_depth_priors=False))
    assert np.array_equal(res.points[fixed], start.points[fixed])
    assert res.point_valid[fixed].all()
    dt1, _ = pose_errors(res.kf_poses, sc.poses_gt)
    assert dt1.mean() < 0.03
    # level-2 observations have 4x the noise and still pass the 4x threshold
    assert res.obs_inlier[start.obs_level == 2].mean() > 0.98


def test_full_ba_holds_first_keyframe_and_scale():
    sc = make_scene(seed=7, n_keyframes=8, n_points=300, noise_px=0.7)
    start = perturb(sc, seed=15, pose_m=0.1, pose_deg=1.0, point_m=0.3, keep=np.arange(8) < 1)
    start = replace(start, kf_fixed=np.ones(8, bool))  # full BA ignores the window flags
    res = full_ba(start, BAOptions(use_depth_priors=False))
    assert np.array_equal(res.kf_poses[0], start.kf_poses[0])
    # scale gauge: the baseline keyframe 0 -> 1, measured along its initial direction, keeps its length
    u = start.kf_poses[1, :3, 3] - start.kf_poses[0, :3, 3]
    b0 = np.linalg.norm(u)
    b1 = (res.kf_poses[1, :3, 3] - res.kf_poses[0, :3, 3]) @ (u / b0)
    assert b1 == pytest.approx(b0, abs=1e-3)
    assert res.final_error < 1.1
    assert not np.allclose(res.kf_poses[2:], start.kf_poses[2:])


def test_degenerate_inputs_do_not_break():
    sc = make_scene(seed=8, n_keyframes=5, n_points=100)
    start = perturb(sc, seed=16, keep=np.arange(5) < 2)
    # a point moved behind keyframe 3: its observations end as outliers, the rest converges
    j = int(start.obs_point[start.obs_kf == 3][0])
    pts = start.points.copy()
    T = start.kf_poses[3]
    pts[j] = T[:3, 3] - 5.0 * T[:3, 2]
    res = optimize(replace(start, points=pts), BAOptions(use_depth_priors=False))
    assert not res.obs_inlier[start.obs_point == j].all()
    assert res.final_error < 1.1
    # a free keyframe without observations stays where it was
    keep = start.obs_kf != 4
    res = optimize(
        replace(start, obs_kf=start.obs_kf[keep], obs_point=start.obs_point[keep], obs_uv=start.obs_uv[keep],
                obs_level=start.obs_level[keep]),
        BAOptions(use_depth_priors=False),
    )
    np.testing.assert_allclose(res.kf_poses[4], start.kf_poses[4], atol=1e-9)
    # no points at all: poses unchanged, nothing to reject
    empty = replace(start, point_ids=[], points=np.zeros((0, 3)), point_fixed=[], obs_kf=[], obs_point=[],
                    obs_uv=np.zeros((0, 2)), obs_level=[], prior_point=[], prior_kf=[], prior_depth=[], prior_sigma=[])
    res = optimize(empty)
    np.testing.assert_allclose(res.kf_poses, empty.kf_poses, atol=1e-9)
    assert res.final_error == 0.0 and res.obs_inlier.shape == (0,)


def test_range_weighted_network_priors_pull_the_scale_less_under_far_range_compression():
    """Priors of a network that is right near and short far away (median pred/true x1.0 to 20 m,
    x0.85 at 40 m, x0.76 at 80 m: the DSN at the front end's corners on the synthetic drive it has
    not seen) with a sigma learned where it was right (10 % at every range). Used as they are,
    they shrink the window's motion; range-weighted (``ba_prior_range_provider = "always"``: sigma
    x max(1, d / 20 m)) the near points, where the network is right, carry the scale. Real GTSAM
    BA from a perturbed start, keyframe 0 the gauge."""
    from dsnvo.frontend.depth_filter import prior_sigma_from_range
    from dsnvo.frontend.options import FrontendOptions

    sc = make_scene(seed=5, n_keyframes=8, n_points=400, noise_px=0.7, depth_range_m=(4.0, 80.0))
    z = sc.problem.prior_depth
    d_net = z * np.interp(z, [0.0, 20.0, 40.0, 80.0], [1.0, 1.0, 0.85, 0.76])
    s_net = 0.1 * d_net
    start = perturb(sc, seed=6, pose_m=0.05, pose_deg=0.3, point_m=0.2, keep=np.arange(8) == 0)
    err = {}
    for mode in ("never", "always"):
        sig = prior_sigma_from_range(d_net, FrontendOptions(ba_prior_range_provider=mode), s_net)
        res = optimize(replace(start, prior_depth=d_net, prior_sigma=sig), BAOptions(n_gauge_kfs=1))
        assert res.final_error < 1.1
        err[mode] = abs(baseline_scale(res.kf_poses, sc.poses_gt) - 1.0)
    assert err["never"] > 0.1  # the far points' priors shrink the motion by more than 10 %
    assert err["always"] < 0.65 * err["never"]
