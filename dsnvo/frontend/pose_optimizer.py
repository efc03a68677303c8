"""Motion-only and structure-only optimisation (Forster et al. 2014, sec. IV-C).

Pose: Gauss-Newton on the reprojection errors of the matched features,

    T_c_w* = argmin sum_i w_i || (u_i - pi(T_c_w p_i)) / 2**l_i ||^2,

with Tukey or Huber IRLS weights ``w_i`` at a scale from the median absolute
deviation of the errors (SVO ``pose_optimizer``), left update
``T_c_w <- exp(delta) T_c_w``, tangent order (rho, phi).
Structure: the same Gauss-Newton on a point's position from all its observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import SE3, transform_points

from .kernels.pose import pose_normal_equations

#: ``robust_kernel`` values.
ROBUST_KERNELS = ("tukey", "huber")


@dataclass
class PoseOptions:
    """Pose and structure optimisation (Forster et al. 2014, sec. IV-C).

    pose_max_iter : Gauss-Newton iterations of motion-only optimisation.
    robust_kernel : "tukey" or "huber" weights on reprojection errors,
        scale from the median absolute deviation (MAD).
    pose_outlier_px : reprojection error (px at level 0, times 2**level of the
        measurement) above which a match is an outlier after optimisation.
    pose_scale_rule : "svo" (default): the robust scale is the MAD of the initial
        errors, kept fixed, forced to 0.85 px after 5 iterations, and a step that
        raises the robust cost is rolled back (SVO ``pose_optimizer``); "irls":
        the MAD scale re-estimated every iteration, no rollback.
    pose_fix_scale_iter : with "svo", the iteration from which the scale is 0.85 px.
    structure_n_points : points whose position is refined from all their
        observations after each frame (SVO: 20).
    structure_max_iter : Gauss-Newton iterations per refined point.
    """

    pose_max_iter: int = 10
    robust_kernel: str = "tukey"
    pose_outlier_px: float = 2.0
    pose_scale_rule: str = "svo"
    pose_fix_scale_iter: int = 5
    structure_n_points: int = 20
    structure_max_iter: int = 5

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.pose_scale_rule not in ("svo", "irls"):
            raise ConfigError(f"frontend.pose_scale_rule must be 'svo' or 'irls', got {self.pose_scale_rule!r}")
        if self.robust_kernel not in ROBUST_KERNELS:
            raise ConfigError(f"frontend.robust_kernel must be one of {ROBUST_KERNELS}, got {self.robust_kernel!r}")
        if self.pose_max_iter < 1:
            raise ConfigError("frontend.pose_max_iter must be >= 1")


@dataclass
class PoseResult:
    """Outcome of :func:`optimize_pose`.

    T_c_w : (4, 4) world-to-camera pose.
    inliers : (N,) bool, the matches whose final error is below the outlier threshold.
    rms_px : RMS level-normalised reprojection error of the inliers (px; inf without inliers).
    iterations : Gauss-Newton iterations run.
    """

    T_c_w: np.ndarray
    inliers: np.ndarray
    rms_px: float
    iterations: int


def optimize_pose(
    T_c_w: np.ndarray,
    points_w: np.ndarray,
    uv: np.ndarray,
    level: np.ndarray,
    camera: PinholeCamera,
    kernel: str = "tukey",
    max_iter: int = 10,
    outlier_px: float = 2.0,
    scale_rule: str = "svo",
    fix_scale_iter: int = 5,
    fixed_scale_px: float = 0.85,
) -> PoseResult:
    """Refine ``T_c_w`` (4, 4) from world points (N, 3) and their level-0 pixels (N, 2).

    scale_rule "svo" (SVO ``optimizeGaussNewton``): the robust scale is the MAD of the
    initial errors, kept fixed, and forced to ``fixed_scale_px`` from iteration
    ``fix_scale_iter`` on; a step that increases the robust cost (sum of the kernel's rho at
    that scale) is rolled back and ends the optimisation. "irls": the MAD scale is re-estimated at every iteration, no rollback.
    """
    T = np.array(T_c_w, dtype=float)
    n = len(points_w)
    if n < 6:
        return PoseResult(T, np.zeros(n, bool), np.inf, 0)
    s = 1.0 / (2.0 ** np.asarray(level, float))
    it = 0
    P = np.ascontiguousarray(points_w, dtype=np.float64)
    U = np.ascontiguousarray(uv, dtype=np.float64)
    svo = scale_rule == "svo"
    fixed = 0.0
    chi2_prev, T_prev, scale_changed = np.inf, T, True
    for it in range(1, max_iter + 1):
        if svo and it - 1 == fix_scale_iter:
            fixed, scale_changed = float(fixed_scale_px), True
        H, g, chi2, scale = pose_normal_equations(T, P, U, s, camera.fx, camera.fy, camera.cx, camera.cy,
                                                  kernel == "tukey", fixed)
        if svo:
            if not scale_changed and chi2 > chi2_prev:
                T = T_prev  # the last step made it worse: roll back and stop
                break
            scale_changed = False
            if fixed <= 0.0:
                fixed = scale  # MAD of the initial errors, kept
        try:
            delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(delta)):
            break
        chi2_prev, T_prev = chi2, T
        T = SE3.exp(delta).matrix() @ T
        if float(np.linalg.norm(delta)) < 1e-9:
            break
    pc = transform_points(T, points_w)
    front = pc[:, 2] > 1e-6
    pcs = np.where(front[:, None], pc, np.array([0.0, 0.0, 1.0]))
    err = np.linalg.norm((uv - camera.project(pcs)) * s[:, None], axis=1)
    inl = front & (err < outlier_px)
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else np.inf
    return PoseResult(T, inl, rms, it)


def optimize_points(
    points: np.ndarray,
    obs_point: np.ndarray,
    T_c_w: np.ndarray,
    uv: np.ndarray,
    level: np.ndarray,
    camera: PinholeCamera,
    max_iter: int = 5,
) -> np.ndarray:
    """Structure-only refinement of P points (SVO ``optimizeStructure``), all at once.

    Gauss-Newton per point on ``sum_k || (u_k - pi(R_k p + t_k)) / 2**l_k ||^2`` over its
    observations (the 3x3 normal equations of all points solved together); a point whose
    error grows keeps its previous estimate, a point behind a camera stops.

    Parameters
    ----------
    points : (P, 3) world points.
    obs_point : (M,) point index of each observation.
    T_c_w : (M, 4, 4) world-to-camera pose of each observation.
    uv : (M, 2) level-0 pixels. level : (M,) pyramid level of each measurement.
    camera : the pinhole camera. max_iter : Gauss-Newton iterations.

    Returns
    -------
    (P, 3) refined points.
    """
    p = np.array(points, dtype=float)
    P = len(p)
    if P == 0:
        return p
    s = 1.0 / (2.0 ** np.asarray(level, float))
    R = T_c_w[:, :3, :3]
    t = T_c_w[:, :3, 3]
    active = np.ones(P, bool)
    last = np.full(P, np.inf)
    prev = p.copy()
    for _ in range(max_iter):
        pc = np.einsum("mij,mj->mi", R, p[obs_point]) + t
        z = pc[:, 2]
        bad_z = z <= 1e-6
        zs = np.where(bad_z, 1.0, z)
        proj = np.stack([camera.fx * pc[:, 0] / zs + camera.cx, camera.fy * pc[:, 1] / zs + camera.cy], axis=1)
        e = (uv - proj) * s[:, None]
        chi2 = np.bincount(obs_point, weights=np.sum(e * e, axis=1), minlength=P)
        frozen = np.bincount(obs_point, weights=bad_z.astype(float), minlength=P) > 0
        worse = chi2 > last
        active &= ~worse & ~frozen
        if worse.any():
            p[worse] = prev[worse]
        if not active.any():
            break
        last = np.where(active, chi2, last)
        prev = p.copy()
        Jpi = np.zeros((len(pc), 2, 3))
        Jpi[:, 0, 0] = camera.fx / zs
        Jpi[:, 0, 2] = -camera.fx * pc[:, 0] / zs**2
        Jpi[:, 1, 1] = camera.fy / zs
        Jpi[:, 1, 2] = -camera.fy * pc[:, 1] / zs**2
        J = -np.einsum("mij,mjk->mik", Jpi, R) * s[:, None, None]
        Hm = np.einsum("mij,mik->mjk", J, J)
        gm = np.einsum("mij,mi->mj", J, e)
        H = np.zeros((P, 3, 3))
        g = np.zeros((P, 3))
        np.add.at(H, obs_point, Hm)
        np.add.at(g, obs_point, gm)
        H += 1e-9 * np.eye(3)
        ok = active & (np.abs(np.linalg.det(H)) > 1e-12)
        d = np.zeros((P, 3))
        if ok.any():
            d[ok] = -np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
        p = p + d
    return p
