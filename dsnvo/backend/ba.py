"""Keyframe bundle adjustment on GTSAM (local window and full), with depth priors.

The algorithm is the local BA of SVO / CNN-SVO (Forster et al., ICRA 2014;
Loo et al., ICRA 2019, "CNN-SVO + BA"): minimise the robust reprojection error

    sum_ij rho( || pi(T_w_ci^-1 p_j) - u_ij ||^2 / (sigma_px 2^L_ij)^2 )
  + sum_q  rho( (z_q - d_q)^2 / sigma_q^2 )                         (depth priors)

over the non-fixed keyframe poses ``T_w_c`` and points ``p_w`` with
Levenberg-Marquardt, ``rho`` the Huber M-estimator, then reject observations
whose reprojection error exceeds ``outlier_px * 2^L`` and drop points left
with fewer than ``min_obs`` inlier observations (ORB-SLAM / SVO convention).

Gauge. Monocular BA is invariant to a 7-dof similarity (6 dof pose + scale).
``optimize`` fixes it explicitly (cf. GTSAM ``examples/SFMExample.py``):

* the keyframes flagged ``kf_fixed`` and the ``n_gauge_kfs`` oldest keyframes
  (smallest ``kf_ids``) are constants of the graph (not variables; in smart
  mode variables pinned by a 1e-7 prior) and come back bit-identical; this
  removes the 6 pose dof;
* scale: two fixed keyframes with a baseline, any fixed point, or depth priors
  fix it. If none of these is present (``n_gauge_kfs=1`` without priors, e.g.
  ``full_ba`` of a monocular run) a ``PoseTranslationPrior3D`` acting only
  along the baseline from the oldest fixed keyframe to the next keyframe holds
  that baseline length at its initial value (sigma ``scale_gauge_sigma`` m),
  so the problem is well posed and the result keeps the front end's scale,
  drift included. Points observed only by fixed keyframes are the caller's
  business: flag them ``point_fixed`` (fixed points seen by no free keyframe
  are left out of the graph).

Incremental variant: not provided, because it is slower here for a worse
result. Measured (``benchmarks/ba_speed.py --isam2``, 1,000 points): adding
the 10th keyframe to a ``gtsam.ISAM2`` that holds the optimised 9-keyframe
window takes ~0.6-0.8 s and leaves 0.015 m mean pose error, whereas one batch
LM of the whole 10-keyframe window takes ~0.3 s for 0.010 m. A forward-moving
camera's new keyframe observes most of the window's points, so iSAM2
re-eliminates almost the whole Bayes tree anyway, and its relinearisation
thresholds stop short of the batch optimum; a sliding window would also need
the marginalisation of ``IncrementalFixedLagSmoother``, and the stateless
``BAProblem`` contract would have to become a stateful session.

Speed notes: the projection factors of the variable keyframes are inserted
in C++ (``gtsam.utilities.insertProjectionFactors``), points are eliminated
before poses, and ``NonlinearEquality`` is avoided (it made elimination ~5x
slower): fixed keyframes are constants whose observations are
``TriangulationFactorCal3_S2`` on the point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.errors import BackendError

from .convert import points_from_values, pose_to_gtsam, poses_from_values
from .depth_prior import depth_prior_factor


@dataclass
class BAOptions:
    """Bundle-adjustment settings (pixels at pyramid level 0 unless stated).

    sigma_px : float
        One-sigma pixel noise of a level-0 measurement; level ``L`` uses
        ``sigma_px * 2**L``.
    huber_k : float
        Huber threshold in sigmas of the whitened reprojection residual (1.345
        = 95 % efficiency under Gaussian noise).
    huber_px : float | None
        If given, overrides ``huber_k`` with a threshold in level-0 pixels
        (``huber_k = huber_px / sigma_px``).
    outlier_px : float
        After optimisation an observation at level ``L`` is an outlier when its
        reprojection error norm exceeds ``outlier_px * 2**L`` pixels (or the
        point is behind the camera).
    min_obs : int
        Non-fixed points with fewer inlier observations are dropped
        (``point_valid = False``).
    max_iterations : int
        Levenberg-Marquardt iterations of the main pass.
    reoptimize_iterations : int
        If outliers were rejected, a second LM pass without them runs for this
        many iterations (0 disables it).
    reoptimize_min_fraction : float
        ... and only when more than this fraction of the judged observations
        were rejected (a handful of outliers among thousands barely moves the
        optimum; the second pass would cost as much as the first). 0: whenever
        any observation was rejected.
    n_gauge_kfs : int
        The oldest ``n_gauge_kfs`` keyframes (smallest ``kf_ids``) are held
        fixed in addition to ``kf_fixed``. 2 (default, SVO-style local BA)
        fixes pose and scale; 1 fixes the pose only and leaves the scale to
        depth priors or the range gauge (see module docstring). 0 is allowed
        only when the problem itself fixes a keyframe.
    scale_gauge_sigma : float
        Metres; sigma of the range factor that fixes the scale when nothing
        else does.
    use_depth_priors : bool
        Add the problem's depth priors as factors.
    depth_prior_huber : float | None
        Huber threshold of the depth priors in sigmas (None: Gaussian).
    depth_prior_factor : str
        ``"range"`` (C++ ``RangeFactor3D`` on the observed ray, fast) or
        ``"custom"`` (Python ``CustomFactor`` with the exact z-residual); see
        :mod:`dsnvo.backend.depth_prior`.
    factor : str
        ``"generic"``: one ``GenericProjectionFactorCal3_S2`` per observation,
        points are variables. ``"smart"``: ``SmartProjectionPoseFactorCal3_S2``
        per free point without depth prior (the point is eliminated and
        re-triangulated; one isotropic noise per point, set by its finest
        observation level, and no Huber: GTSAM's smart factors take a plain
        Gaussian); fixed points and points with depth priors stay generic.
    solver : str
        Only ``"lm"`` (Levenberg-Marquardt, GTSAM defaults otherwise).
    relative_error_tol : float
        LM stops when the relative decrease of the error is below this (early
        stop; 1e-3 saves 1-2 iterations of a warm window for < 0.1 % of error).
    linear_solver : str
        GTSAM ``LevenbergMarquardtParams.setLinearSolverType`` (the points-first
        Schur ordering is always used; measured in ``benchmarks/ba_speed.py``:
        MULTIFRONTAL_CHOLESKY ~ SEQUENTIAL_CHOLESKY, QR ~3x slower, COLAMD ordering
        no faster, METIS crashed GTSAM 4.3's Python build).
    max_points : int | None
        Point budget of a window (speed): when more free points than this have
        observations, the best observed point of each image cell (``grid`` cells
        of the point's oldest observing keyframe; most observations, then depth
        prior, then lowest index) is taken, then the second best per cell, and so
        on. Points left out of the graph are moved rigidly with the pose
        correction of that keyframe, refined with the optimised poses fixed
        (a few vectorised Gauss-Newton steps) and judged like the others
        (outlier observations, ``point_valid``). None: every point.
        Off by default: the real KITTI 06/07 windows hold < 500 free points
        (300 raised 06 stereo's ATE from 0.022 to 0.038 m), and on the
        1,000-point synthetic benchmark window (``track4``, cold start) a budget
        of 500 / 700 gave 3x the pose error of every point (300: +15 %) while
        making the window 2.5-5x faster; the selection needs more work before
        it can be a default (issue 13).
    grid : tuple[int, int]
        Columns x rows of the cells of ``max_points``.
    """

    sigma_px: float = 1.0
    huber_k: float = 1.345
    huber_px: float | None = None
    outlier_px: float = 3.0
    min_obs: int = 2
    max_iterations: int = 10
    reoptimize_iterations: int = 3
    n_gauge_kfs: int = 2
    scale_gauge_sigma: float = 1e-4
    use_depth_priors: bool = True
    depth_prior_huber: float | None = 1.345
    depth_prior_factor: str = "range"
    factor: str = "generic"
    solver: str = "lm"
    relative_error_tol: float = 1e-3
    linear_solver: str = "MULTIFRONTAL_CHOLESKY"
    max_points: int | None = None
    reoptimize_min_fraction: float = 0.01
    grid: tuple = (8, 4)

    def validate(self) -> None:
        if not (self.sigma_px > 0 and np.isfinite(self.sigma_px)):
            raise BackendError(f"BAOptions.sigma_px must be > 0, got {self.sigma_px}")
        k = self.huber_px / self.sigma_px if self.huber_px is not None else self.huber_k
        if not (k > 0):
            raise BackendError(f"BAOptions Huber threshold must be > 0, got {k}")
        if not (self.outlier_px > 0):
            raise BackendError(f"BAOptions.outlier_px must be > 0, got {self.outlier_px}")
        if self.min_obs < 1 or self.max_iterations < 1 or self.n_gauge_kfs < 0 or self.reoptimize_iterations < 0:
            raise BackendError("BAOptions: min_obs, max_iterations >= 1 and n_gauge_kfs, reoptimize_iterations >= 0")
        if self.factor not in ("generic", "smart"):
            raise BackendError(f"BAOptions.factor must be 'generic' or 'smart', got {self.factor!r}")
        if self.depth_prior_factor not in ("range", "custom"):
            raise BackendError(
                f"BAOptions.depth_prior_factor must be 'range' or 'custom', got {self.depth_prior_factor!r}"
            )
        if self.solver != "lm":
            raise BackendError(f"BAOptions.solver must be 'lm', got {self.solver!r}")
        if self.linear_solver not in ("MULTIFRONTAL_CHOLESKY", "SEQUENTIAL_CHOLESKY", "MULTIFRONTAL_QR", "SEQUENTIAL_QR"):
            raise BackendError(f"BAOptions.linear_solver: unknown GTSAM linear solver {self.linear_solver!r}")
        if self.max_points is not None and self.max_points < 1:
            raise BackendError(f"BAOptions.max_points must be >= 1 or None, got {self.max_points}")

    @property
    def huber_sigmas(self) -> float:
        return self.huber_px / self.sigma_px if self.huber_px is not None else self.huber_k


# --------------------------------------------------------------------------- validation
def _check_index(name: str, idx: np.ndarray, n: int) -> None:
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise BackendError(f"BAProblem.{name}: index out of range [0, {n}) (min {idx.min()}, max {idx.max()})")


def validate_problem(problem: BAProblem) -> None:
    """Raise :class:`BackendError` naming the first malformed field."""
    K, P, M = problem.num_keyframes, problem.num_points, problem.num_observations
    cam = problem.camera
    if not all(np.isfinite(v) for v in (cam.fx, cam.fy, cam.cx, cam.cy)) or cam.fx <= 0 or cam.fy <= 0:
        raise BackendError(f"BAProblem.camera: bad intrinsics {cam}")
    if K == 0:
        raise BackendError("BAProblem: no keyframes")
    shapes = {
        "kf_poses": (problem.kf_poses, (K, 4, 4)),
        "kf_fixed": (problem.kf_fixed, (K,)),
        "points": (problem.points, (P, 3)),
        "point_fixed": (problem.point_fixed, (P,)),
        "obs_point": (problem.obs_point, (M,)),
        "obs_uv": (problem.obs_uv, (M, 2)),
        "obs_level": (problem.obs_level, (M,)),
    }
    for name, (a, shape) in shapes.items():
        if a.shape != shape:
            raise BackendError(f"BAProblem.{name}: shape {a.shape}, expected {shape}")
    Q = len(problem.prior_point)
    for name in ("prior_kf", "prior_depth", "prior_sigma"):
        if getattr(problem, name).shape != (Q,):
            raise BackendError(f"BAProblem.{name}: shape {getattr(problem, name).shape}, expected ({Q},)")
    for name in ("kf_poses", "points", "obs_uv", "prior_depth", "prior_sigma"):
        a = getattr(problem, name)
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a.reshape(len(a), -1)))[0, 0]
            raise BackendError(f"BAProblem.{name}: non-finite value at index {bad}")
    R = problem.kf_poses[:, :3, :3]
    err = np.abs(np.einsum("kij,kil->kjl", R, R) - np.eye(3)).max(axis=(1, 2)) if K else np.zeros(0)
    # Round-off drift (a front end composing many increments) is projected back onto SO(3)
    # by convert.pose_to_gtsam; only a clearly non-rigid matrix is an input error.
    if np.any(err > 1e-3) or np.any(np.abs(problem.kf_poses[:, 3] - [0, 0, 0, 1]) > 1e-9):
        bad = int(np.argmax(err))
        raise BackendError(f"BAProblem.kf_poses[{bad}]: not a rigid transform (|R^T R - I| = {err[bad]:.2g})")
    if len(np.unique(problem.kf_ids)) != K:
        raise BackendError("BAProblem.kf_ids: duplicate keyframe ids")
    _check_index("obs_kf", problem.obs_kf, K)
    _check_index("obs_point", problem.obs_point, P)
    _check_index("prior_point", problem.prior_point, P)
    _check_index("prior_kf", problem.prior_kf, K)
    if M and (problem.obs_level.min() < 0 or problem.obs_level.max() > 16):
        raise BackendError(f"BAProblem.obs_level: levels must be in [0, 16], got max {problem.obs_level.max()}")
    if Q and (np.any(problem.prior_depth <= 0) or np.any(problem.prior_sigma <= 0)):
        raise BackendError("BAProblem.prior_depth / prior_sigma must be > 0")


# --------------------------------------------------------------------------- helpers
def reprojection_errors(problem: BAProblem, kf_poses: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: residual norm in level-0 pixels (M,) and in-front flag (M,) bool."""
    T = kf_poses[problem.obs_kf]
    p_w = points[problem.obs_point]
    p_c = np.einsum("mji,mj->mi", T[:, :3, :3], p_w - T[:, :3, 3])
    front = p_c[:, 2] > 1e-9
    z = np.where(front, p_c[:, 2], 1.0)
    cam = problem.camera
    uv = np.stack([cam.fx * p_c[:, 0] / z + cam.cx, cam.fy * p_c[:, 1] / z + cam.cy], axis=1)
    return np.linalg.norm(uv - problem.obs_uv, axis=1), front


#: Variable keys: point ``j`` is key ``j``, keyframe ``k`` is ``_KF0 + k``. Plain
#: integers below 2**53, so GTSAM's bulk ``insertProjectionFactors`` (which
#: takes landmark keys as a float vector) can address them exactly.
_KF0 = 1 << 40


def X(k: int) -> int:
    return _KF0 + int(k)


def L(j: int) -> int:
    return int(j)


def _first_line(e: Exception) -> str:
    lines = [ln for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2))) if e.size else 0.0


