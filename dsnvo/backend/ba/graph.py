"""The factor graph of a BA problem: projection factors, depth priors, scale gauge, and reading the result back.

Fixed keyframes are constants (their observations are triangulation factors on
the point), free keyframes and points are variables, eliminated points first
(:func:`build_graph`); :class:`_Book` records which array row became which
variable or factor so that outliers can be removed and the result extracted.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from dsnvo.core.bundle import BAProblem
from dsnvo.core.errors import BackendError

from ..convert import points_from_values, pose_to_gtsam, poses_from_values
from ..depth_prior import depth_prior_factor
from .budget import budget_points
from .options import BAOptions
from .problem import L, X, gauge_keyframes


@dataclass
class _Book:
    """Bookkeeping between the problem arrays and the factor graph."""

    kf_fixed: np.ndarray  # (K,) bool, gauge keyframes
    kf_var: np.ndarray  # (K,) bool, keyframe is a Pose3 variable
    pt_fixed: np.ndarray  # (P,) bool
    pt_var: np.ndarray  # (P,) bool, point is a Point3 variable
    smart: np.ndarray  # (P,) bool, point lives in a smart factor
    in_graph: np.ndarray  # (M,) bool, observation has a factor
    obs_factor: np.ndarray  # (M,) int64 factor index of a generic observation, -1 otherwise
    smart_factors: dict  # point index -> (factor index, factor)
    scale_gauge: bool = False
    skipped: np.ndarray = None  # (P,) bool, free points left out by the max_points budget
    ordering: object = None  # gtsam.Ordering: points first, then keyframes (Schur-complement order)


#: sigma of the priors that pin "fixed" variables that must stay in the graph
#: (fixed points; fixed keyframes in smart mode), metres / radians. The values
#: returned are the inputs bit for bit anyway.
_PIN_SIGMA = 1e-7


def _linear_info(direction: np.ndarray, sigma: float, eps: float = 1e-12) -> np.ndarray:
    """3x3 information ``n n^T / sigma^2 + eps I`` of a 1-D constraint along unit ``n``."""
    n = direction / np.linalg.norm(direction)
    return np.outer(n, n) / sigma**2 + eps * np.eye(3)


@dataclass
class Selection:
    """Which keyframes, points and observations of a problem enter the optimisation (any solver)."""

    kf_fixed: np.ndarray  # (K,) bool, gauge keyframes (constants)
    kf_var: np.ndarray  # (K,) bool, keyframe is a variable
    pt_fixed: np.ndarray  # (P,) bool, the problem's fixed points
    pt_var: np.ndarray  # (P,) bool, point is a graph variable (fixed points seen by a free keyframe included)
    smart: np.ndarray  # (P,) bool, point lives in a smart factor
    in_graph: np.ndarray  # (M,) bool, observation takes part
    skipped: np.ndarray  # (P,) bool, free points left out by the max_points budget
    use_priors: bool  # depth priors enter the problem


def select_variables(problem: BAProblem, options: BAOptions) -> Selection:
    """Gauge keyframes, the points that can be estimated and the observations that take part.

    Free points need two views (or one view and a depth prior); fixed points
    matter only where a free keyframe sees them; ``max_points`` leaves the
    surplus out (``skipped``); ``factor="smart"`` moves free points without a
    depth prior into smart factors (every keyframe is then a variable).
    """
    K, P = problem.num_keyframes, problem.num_points
    kf_fixed = gauge_keyframes(problem, options.n_gauge_kfs)
    if not kf_fixed.any():
        raise BackendError("BA gauge undefined: no keyframe fixed (set n_gauge_kfs >= 1 or kf_fixed)")
    pt_fixed = problem.point_fixed.astype(bool)
    use_priors = options.use_depth_priors and len(problem.prior_point) > 0
    has_prior = np.zeros(P, bool)
    if use_priors:
        has_prior[problem.prior_point] = True
    free_kf_obs = ~kf_fixed[problem.obs_kf]
    n_obs = np.bincount(problem.obs_point, minlength=P)
    n_free = np.bincount(problem.obs_point, weights=free_kf_obs, minlength=P)
    # free points need two views (or one view + a depth prior); fixed points
    # matter only where a free keyframe sees them
    pt_in = np.where(pt_fixed, n_free >= 1, (n_obs >= 2) | (has_prior & (n_obs >= 1)))
    skipped = np.zeros(P, bool)
    if options.max_points is not None and np.count_nonzero(pt_in & ~pt_fixed) > options.max_points:
        skipped = pt_in & ~pt_fixed & ~budget_points(problem, pt_in & ~pt_fixed, n_obs, has_prior, options)
        pt_in = pt_in & ~skipped
    smart = np.zeros(P, bool)
    if options.factor == "smart":
        smart = pt_in & ~pt_fixed & ~has_prior
    pt_var = pt_in & ~smart
    kf_var = ~kf_fixed if not smart.any() else np.ones(K, bool)
    in_graph = pt_in[problem.obs_point] & (kf_var[problem.obs_kf] | pt_var[problem.obs_point])
    in_graph &= ~(kf_fixed[problem.obs_kf] & pt_fixed[problem.obs_point])
    return Selection(kf_fixed, kf_var, pt_fixed, pt_var, smart, in_graph, skipped, bool(use_priors))


def build_graph(problem: BAProblem, options: BAOptions):
    """Factor graph and initial values.

    Fixed keyframes are constants, not variables: their observations become
    ``TriangulationFactorCal3_S2`` on the point (camera given), and their depth
    priors, linear in the point when the pose is known, become an exact
    ``PriorFactorPoint3`` whose information is ``n n^T / sigma^2`` along the
    optical axis ``n``. (``NonlinearEquality`` would do the same but makes
    GTSAM's elimination ~5x slower.) In ``factor="smart"`` mode the smart
    factors need every camera as a variable, so fixed keyframes are pinned
    with a ``_PIN_SIGMA`` prior instead.
    """
    M = problem.num_observations
    sel = select_variables(problem, options)
    kf_fixed, kf_var, pt_fixed, pt_var = sel.kf_fixed, sel.kf_var, sel.pt_fixed, sel.pt_var
    smart, in_graph, skipped, use_priors = sel.smart, sel.in_graph, sel.skipped, sel.use_priors

    cam = problem.camera
    calib = gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(options.huber_sigmas)
    noise = {}
    for lvl in np.unique(problem.obs_level).tolist():
        base = gtsam.noiseModel.Isotropic.Sigma(2, options.sigma_px * 2.0**lvl)
        noise[lvl] = gtsam.noiseModel.Robust.Create(huber, base)

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    poses = [pose_to_gtsam(T) for T in problem.kf_poses]
    pin_pose = gtsam.noiseModel.Isotropic.Sigma(6, _PIN_SIGMA)
    for k in np.flatnonzero(kf_var).tolist():
        values.insert(X(k), poses[k])
        if kf_fixed[k]:
            graph.add(gtsam.PriorFactorPose3(X(k), poses[k], pin_pose))
    pin_point = gtsam.noiseModel.Isotropic.Sigma(3, _PIN_SIGMA)
    for j in np.flatnonzero(pt_var).tolist():
        values.insert(L(j), problem.points[j])
        if pt_fixed[j]:
            graph.add(gtsam.PriorFactorPoint3(L(j), problem.points[j], pin_point))

    obs_factor = np.full(M, -1, np.int64)
    gen = in_graph & pt_var[problem.obs_point]
    # observations from variable keyframes: bulk-inserted in C++, one call per (keyframe, level)
    for k in np.flatnonzero(kf_var).tolist():
        sel_k = gen & (problem.obs_kf == k)
        for lvl in np.unique(problem.obs_level[sel_k]).tolist():
            sel = np.flatnonzero(sel_k & (problem.obs_level == lvl))
            start = graph.size()
            gtsam.utilities.insertProjectionFactors(
                graph, X(k), problem.obs_point[sel].astype(np.float64), problem.obs_uv[sel].T.copy(), noise[lvl], calib
            )
            obs_factor[sel] = np.arange(start, start + len(sel))
    # observations from constant keyframes: the camera is known, the factor is on the point only
    con = np.flatnonzero(gen & ~kf_var[problem.obs_kf])
    if len(con):
        cameras = {k: gtsam.PinholeCameraCal3_S2(poses[k], calib) for k in np.flatnonzero(~kf_var).tolist()}
        kf_l, pt_l, lvl_l, uv_l = (
            problem.obs_kf[con].tolist(),
            problem.obs_point[con].tolist(),
            problem.obs_level[con].tolist(),
            problem.obs_uv[con],
        )
        start = graph.size()
        tri = gtsam.TriangulationFactorCal3_S2
        for i in range(len(con)):
            graph.add(tri(cameras[kf_l[i]], uv_l[i], noise[lvl_l[i]], L(pt_l[i])))
        obs_factor[con] = np.arange(start, start + len(con))

    book = _Book(kf_fixed, kf_var, pt_fixed, pt_var, smart, in_graph, obs_factor, {}, skipped=skipped)
    for j in np.flatnonzero(smart).tolist():
        f = _smart_factor(problem, options, calib, j, in_graph)
        book.smart_factors[j] = (graph.size(), f)
        graph.add(f)

    if use_priors:
        _add_depth_priors(graph, problem, options, kf_var, pt_var, pt_fixed)
    book.scale_gauge = _add_scale_gauge(graph, problem, options, kf_fixed, pt_fixed & pt_var, use_priors)
    # eliminate points before poses, as the Schur complement of classical BA
    # (Triggs et al. 2000); ~10 % faster than COLAMD here
    ordering = gtsam.Ordering()
    for j in np.flatnonzero(pt_var).tolist():
        ordering.push_back(L(j))
    for k in np.flatnonzero(kf_var).tolist():
        ordering.push_back(X(k))
    book.ordering = ordering
    return graph, values, book


def _add_depth_priors(graph, problem: BAProblem, options: BAOptions, kf_var, pt_var, pt_fixed) -> None:
    """One factor per depth prior (see :mod:`dsnvo.backend.depth_prior`).

    Variable keyframe: ``RangeFactor3D`` on the observed ray (``"range"``) or
    the exact ``CustomFactor`` (``"custom"``). Constant keyframe: ``z = n . (p - t)``
    is linear in ``p``, so an exact ``PriorFactorPoint3`` with information
    ``n n^T / sigma^2`` (``n`` the optical axis in the world) expresses it in C++.
    """
    huber = None
    if options.depth_prior_huber is not None:
        huber = gtsam.noiseModel.mEstimator.Huber.Create(float(options.depth_prior_huber))
    pj, pk = problem.prior_point, problem.prior_kf
    use = pt_var[pj] & ~(pt_fixed[pj] & ~kf_var[pk])
    const = use & ~kf_var[pk]
    Robust, Iso = gtsam.noiseModel.Robust.Create, gtsam.noiseModel.Isotropic.Sigma
    Info = gtsam.noiseModel.Gaussian.Information
    if const.any():  # known pose: exact linear prior, means and information vectorised
        q = np.flatnonzero(const)
        T = problem.kf_poses[pk[q]]
        R, t = T[:, :3, :3], T[:, :3, 3]
        p_c = np.einsum("qji,qj->qi", R, problem.points[pj[q]] - t)
        ray = np.where(p_c[:, 2:3] > 1e-9, p_c / np.maximum(p_c[:, 2:3], 1e-9), [0.0, 0.0, 1.0])
        mean = t + np.einsum("qij,qj->qi", R, ray * problem.prior_depth[q, None])
        n = R[:, :, 2]
        info = n[:, :, None] * n[:, None, :] / problem.prior_sigma[q, None, None] ** 2 + 1e-12 * np.eye(3)
        for j, m, I in zip(pj[q].tolist(), mean, info):
            model = Info(I)
            graph.add(gtsam.PriorFactorPoint3(L(j), m, model if huber is None else Robust(huber, model)))
    q = np.flatnonzero(use & kf_var[pk])
    if not len(q):
        return
    args = (pk[q].tolist(), pj[q].tolist(), problem.prior_depth[q].tolist(), problem.prior_sigma[q].tolist())
    if options.depth_prior_factor == "custom":
        for k, j, d, s in zip(*args):
            graph.add(depth_prior_factor(X(k), L(j), d, s, options.depth_prior_huber))
        return
    rng = gtsam.RangeFactor3D
    for k, j, d, s, b in zip(*args, prior_ray_norms(problem)[q].tolist()):
        model = Iso(1, s * b)
        graph.add(rng(X(k), L(j), d * b, model if huber is None else Robust(huber, model)))


def _smart_factor(problem, options, calib, j, keep):
    """Smart factor of point ``j`` over its observations with ``keep`` (M,) True."""
    sel = np.flatnonzero((problem.obs_point == j) & keep)
    params = gtsam.SmartProjectionParams()
    params.setDegeneracyMode(gtsam.DegeneracyMode.ZERO_ON_DEGENERACY)
    lvl = int(problem.obs_level[sel].min()) if len(sel) else 0
    f = gtsam.SmartProjectionPoseFactorCal3_S2(
        gtsam.noiseModel.Isotropic.Sigma(2, options.sigma_px * 2.0**lvl), calib, params
    )
    for m in sel.tolist():
        f.add(problem.obs_uv[m], X(int(problem.obs_kf[m])))
    return f


def remove_observations(graph, book: _Book, drop: np.ndarray, problem: BAProblem, options: BAOptions) -> None:
    """Take the observations with ``drop`` (M,) True out of ``graph`` in place."""
    for m in np.flatnonzero(drop & (book.obs_factor >= 0)).tolist():
        graph.remove(int(book.obs_factor[m]))
        book.obs_factor[m] = -1
    new_in = book.in_graph & ~drop
    if book.smart_factors:
        touched = set(problem.obs_point[drop & book.in_graph].tolist()) & set(book.smart_factors)
        cam = problem.camera
        calib = gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)
        for j in touched:
            idx, _ = book.smart_factors[j]
            f = _smart_factor(problem, options, calib, j, new_in)
            graph.replace(idx, f)
            book.smart_factors[j] = (idx, f)
    book.in_graph = new_in


def scale_gauge_target(problem: BAProblem, kf_fixed, pt_fixed_var, use_priors):
    """``(k, u)``: the free keyframe and the baseline direction whose length holds the scale, or None.

    None when something else fixes the monocular scale: depth priors, a fixed
    point in the problem, or two fixed keyframes with a baseline. Otherwise the
    next-oldest free keyframe ``k`` with a baseline ``u`` (unnormalised) from the
    oldest fixed keyframe.
    """
    if use_priors or pt_fixed_var.any():
        return None
    fixed_idx = np.flatnonzero(kf_fixed)
    c = problem.kf_poses[fixed_idx, :3, 3]
    if len(fixed_idx) >= 2 and np.max(np.linalg.norm(c - c[0], axis=1)) > 1e-6:
        return None
    order = np.argsort(problem.kf_ids, kind="stable")
    anchor = int(order[np.flatnonzero(kf_fixed[order])[0]])
    for k in order.tolist():
        if kf_fixed[k]:
            continue
        u = problem.kf_poses[k, :3, 3] - problem.kf_poses[anchor, :3, 3]
        if np.linalg.norm(u) > 1e-6:
            return k, u
    return None


def _add_scale_gauge(graph, problem, options, kf_fixed, pt_fixed_var, use_priors) -> bool:
    """Hold the monocular scale when nothing else does; True if a gauge factor was added.

    The factor is a ``PoseTranslationPrior3D`` on the keyframe of
    :func:`scale_gauge_target` whose information acts only along the baseline
    direction ``u`` from the oldest fixed keyframe: it fixes
    ``u . (t_k - c_anchor)`` (the baseline length, to first order) with sigma
    ``scale_gauge_sigma`` and leaves the other directions free.
    """
    target = scale_gauge_target(problem, kf_fixed, pt_fixed_var, use_priors)
    if target is None:
        return False
    k, u = target
    model = gtsam.noiseModel.Gaussian.Information(_linear_info(u, options.scale_gauge_sigma))
    graph.add(gtsam.PoseTranslationPrior3D(X(k), problem.kf_poses[k, :3, 3].copy(), model))
    return True


def extract_result(problem: BAProblem, values: gtsam.Values, book: _Book):
    """Poses (K, 4, 4) and points (P, 3) from ``values`` (constants unchanged)."""
    poses = problem.kf_poses.copy()
    var_k = np.flatnonzero(book.kf_var)
    if len(var_k):
        poses[var_k] = poses_from_values(values)
    pts = problem.points.copy()
    var = np.flatnonzero(book.pt_var)
    if len(var):
        pts[var] = points_from_values(values)
    for j, (_, f) in book.smart_factors.items():
        tri = f.point(values)
        if tri.valid():
            pts[j] = np.asarray(tri.get(), dtype=float)
    return poses, pts


def prior_ray_norms(problem: BAProblem) -> np.ndarray:
    """||K^-1 (u, v, 1)|| of each prior's point as seen in the prior's keyframe.

    Uses that keyframe's observation of the point when there is one, else the
    projection of the initial point (the ray through the current estimate).
    """
    cam = problem.camera
    P = max(problem.num_points, 1)
    pj, pk = problem.prior_point, problem.prior_kf
    # projection of the current estimate (fallback)
    T = problem.kf_poses[pk]
    p_c = np.einsum("qji,qj->qi", T[:, :3, :3], problem.points[pj] - T[:, :3, 3])
    z = p_c[:, 2:3]
    b = np.where(z > 1e-9, p_c / np.maximum(z, 1e-9), [0.0, 0.0, 1.0])
    # the keyframe's own measurement where it has one
    obs_key = problem.obs_kf * P + problem.obs_point
    order = np.argsort(obs_key, kind="stable")
    prior_key = pk * P + pj
    pos = np.searchsorted(obs_key[order], prior_key)
    pos = np.minimum(pos, max(len(order) - 1, 0))
    if len(order):
        m = order[pos]
        hit = obs_key[m] == prior_key
        uv = problem.obs_uv[m[hit]]
        b[hit] = np.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, np.ones(len(uv))], 1)
    return np.linalg.norm(b, axis=1)
