"""Checks and residuals on a :class:`~dsnvo.core.bundle.BAProblem`, the graph's variable keys and the pose gauge."""

from __future__ import annotations

import numpy as np

from dsnvo.core.bundle import BAProblem
from dsnvo.core.errors import BackendError


# --------------------------------------------------------------------------- validation
def _check_index(name: str, idx: np.ndarray, n: int) -> None:
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise BackendError(f"BAProblem.{name}: index out of range [0, {n}) (min {idx.min()}, max {idx.max()})")


def validate_problem(problem: BAProblem) -> None:
    """Check shapes, finiteness, rigidity, ids and indices of a BA problem.

    Parameters
    ----------
    problem : BAProblem
        The problem to check.

    Raises
    ------
    BackendError
        Naming the first malformed field.
    """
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
    """Reprojection error of every observation at the given estimate.

    Parameters
    ----------
    problem : BAProblem
        Camera and observations (``obs_kf``, ``obs_point``, ``obs_uv``).
    kf_poses : ndarray
        (K, 4, 4) ``T_w_c``.
    points : ndarray
        (P, 3) world points, metres.

    Returns
    -------
    (ndarray, ndarray)
        Residual norm (M,) in level-0 pixels and in-front flag (M,) bool (the
        residual of a point behind the camera is not meaningful).
    """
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
    """GTSAM key of keyframe row ``k``."""
    return _KF0 + int(k)


def L(j: int) -> int:
    """GTSAM key of point row ``j``."""
    return int(j)


def gauge_keyframes(problem: BAProblem, n_gauge_kfs: int) -> np.ndarray:
    """Keyframes held fixed: flagged ``kf_fixed`` or among the ``n_gauge_kfs`` oldest.

    Parameters
    ----------
    problem : BAProblem
        Supplies ``kf_fixed`` and ``kf_ids``.
    n_gauge_kfs : int
        How many of the smallest ``kf_ids`` are fixed in addition.

    Returns
    -------
    ndarray
        (K,) bool.
    """
    fixed = problem.kf_fixed.astype(bool).copy()
    order = np.argsort(problem.kf_ids, kind="stable")
    fixed[order[:n_gauge_kfs]] = True
    return fixed