def gauge_keyframes(problem: BAProblem, n_gauge_kfs: int) -> np.ndarray:
    """(K,) bool: ``kf_fixed`` or among the ``n_gauge_kfs`` smallest ``kf_ids``."""
    fixed = problem.kf_fixed.astype(bool).copy()
    order = np.argsort(problem.kf_ids, kind="stable")
    fixed[order[:n_gauge_kfs]] = True
    return fixed


def _lm(graph, values, iterations: int, rel_tol: float, ordering=None, linear_solver: str = "MULTIFRONTAL_CHOLESKY"):
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType(linear_solver)
    if ordering is not None:
        params.setOrdering(ordering)
    params.setMaxIterations(int(iterations))
    params.setRelativeErrorTol(rel_tol)
    params.setAbsoluteErrorTol(0.0)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = opt.optimize()
    return result, int(opt.iterations())


# --------------------------------------------------------------------------- main entry
def optimize(problem: BAProblem, options: BAOptions | None = None) -> BAResult:
    """Robust LM bundle adjustment of ``problem``; see the module docstring.

    Returns a :class:`BAResult` whose fixed keyframes / points are the input
    arrays bit for bit; ``initial_error`` / ``final_error`` are RMS of the 2-D
    reprojection residual norm (level-0 pixels) over the final inlier
    observations at the initial / final estimate; ``obs_inlier`` is False for
    observations that took part and ended beyond ``outlier_px * 2**level`` or
    behind the camera (observations left out of the graph, see below, are not
    judged and stay True); ``point_valid`` is False for free points with
    < ``min_obs`` judged inlier observations (their coordinates are still the
    optimised ones). ``time_s`` covers graph
    construction and optimisation.

    A free point with a single observation and no depth prior has an
    unobservable depth; it is left out of the graph (unchanged) and, with the
    default ``min_obs=2``, reported invalid.
    """
    options = options or BAOptions()
    options.validate()
    validate_problem(problem)
    t0 = time.perf_counter()
    graph, values, book = _build_graph(problem, options)
    try:
        result, iters = _lm(graph, values, options.max_iterations, options.relative_error_tol, book.ordering,
                            options.linear_solver)
    except RuntimeError as e:  # GTSAM's IndeterminantLinearSystemException and friends
        raise BackendError(f"BA optimisation failed: {_first_line(e)}") from e
    poses, pts = _extract(problem, result, book)
    err, front = reprojection_errors(problem, poses, pts)
    thresh = options.outlier_px * 2.0 ** problem.obs_level
    judged = book.in_graph.copy()  # observations that took part in the optimisation
    inlier = ~judged | (front & (err <= thresh))
    n_out = int(np.count_nonzero(judged & ~inlier))
    if options.reoptimize_iterations > 0 and n_out > options.reoptimize_min_fraction * max(int(judged.sum()), 1):
        _remove_observations(graph, book, ~inlier, problem, options)
        try:
            result2, it2 = _lm(graph, result, options.reoptimize_iterations, options.relative_error_tol, book.ordering,
                                options.linear_solver)
            iters += it2
            poses, pts = _extract(problem, result2, book)
            err, front = reprojection_errors(problem, poses, pts)
            inlier = inlier & (~judged | (front & (err <= thresh)))
        except RuntimeError:
            pass  # e.g. a point lost all its inliers: keep the first pass
    if book.skipped.any():
        # points over the max_points budget: moved with their anchor keyframe, refined with the
        # optimised poses fixed (structure-only Gauss-Newton), then judged like the others
        _move_with_anchor(problem, poses, pts, book.skipped)
        sk = book.skipped[problem.obs_point]
        for _ in range(2):  # refine, reject, refine on the inliers, reject (like the LM passes)
            _refine_points(problem, poses, pts, book.skipped, inlier)
            err, front = reprojection_errors(problem, poses, pts)
            inlier = np.where(sk, front & (err <= thresh), inlier)
        judged = judged | sk
    kf_fixed, pt_fixed = book.kf_fixed, book.pt_fixed
    poses[kf_fixed] = problem.kf_poses[kf_fixed]
    pts[pt_fixed] = problem.points[pt_fixed]
    n_in = np.bincount(problem.obs_point[inlier & judged], minlength=problem.num_points)
    point_valid = pt_fixed | (n_in >= options.min_obs)
    err0, _ = reprojection_errors(problem, problem.kf_poses, problem.points)
    return BAResult(
        kf_poses=poses,
        points=pts,
        obs_inlier=inlier,
        point_valid=point_valid,
        initial_error=_rms(err0[inlier & judged]),
        final_error=_rms(err[inlier & judged]),
        iterations=iters,
        time_s=time.perf_counter() - t0,
    )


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


