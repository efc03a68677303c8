"""dsnvo's Schur-complement LM (``BAOptions.solver = "schur"``) against ground truth and against GTSAM's LM."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dsnvo.backend import BAOptions, full_ba, optimize
from dsnvo.backend.ba import schur
from dsnvo.backend.ba.graph import select_variables
from dsnvo.backend.synthetic import make_scene, perturb
from dsnvo.core.lie import so3_exp

SCHUR = BAOptions(solver="schur")  # the default, spelled out


@pytest.fixture(scope="module")
def scene():
    return make_scene(seed=3, n_keyframes=10, n_points=400, noise_px=0.7)


def _start(scene, seed=11, **kw):
    return perturb(scene, seed=seed, keep=np.arange(scene.problem.num_keyframes) < 2, **kw)


def _residuals(terms, R, t, pts):
    """Unweighted whitened residuals of every term, concatenated (Huber off in the options)."""
    _, blocks = terms.evaluate(R, t, pts, True)
    return np.concatenate([b[0].ravel() for b in blocks]), blocks


@pytest.mark.parametrize("prior_form", ["range", "custom"])
def test_jacobians_match_numerical_differentiation(prior_form):
    """Every term's d r / d (omega, v) and d r / d p against central differences.

    The differences step ``R Exp(omega)``, ``t + R v``: to first order the solver's retraction."""
    sc = make_scene(seed=5, n_keyframes=4, n_points=30, noise_px=0.7)
    p = replace(perturb(sc, seed=2, keep=np.arange(4) < 1), kf_fixed=np.zeros(4, bool))
    opts = BAOptions(solver="schur", n_gauge_kfs=1, huber_k=1e9, depth_prior_huber=None,
                     depth_prior_factor=prior_form)
    sel = select_variables(p, opts)
    terms = schur._Terms(p, opts, sel, sel.in_graph)
    R, t, pts = p.kf_poses[:, :3, :3].copy(), p.kf_poses[:, :3, 3].copy(), p.points.copy()
    r0, blocks = _residuals(terms, R, t, pts)
    # each term group's variable columns (terms.columns) beside its Jacobians
    rows = [(ci, pi, Jc, Jp) for (ci, pi), (_, Jc, Jp) in zip(terms.columns, blocks)]
    eps = 1e-6
    k = 2
    for a in range(6):
        d = np.zeros(6)
        d[a] = eps
        Rp, tp = R.copy(), t.copy()
        Rm, tm = R.copy(), t.copy()
        Rp[k] = R[k] @ so3_exp(d[:3])
        tp[k] = t[k] + R[k] @ d[3:]
        Rm[k] = R[k] @ so3_exp(-d[:3])
        tm[k] = t[k] - R[k] @ d[3:]
        num = (_residuals(terms, Rp, tp, pts)[0] - _residuals(terms, Rm, tm, pts)[0]) / (2 * eps)
        ana = np.concatenate([np.where((ci == terms.kf_col[k])[:, None], Jc[:, :, a], 0.0).ravel()
                              for ci, _, Jc, _ in rows])
        np.testing.assert_allclose(ana, num, rtol=1e-4, atol=1e-5)
    j = int(p.prior_point[0])
    for a in range(3):
        pp, pm = pts.copy(), pts.copy()
        pp[j, a] += eps
        pm[j, a] -= eps
        num = (_residuals(terms, R, t, pp)[0] - _residuals(terms, R, t, pm)[0]) / (2 * eps)
        ana = np.concatenate([np.where((pi == terms.pt_col[j])[:, None], Jp[:, :, a], 0.0).ravel()
                              for _, pi, _, Jp in rows])
        np.testing.assert_allclose(ana, num, rtol=1e-4, atol=1e-5)
    assert len(r0) == 2 * len(terms.obs_kf) + len(terms.pr_pt)


