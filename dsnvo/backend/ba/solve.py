"""The BA entry points :func:`optimize` and :func:`full_ba`: build, solve, judge outliers, solve again."""

from __future__ import annotations

import time
from dataclasses import replace

import gtsam
import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.errors import BackendError

from .budget import move_with_anchor, refine_points
from .graph import build_graph, extract_result, remove_observations, select_variables
from .options import BAOptions
from .problem import reprojection_errors, validate_problem
from .schur import MAX_DENSE, schur_lm


def _first_line(e: Exception) -> str:
    """First non-empty line of an exception's message (GTSAM's are multi-line)."""
    lines = [ln for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def _rms(e: np.ndarray) -> float:
    """Root mean square of ``e`` (0 for an empty array)."""
    return float(np.sqrt(np.mean(e**2))) if e.size else 0.0


#: ``BAOptions.solver`` -> GTSAM parameter class and optimizer
_SOLVERS = {
    "lm": (gtsam.LevenbergMarquardtParams, gtsam.LevenbergMarquardtOptimizer),
    "dogleg": (gtsam.DoglegParams, gtsam.DoglegOptimizer),
}


def _solve(graph, values, iterations: int, options: BAOptions, ordering=None):
    """Run ``options.solver`` on ``graph`` from ``values`` for at most ``iterations``.

    Stops on ``options.relative_error_tol`` (no absolute tolerance), eliminates in
    ``ordering`` with ``options.linear_solver``; returns ``(values, iterations)``.
    """
    param_cls, optimizer_cls = _SOLVERS[options.solver]
    params = param_cls()
    params.setLinearSolverType(options.linear_solver)
    if ordering is not None:
        params.setOrdering(ordering)
    params.setMaxIterations(int(iterations))
    params.setRelativeErrorTol(options.relative_error_tol)
    params.setAbsoluteErrorTol(0.0)
    opt = optimizer_cls(graph, values, params)
    result = opt.optimize()
    return result, int(opt.iterations())


class _GtsamRunner:
    """One problem on GTSAM: the factor graph, solved, with observations taken out between passes."""

    def __init__(self, problem: BAProblem, options: BAOptions):
        self.problem, self.options = problem, options
        self.graph, self.values, self.book = build_graph(problem, options)
        self.kf_fixed, self.pt_fixed, self.skipped = self.book.kf_fixed, self.book.pt_fixed, self.book.skipped

    @property
    def in_graph(self) -> np.ndarray:
        """(M,) bool, the observations that take part (fewer after :meth:`drop`)."""
        return self.book.in_graph

    def run(self, iterations: int, first: bool = False):
        """``(poses, points, iterations)`` after at most ``iterations`` from the last result."""
        try:
            self.values, it = _solve(self.graph, self.values, iterations, self.options, self.book.ordering)
        except RuntimeError as e:  # GTSAM's IndeterminantLinearSystemException and friends
            if first:
                raise BackendError(f"BA optimisation failed: {_first_line(e)}") from e
            raise
        return (*extract_result(self.problem, self.values, self.book), it)

    def drop(self, mask: np.ndarray) -> None:
        """Take the observations with ``mask`` (M,) True out of the problem."""
        remove_observations(self.graph, self.book, mask, self.problem, self.options)


class _SchurRunner:
    """One problem on :func:`.schur.schur_lm` (``solver="schur"``)."""

    def __init__(self, problem: BAProblem, options: BAOptions, sel):
        self.problem, self.options, self.sel = problem, options, sel
        self.kf_fixed, self.pt_fixed, self.skipped = sel.kf_fixed, sel.pt_fixed, sel.skipped
        self.in_graph = sel.in_graph.copy()
        self.poses, self.points = problem.kf_poses, problem.points

    def run(self, iterations: int, first: bool = False):
        """``(poses, points, iterations)`` after at most ``iterations`` from the last result."""
        self.poses, self.points, it = schur_lm(self.problem, self.options, self.sel, self.in_graph, self.poses,
                                               self.points, iterations)
        return self.poses.copy(), self.points.copy(), it

    def drop(self, mask: np.ndarray) -> None:
        """Take the observations with ``mask`` (M,) True out of the problem."""
        self.in_graph = self.in_graph & ~mask


def _runner(problem: BAProblem, options: BAOptions):
    """The solver of ``options.solver``; ``"schur"`` with smart factors or too large for dense blocks: GTSAM's LM."""
    if options.solver != "schur":
        return _GtsamRunner(problem, options)
    if options.factor != "generic":
        return _GtsamRunner(problem, replace(options, solver="lm"))
    sel = select_variables(problem, options)
    free_pts = np.count_nonzero(sel.pt_var & ~sel.pt_fixed)
    if np.count_nonzero(sel.kf_var) * free_pts * 18 > MAX_DENSE:
        return _GtsamRunner(problem, replace(options, solver="lm"))
    return _SchurRunner(problem, options, sel)


# --------------------------------------------------------------------------- main entry
def optimize(problem: BAProblem, options: BAOptions | None = None) -> BAResult:
    """Robust bundle adjustment of ``problem`` (``options.solver``: Schur LM, GTSAM LM or Dogleg); see the package.

    Parameters
    ----------
    problem : BAProblem
        Keyframes, points, observations and depth priors (checked by
        :func:`validate_problem`).
    options : BAOptions, optional
        Settings (default ``BAOptions()``).

    Returns
    -------
    BAResult
        See below.

    Raises
    ------
    BackendError
        For bad options or a malformed problem, an undefined gauge, or when
        GTSAM fails on the first pass.

    Notes
    -----
    Returns a :class:`BAResult` whose fixed keyframes / points are the input
    arrays bit for bit; ``initial_error`` / ``final_error`` are RMS of the 2-D
    reprojection residual norm (level-0 pixels) over the final inlier
    observations at the initial / final estimate; ``obs_inlier`` is False for
    observations that took part and ended beyond ``outlier_px * 2**level`` or
    behind the camera (observations left out of the graph, see below, are not
    judged and stay True); ``point_valid`` is False for free points with
    < ``min_obs`` judged inlier observations (their coordinates are still the
    optimised ones). ``time_s`` covers graph construction and optimisation.

    A free point with a single observation and no depth prior has an
    unobservable depth; it is left out of the graph (unchanged) and, with the
    default ``min_obs=2``, reported invalid.
    """
    options = options or BAOptions()
    options.validate()
    validate_problem(problem)
    t0 = time.perf_counter()
    runner = _runner(problem, options)
    poses, pts, iters = runner.run(options.max_iterations, first=True)
    err, front = reprojection_errors(problem, poses, pts)
    thresh = options.outlier_px * 2.0 ** problem.obs_level
    judged = runner.in_graph.copy()  # observations that took part in the optimisation
    inlier = ~judged | (front & (err <= thresh))
    n_out = int(np.count_nonzero(judged & ~inlier))
    if options.reoptimize_iterations > 0 and n_out > options.reoptimize_min_fraction * max(int(judged.sum()), 1):
        runner.drop(~inlier)
        try:
            poses, pts, it2 = runner.run(options.reoptimize_iterations)
            iters += it2
            err, front = reprojection_errors(problem, poses, pts)
            inlier = inlier & (~judged | (front & (err <= thresh)))
        except RuntimeError:
            pass  # e.g. a point lost all its inliers: keep the first pass
    if runner.skipped.any():
        # points over the max_points budget: moved with their anchor keyframe, refined with the
        # optimised poses fixed (structure-only Gauss-Newton), then judged like the others
        move_with_anchor(problem, poses, pts, runner.skipped)
        sk = runner.skipped[problem.obs_point]
        for _ in range(2):  # refine, reject, refine on the inliers, reject (like the LM passes)
            refine_points(problem, poses, pts, runner.skipped, inlier)
            err, front = reprojection_errors(problem, poses, pts)
            inlier = np.where(sk, front & (err <= thresh), inlier)
        judged = judged | sk
    kf_fixed, pt_fixed = runner.kf_fixed, runner.pt_fixed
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


def full_ba(problem: BAProblem, options: BAOptions | None = None) -> BAResult:
    """Full BA over all keyframes (``--final-ba``): only the oldest keyframe is the pose gauge.

    Equivalent to :func:`optimize` with ``n_gauge_kfs=1`` and the problem's own
    ``kf_fixed`` flags ignored; the scale is held by the depth priors when
    present and enabled, else by the range gauge between the first two
    keyframes (package docstring).

    Parameters
    ----------
    problem : BAProblem
        The whole map; its ``kf_fixed`` flags are ignored.
    options : BAOptions, optional
        Settings; ``n_gauge_kfs`` is replaced by 1.

    Returns
    -------
    BAResult
        As :func:`optimize`.
    """
    opts = replace(options or BAOptions(), n_gauge_kfs=1)
    p = replace(problem, kf_fixed=np.zeros(problem.num_keyframes, bool))
    return optimize(p, opts)


def warm_up() -> None:
    """Load the compiled kernels of the Schur solver (numba's on-disk cache) with a toy window, so
    the first real BA does not."""
    from dsnvo.backend.synthetic import make_scene, perturb

    sc = make_scene(seed=0, n_keyframes=3, n_points=20)
    optimize(perturb(sc, seed=1, keep=np.arange(3) < 2), BAOptions(solver="schur"))