def _build_graph(problem: BAProblem, options: BAOptions):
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
    K, P, M = problem.num_keyframes, problem.num_points, problem.num_observations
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
        skipped = pt_in & ~pt_fixed & ~_budget_points(problem, pt_in & ~pt_fixed, n_obs, has_prior, options)
        pt_in = pt_in & ~skipped
    smart = np.zeros(P, bool)
    if options.factor == "smart":
        smart = pt_in & ~pt_fixed & ~has_prior
    pt_var = pt_in & ~smart
    kf_var = ~kf_fixed if not smart.any() else np.ones(K, bool)
    in_graph = pt_in[problem.obs_point] & (kf_var[problem.obs_kf] | pt_var[problem.obs_point])
    in_graph &= ~(kf_fixed[problem.obs_kf] & pt_fixed[problem.obs_point])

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


def _anchor_keyframes(problem: BAProblem) -> np.ndarray:
    """(P,) index of each point's oldest observing keyframe (smallest kf_id), -1 if unobserved."""
    P = problem.num_points
    rank = np.argsort(np.argsort(problem.kf_ids, kind="stable"), kind="stable")  # 0 = oldest
    best = np.full(P, np.iinfo(np.int64).max)
    np.minimum.at(best, problem.obs_point, rank[problem.obs_kf])
    order = np.argsort(problem.kf_ids, kind="stable")
    return np.where(best < len(rank), order[np.minimum(best, len(rank) - 1)], -1)


