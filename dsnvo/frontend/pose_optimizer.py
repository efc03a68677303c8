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
from dsnvo.core.lie import SE3

from ._kernels import pose_normal_equations


@dataclass
class PoseResult:
    T_c_w: np.ndarray  #: (4, 4) world-to-camera
    inliers: np.ndarray  #: (N,) bool
    rms_px: float  #: RMS level-normalised error of the inliers (px)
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
    pc = points_w @ T[:3, :3].T + T[:3, 3]
    front = pc[:, 2] > 1e-6
    pcs = np.where(front[:, None], pc, np.array([0.0, 0.0, 1.0]))
    err = np.linalg.norm((uv - camera.project(pcs)) * s[:, None], axis=1)
    inl = front & (err < outlier_px)
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else np.inf
    return PoseResult(T, inl, rms, it)


def optimize_point(
    p_w: np.ndarray,
    T_c_w: np.ndarray,
    uv: np.ndarray,
    level: np.ndarray,
    camera: PinholeCamera,
    max_iter: int = 5,
) -> np.ndarray:
    """Refine one world point (3,) from K observations: camera poses (K, 4, 4) ``T_c_w``, pixels (K, 2)."""
    p = np.array(p_w, dtype=float)
    s = 1.0 / (2.0 ** np.asarray(level, float))
    R = T_c_w[:, :3, :3]
    t = T_c_w[:, :3, 3]
    last = np.inf
    for _ in range(max_iter):
        pc = np.einsum("kij,j->ki", R, p) + t
        if np.any(pc[:, 2] <= 1e-6):
            return np.array(p_w, dtype=float)
        e = (uv - camera.project(pc)) * s[:, None]
        chi2 = float(np.sum(e * e))
        if chi2 > last:
            break
        last = chi2
        x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
        Jpi = np.zeros((len(pc), 2, 3))
        Jpi[:, 0, 0] = camera.fx / z
        Jpi[:, 0, 2] = -camera.fx * x / z**2
        Jpi[:, 1, 1] = camera.fy / z
        Jpi[:, 1, 2] = -camera.fy * y / z**2
        J = -np.einsum("kij,kjl->kil", Jpi, R) * s[:, None, None]
        H = np.einsum("kij,kil->jl", J, J)
        g = np.einsum("kij,ki->j", J, e)
        try:
            d = -np.linalg.solve(H + 1e-9 * np.eye(3), g)
        except np.linalg.LinAlgError:
            break
        p = p + d
        if float(np.linalg.norm(d)) < 1e-9:
            break
    return p


def optimize_points(
    points: np.ndarray,
    obs_point: np.ndarray,
    T_c_w: np.ndarray,
    uv: np.ndarray,
    level: np.ndarray,
    camera: PinholeCamera,
    max_iter: int = 5,
) -> np.ndarray:
    """Batched :func:`optimize_point`: P points (P, 3), M observations with point index (M,),
    camera poses (M, 4, 4) ``T_c_w``, pixels (M, 2) and levels (M,). Gauss-Newton per point
    (3x3 normal equations solved together); a point whose error grows keeps its previous estimate."""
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
