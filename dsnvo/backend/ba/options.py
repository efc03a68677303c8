"""Bundle-adjustment settings (:class:`BAOptions`, config table ``backend.ba``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.errors import BackendError


@dataclass
class BAOptions:
    """Bundle-adjustment settings (pixels at pyramid level 0 unless stated).

    sigma_px : One-sigma pixel noise of a level-0 measurement; level ``L`` uses
        ``sigma_px * 2**L``.
    huber_k : Huber threshold in sigmas of the whitened reprojection residual (1.345
        = 95 % efficiency under Gaussian noise).
    huber_px : If given, overrides ``huber_k`` with a threshold in level-0 pixels
        (``huber_k = huber_px / sigma_px``).
    outlier_px : After optimisation an observation at level ``L`` is an outlier when its
        reprojection error norm exceeds ``outlier_px * 2**L`` pixels (or the
        point is behind the camera).
    min_obs : Non-fixed points with fewer inlier observations are dropped
        (``point_valid = False``).
    max_iterations : Iterations of the main solver pass.
    reoptimize_iterations : If outliers were rejected, a second solver pass without them runs for this
        many iterations (0 disables it).
    reoptimize_min_fraction : ... and only when more than this fraction of the judged observations
        were rejected (a handful of outliers among thousands barely moves the
        optimum; the second pass would cost as much as the first). 0: whenever
        any observation was rejected.
    n_gauge_kfs : The oldest ``n_gauge_kfs`` keyframes (smallest ``kf_ids``) are held
        fixed in addition to ``kf_fixed``. 2 (default, SVO-style local BA)
        fixes pose and scale; 1 fixes the pose only and leaves the scale to
        depth priors or the range gauge (see :mod:`dsnvo.backend.ba`). 0 is allowed
        only when the problem itself fixes a keyframe.
    scale_gauge_sigma : Metres; sigma of the range factor that fixes the scale when nothing
        else does.
    use_depth_priors : Add the problem's depth priors as factors.
    depth_prior_huber : Huber threshold of the depth priors in sigmas (None: Gaussian).
    depth_prior_factor : ``"range"`` (C++ ``RangeFactor3D`` on the observed ray, fast) or
        ``"custom"`` (Python ``CustomFactor`` with the exact z-residual); see
        :mod:`dsnvo.backend.depth_prior`.
    factor : ``"generic"``: one ``GenericProjectionFactorCal3_S2`` per observation,
        points are variables. ``"smart"``: ``SmartProjectionPoseFactorCal3_S2``
        per free point without depth prior (the point is eliminated and
        re-triangulated; one isotropic noise per point, set by its finest
        observation level, and no Huber: GTSAM's smart factors take a plain
        Gaussian); fixed points and points with depth priors stay generic.
    solver : Nonlinear optimiser. ``"schur"`` (default): GTSAM's Levenberg-Marquardt
        steps on the same cost, computed by dsnvo with the points eliminated by
        their 3x3 blocks and a dense reduced camera system
        (:mod:`dsnvo.backend.ba.schur`: poses within 1e-6 m of ``"lm"`` on the
        test windows, 4-6x faster), for generic factors and windows: with
        ``factor="smart"``, or when the dense blocks exceed ``schur.MAX_DENSE``
        numbers (e.g. ``full_ba`` of a long run), GTSAM's LM solves the problem.
        ``"lm"``: ``gtsam.LevenbergMarquardtOptimizer``; ``"dogleg"``:
        ``gtsam.DoglegOptimizer`` (Powell's dog leg with a trust region); GTSAM
        defaults otherwise. The GTSAM solvers use the same
        iterations and tolerance, ``linear_solver`` and the points-first ordering.
    relative_error_tol : The solver stops when the relative decrease of the error is below this (early
        stop; 1e-3 saves 1-2 iterations of a warm window for < 0.1 % of error).
    linear_solver : GTSAM ``NonlinearOptimizerParams.setLinearSolverType`` (the points-first
        Schur ordering is always used; measured in ``benchmarks/ba_speed.py``:
        MULTIFRONTAL_CHOLESKY ~ SEQUENTIAL_CHOLESKY, QR ~3x slower, COLAMD ordering
        no faster, METIS crashed GTSAM 4.3's Python build).
    max_points : Point budget of a window (speed): when more free points than this have
        observations, the best observed point of each image cell (``grid`` cells
        of the point's oldest observing keyframe; most observations, then depth
        prior, then lowest index) is taken, then the second best per cell, and so
        on. Points left out of the graph are moved rigidly with the pose
        correction of that keyframe, refined with the optimised poses fixed
        (a few vectorised Gauss-Newton steps) and judged like the others
        (outlier observations, ``point_valid``). None: every point.
        Off by default: the real KITTI 06/07 windows hold < 500 free points
        (300 raised 06 stereo's ATE from 0.022 to 0.038 m), and on the
        1,000-point synthetic benchmark window the mean pose error over 6 noise
        draws (``python benchmarks/ba_speed.py --noise-seeds 6``) is, every point /
        300 / 500: 0.0075 / 0.0147 / 0.0065 m with full visibility, 0.0079 /
        0.0102 / 0.0115 m with ``track4``, while the window is 1.6-2.2x faster
        (one noise draw, as before, ranked them wrongly); the selection needs more
        work before it can be a default.
    grid : Columns x rows of the cells of ``max_points``.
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
    solver: str = "schur"
    relative_error_tol: float = 1e-3
    linear_solver: str = "MULTIFRONTAL_CHOLESKY"
    max_points: int | None = None
    reoptimize_min_fraction: float = 0.01
    grid: tuple = (8, 4)

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.BackendError` naming the first bad setting."""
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
        if self.solver not in ("lm", "dogleg", "schur"):
            raise BackendError(f"BAOptions.solver must be 'lm', 'dogleg' or 'schur', got {self.solver!r}")
        if self.linear_solver not in ("MULTIFRONTAL_CHOLESKY", "SEQUENTIAL_CHOLESKY", "MULTIFRONTAL_QR", "SEQUENTIAL_QR"):
            raise BackendError(f"BAOptions.linear_solver: unknown GTSAM linear solver {self.linear_solver!r}")
        if self.max_points is not None and self.max_points < 1:
            raise BackendError(f"BAOptions.max_points must be >= 1 or None, got {self.max_points}")

    @property
    def huber_sigmas(self) -> float:
        """Huber threshold of the reprojection factors, in sigmas (``huber_px / sigma_px`` or ``huber_k``)."""
        return self.huber_px / self.sigma_px if self.huber_px is not None else self.huber_k