def _budget_points(problem: BAProblem, cand: np.ndarray, n_obs, has_prior, options: BAOptions) -> np.ndarray:
    """(P,) bool: the ``max_points`` candidates kept, best observed first in each image cell (BAOptions)."""
    P = problem.num_points
    anchor = _anchor_keyframes(problem)
    # the anchor keyframe's observation of each point (first one in obs order)
    uv = np.zeros((P, 2))
    m = np.flatnonzero(anchor[problem.obs_point] == problem.obs_kf)
    first = np.full(P, -1)
    first[problem.obs_point[m[::-1]]] = m[::-1]
    ok = first >= 0
    uv[ok] = problem.obs_uv[first[ok]]
    gx, gy = int(options.grid[0]), int(options.grid[1])
    cx = np.clip((uv[:, 0] * gx / max(problem.camera.width, 1)).astype(int), 0, gx - 1)
    cy = np.clip((uv[:, 1] * gy / max(problem.camera.height, 1)).astype(int), 0, gy - 1)
    cell = (np.maximum(anchor, 0) * gy + cy) * gx + cx
    idx = np.flatnonzero(cand)
    # sort by cell, then best first: most observations, depth prior, lowest index
    o = np.lexsort((idx, ~has_prior[idx], -n_obs[idx], cell[idx]))
    srt, c = idx[o], cell[idx][o]
    start = np.r_[0, np.flatnonzero(np.diff(c)) + 1]
    rank_in_cell = np.arange(len(srt)) - np.repeat(start, np.diff(np.r_[start, len(srt)]))
    # round robin over cells: every cell's best, then every cell's second best, ...
    pick = srt[np.lexsort((np.arange(len(srt)), rank_in_cell))[: options.max_points]]
    keep = np.zeros(P, bool)
    keep[pick] = True
    return keep