def test_jacobian_of_the_scale_gauge():
    """Without priors and with one gauge keyframe the baseline term is present and its Jacobian is exact."""
    sc = make_scene(seed=5, n_keyframes=4, n_points=30)
    p = perturb(sc, seed=2, keep=np.arange(4) < 1)
    opts = BAOptions(solver="schur", n_gauge_kfs=1, use_depth_priors=False)
    sel = select_variables(p, opts)
    terms = schur._Terms(p, opts, sel, sel.in_graph)
    k = terms.gauge[0]
    R, t = p.kf_poses[:, :3, :3].copy(), p.kf_poses[:, :3, 3].copy()
    _, blocks = terms.evaluate(R, t, p.points, True)
    Jc = blocks[-1][1][0, 0]
    eps = 1e-6
    for a in range(3, 6):
        d = np.zeros(3)
        d[a - 3] = eps
        tp, tm = t.copy(), t.copy()
        tp[k] += R[k] @ d
        tm[k] -= R[k] @ d
        num = (terms.evaluate(R, tp, p.points, True)[1][-1][0] - terms.evaluate(R, tm, p.points, True)[1][-1][0])
        assert Jc[a] == pytest.approx(num[0, 0] / (2 * eps), rel=1e-6, abs=1e-6)
    assert np.all(Jc[:3] == 0)


@pytest.mark.parametrize("priors", [False, True])
def test_same_optimum_as_gtsam_lm_from_a_wrong_start(scene, priors):
    """The same cost and damping as GTSAM's LM: same poses, points, inliers and iterations from a cold start.

    Measured (seed 3 scene, seed 11 start, 0.43 m / 2 deg away): the largest pose difference
    to GTSAM is 9e-15 m without priors and 4e-14 m with them (points 5e-13 / 7e-11 m), same
    iteration count; the bounds leave room for other BLAS / LAPACK builds under GTSAM.
    """
    start = _start(scene, pose_m=0.3, pose_deg=2.0, point_m=0.5)
    lm = optimize(start, BAOptions(use_depth_priors=priors, solver="lm"))
    res = optimize(start, BAOptions(use_depth_priors=priors, solver="schur"))
    dt0 = np.linalg.norm(start.kf_poses[2:, :3, 3] - scene.poses_gt[2:, :3, 3], axis=1).mean()
    dt1 = np.linalg.norm(res.kf_poses[2:, :3, 3] - scene.poses_gt[2:, :3, 3], axis=1).mean()
    assert dt0 > 0.2 and dt1 * 10 <= dt0  # really started away, and converged
    assert np.abs(res.kf_poses - lm.kf_poses).max() < 1e-6
    ok = res.point_valid & lm.point_valid
    assert np.abs(res.points[ok] - lm.points[ok]).max() < 1e-5
    assert np.array_equal(res.obs_inlier, lm.obs_inlier) and np.array_equal(res.point_valid, lm.point_valid)
    assert res.iterations == lm.iterations
    assert res.final_error == pytest.approx(lm.final_error, rel=1e-6)
    assert np.array_equal(res.kf_poses[:2], start.kf_poses[:2])  # gauge keyframes bit for bit


def test_outliers_levels_and_fixed_points():
    """10 % gross outliers are rejected as GTSAM rejects them; fixed points come back bit for bit."""
    sc = make_scene(seed=6, n_keyframes=8, n_points=300, noise_px=0.5, levels=3)
    start = perturb(sc, seed=14, keep=np.arange(8) < 2)
    rng = np.random.default_rng(5)
    bad = rng.random(start.num_observations) < 0.10
    uv = start.obs_uv.copy()
    uv[bad] += rng.uniform(20, 50, (bad.sum(), 1)) * np.array([[0.6, 0.8]])
    fixed = np.zeros(300, bool)
    fixed[::10] = True
    pts = start.points.copy()
    pts[fixed] = sc.points_gt[fixed]
    start = replace(start, obs_uv=uv, points=pts, point_fixed=fixed)
    opts = BAOptions(sigma_px=0.5, use_depth_priors=False)
    res = optimize(start, replace(opts, solver="schur"))
    lm = optimize(start, replace(opts, solver="lm"))
    assert ((~res.obs_inlier) & bad).sum() >= 0.9 * bad.sum()
    assert ((~res.obs_inlier) & ~bad).sum() <= 0.02 * (~bad).sum()
    assert np.array_equal(res.points[fixed], start.points[fixed])
    assert np.linalg.norm(res.kf_poses[:, :3, 3] - sc.poses_gt[:, :3, 3], axis=1).mean() < 0.03
    assert np.abs(res.kf_poses - lm.kf_poses).max() < 1e-5


