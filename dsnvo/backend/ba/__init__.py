"""Keyframe bundle adjustment (local window and full), with depth priors: GTSAM graphs and a Schur-complement LM.

The algorithm is the local BA of SVO / CNN-SVO (Forster et al., ICRA 2014;
Loo et al., ICRA 2019, "CNN-SVO + BA"): minimise the robust reprojection error

    sum_ij rho( || pi(T_w_ci^-1 p_j) - u_ij ||^2 / (sigma_px 2^L_ij)^2 )
  + sum_q  rho( (z_q - d_q)^2 / sigma_q^2 )                         (depth priors)

over the non-fixed keyframe poses ``T_w_c`` and points ``p_w`` with
Levenberg-Marquardt (``BAOptions.solver``: ``"schur"``, the default, takes
GTSAM's LM steps in dsnvo's own Schur-complement solver, :mod:`.schur`;
``"lm"`` and ``"dogleg"`` solve the GTSAM factor graph), ``rho`` the
Huber M-estimator, then reject observations whose reprojection error exceeds
``outlier_px * 2^L`` and drop points left with fewer than ``min_obs`` inlier
observations (ORB-SLAM / SVO convention).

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
``BAProblem`` contract would have to become stateful.

Speed notes: the projection factors of the variable keyframes are inserted
in C++ (``gtsam.utilities.insertProjectionFactors``), points are eliminated
before poses, and ``NonlinearEquality`` is avoided (it made elimination ~5x
slower): fixed keyframes are constants whose observations are
``TriangulationFactorCal3_S2`` on the point.
Modules: :mod:`.options` (:class:`BAOptions`), :mod:`.problem` (input checks,
reprojection errors, variable keys, gauge keyframes), :mod:`.graph` (factor
graph construction and read-back), :mod:`.budget` (the ``max_points`` budget),
:mod:`.solve` (:func:`optimize`, :func:`full_ba`), :mod:`.schur` (the Schur-complement LM).
"""

from __future__ import annotations

from .graph import build_graph
from .options import BAOptions
from .problem import L, X, gauge_keyframes, reprojection_errors, validate_problem
from .solve import full_ba, optimize

__all__ = [
    "BAOptions",
    "optimize",
    "full_ba",
    "reprojection_errors",
    "validate_problem",
    "gauge_keyframes",
    "X",
    "L",
    "build_graph",
]