def _move_with_anchor(problem: BAProblem, poses: np.ndarray, pts: np.ndarray, which: np.ndarray) -> None:
    """Points ``which`` (P,) move rigidly with their anchor keyframe's correction (in place)."""
    anchor = _anchor_keyframes(problem)
    for k in np.unique(anchor[which & (anchor >= 0)]).tolist():
        sel = which & (anchor == k)
        D = poses[k] @ np.linalg.inv(problem.kf_poses[k])
        pts[sel] = pts[sel] @ D[:3, :3].T + D[:3, 3]


def _refine_points(problem: BAProblem, poses, pts, which, inlier, iterations: int = 2) -> None:
    """Gauss-Newton on the points ``which`` with the poses fixed, all points at once (in place).

    Inlier observations only, Huber weights at 2 px (level-0 units), no weight for
    an observation behind its camera; a point whose normal matrix is
    ill-conditioned (fewer than two useful rays) keeps its position.
    """
    cam = problem.camera
    m = np.flatnonzero(which[problem.obs_point] & inlier)
    if not len(m):
        return
    m = m[np.argsort(problem.obs_point[m], kind="stable")]  # grouped by point for reduceat
    j, k = problem.obs_point[m], problem.obs_kf[m]
    starts = np.r_[0, np.flatnonzero(np.diff(j)) + 1]
    idx = j[starts]
    R, t = poses[k, :3, :3], poses[k, :3, 3]
    Rt = np.transpose(R, (0, 2, 1))
    w_lvl = 1.0 / 4.0 ** problem.obs_level[m]
    f = np.array([cam.fx, cam.fy])
    c = np.array([cam.cx, cam.cy])
    for _ in range(iterations):
        p_c = (Rt @ (pts[j] - t)[:, :, None])[:, :, 0]
        z = p_c[:, 2]
        good = z > 1e-6
        zs = np.where(good, z, 1.0)
        r = f * p_c[:, :2] / zs[:, None] + c - problem.obs_uv[m]
        # d(uv)/d(p_w) = d(uv)/d(p_c) R^T, rows u and v
        Ju = (cam.fx / zs)[:, None] * (Rt[:, 0] - (p_c[:, 0] / zs)[:, None] * Rt[:, 2])
        Jv = (cam.fy / zs)[:, None] * (Rt[:, 1] - (p_c[:, 1] / zs)[:, None] * Rt[:, 2])
        nr = np.sqrt((r**2).sum(1) * w_lvl)
        w = w_lvl * np.where(nr <= 2.0, 1.0, 2.0 / np.maximum(nr, 1e-12)) * good
        JJ = (Ju[:, :, None] * Ju[:, None, :] + Jv[:, :, None] * Jv[:, None, :]) * w[:, None, None]
        Jr = (Ju * r[:, :1] + Jv * r[:, 1:]) * w[:, None]
        H = np.add.reduceat(JJ, starts, axis=0)
        g = np.add.reduceat(Jr, starts, axis=0)
        # well conditioned: smallest eigenvalue not negligible against the largest
        ev = np.linalg.eigvalsh(H)
        ok = ev[:, 0] > 1e-8 * np.maximum(ev[:, 2], 1e-300)
        if not ok.any():
            return
        pts[idx[ok]] -= np.linalg.solve(H[ok], g[ok][..., None])[..., 0]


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
    for k, j, d, s, b in zip(*args, _prior_ray_norms(problem)[q].tolist()):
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