def test_full_ba_scale_gauge_holds_the_first_baseline():
    """``full_ba`` without priors: the oldest keyframe fixed, the first baseline's length kept (range gauge)."""
    sc = make_scene(seed=7, n_keyframes=8, n_points=300, noise_px=0.7)
    start = perturb(sc, seed=15, pose_m=0.1, pose_deg=1.0, point_m=0.3, keep=np.arange(8) < 1)
    res = full_ba(start, BAOptions(use_depth_priors=False, solver="schur"))
    lm = full_ba(start, BAOptions(use_depth_priors=False, solver="lm"))
    assert np.array_equal(res.kf_poses[0], start.kf_poses[0])
    u = start.kf_poses[1, :3, 3] - start.kf_poses[0, :3, 3]
    b1 = (res.kf_poses[1, :3, 3] - res.kf_poses[0, :3, 3]) @ (u / np.linalg.norm(u))
    assert b1 == pytest.approx(np.linalg.norm(u), abs=1e-3)
    assert res.final_error < 1.1
    assert np.abs(res.kf_poses - lm.kf_poses).max() < 1e-5


def test_degenerate_inputs(scene):
    """A point behind a camera, a keyframe without observations and an empty problem, as with GTSAM."""
    sc = make_scene(seed=8, n_keyframes=5, n_points=100)
    start = perturb(sc, seed=16, keep=np.arange(5) < 2)
    j = int(start.obs_point[start.obs_kf == 3][0])
    pts = start.points.copy()
    pts[j] = start.kf_poses[3, :3, 3] - 5.0 * start.kf_poses[3, :3, 2]
    res = optimize(replace(start, points=pts), BAOptions(use_depth_priors=False, solver="schur"))
    assert not res.obs_inlier[start.obs_point == j].all() and res.final_error < 1.1
    keep = start.obs_kf != 4
    res = optimize(replace(start, obs_kf=start.obs_kf[keep], obs_point=start.obs_point[keep],
                           obs_uv=start.obs_uv[keep], obs_level=start.obs_level[keep]),
                   BAOptions(use_depth_priors=False, solver="schur"))
    np.testing.assert_allclose(res.kf_poses[4], start.kf_poses[4], atol=1e-9)
    empty = replace(start, point_ids=[], points=np.zeros((0, 3)), point_fixed=[], obs_kf=[], obs_point=[],
                    obs_uv=np.zeros((0, 2)), obs_level=[], prior_point=[], prior_kf=[], prior_depth=[], prior_sigma=[])
    res = optimize(empty, SCHUR)
    np.testing.assert_allclose(res.kf_poses, empty.kf_poses, atol=1e-9)
    assert res.final_error == 0.0


@pytest.mark.parametrize("case", ["too large", "smart factors"])
def test_problems_it_does_not_take_go_to_gtsam(scene, monkeypatch, case):
    """Above ``MAX_DENSE``, or with smart factors, the same call is GTSAM's LM, bit for bit."""
    start = _start(scene)
    opts = BAOptions(factor="smart") if case == "smart factors" else BAOptions()
    if case == "too large":
        monkeypatch.setattr("dsnvo.backend.ba.solve.MAX_DENSE", 0)
    res = optimize(start, replace(opts, solver="schur"))
    lm = optimize(start, replace(opts, solver="lm"))
    assert np.array_equal(res.kf_poses, lm.kf_poses) and np.array_equal(res.points, lm.points)