def _remove_observations(graph, book: _Book, drop: np.ndarray, problem: BAProblem, options: BAOptions) -> None:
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


def _add_scale_gauge(graph, problem, options, kf_fixed, pt_fixed_var, use_priors) -> bool:
    """Hold the monocular scale when nothing else does; True if a gauge factor was added.

    The factor is a ``PoseTranslationPrior3D`` on the next-oldest free
    keyframe whose information acts only along the baseline direction ``u``
    from the oldest fixed keyframe: it fixes ``u . (t_k - c_anchor)`` (the
    baseline length, to first order) with sigma ``scale_gauge_sigma`` and
    leaves the other directions free.
    """
    if use_priors or pt_fixed_var.any():
        return False
    fixed_idx = np.flatnonzero(kf_fixed)
    c = problem.kf_poses[fixed_idx, :3, 3]
    if len(fixed_idx) >= 2 and np.max(np.linalg.norm(c - c[0], axis=1)) > 1e-6:
        return False
    order = np.argsort(problem.kf_ids, kind="stable")
    anchor = int(order[np.flatnonzero(kf_fixed[order])[0]])
    for k in order.tolist():
        if kf_fixed[k]:
            continue
        u = problem.kf_poses[k, :3, 3] - problem.kf_poses[anchor, :3, 3]
        if np.linalg.norm(u) > 1e-6:
            model = gtsam.noiseModel.Gaussian.Information(_linear_info(u, options.scale_gauge_sigma))
            graph.add(gtsam.PoseTranslationPrior3D(X(k), problem.kf_poses[k, :3, 3].copy(), model))
            return True
    return False


def _extract(problem: BAProblem, values: gtsam.Values, book: _Book):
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


def _prior_ray_norms(problem: BAProblem) -> np.ndarray:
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


def full_ba(problem: BAProblem, options: BAOptions | None = None) -> BAResult:
    """Full BA over all keyframes (``--final-ba``): only the oldest keyframe is the pose gauge.

    Equivalent to :func:`optimize` with ``n_gauge_kfs=1`` and the problem's own
    ``kf_fixed`` flags ignored; the scale is held by the depth priors when
    present and enabled, else by the range gauge between the first two
    keyframes (module docstring).
    """
    opts = replace(options or BAOptions(), n_gauge_kfs=1)
    p = replace(problem, kf_fixed=np.zeros(problem.num_keyframes, bool))
    return optimize(p, opts)
