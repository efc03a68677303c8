"""The one place where numpy ``T_w_c`` matrices meet ``gtsam.Pose3``.

GTSAM's ``Pose3`` is the same object as dsnvo's ``T_w_c``: it maps camera
coordinates to world coordinates (``p_w = R p_c + t``), and a
``GenericProjectionFactor`` on it projects ``Pose3.transformTo(p_w)``. No
axis permutation or inversion is needed, only the type change.
"""

from __future__ import annotations

import gtsam
import numpy as np

from dsnvo.core.lie import orthonormalize


def pose_to_gtsam(T_w_c: np.ndarray) -> gtsam.Pose3:
    """(4, 4) float64 ``T_w_c`` -> ``gtsam.Pose3``.

    The rotation block is projected onto SO(3) (:func:`dsnvo.core.lie.orthonormalize`),
    so a matrix that drifted from orthonormality by round-off is safe to hand
    to GTSAM; an orthonormal input is unchanged to ~1e-16.
    """
    T = np.asarray(T_w_c, dtype=np.float64)
    R = orthonormalize(T[:3, :3])
    return gtsam.Pose3(gtsam.Rot3(R), T[:3, 3].copy())


def pose_from_gtsam(pose: gtsam.Pose3) -> np.ndarray:
    """``gtsam.Pose3`` -> (4, 4) float64 ``T_w_c``."""
    return np.asarray(pose.matrix(), dtype=np.float64)


def poses_from_values(values: gtsam.Values) -> np.ndarray:
    """All ``Pose3`` in ``values`` -> (N, 4, 4) ``T_w_c``, in increasing key order."""
    rows = np.asarray(gtsam.utilities.extractPose3(values), dtype=np.float64).reshape(-1, 12)
    out = np.zeros((len(rows), 4, 4))
    out[:, :3, :3] = rows[:, :9].reshape(-1, 3, 3)
    out[:, :3, 3] = rows[:, 9:]
    out[:, 3, 3] = 1.0
    return out


def points_from_values(values: gtsam.Values) -> np.ndarray:
    """All ``Point3`` in ``values`` -> (N, 3) metres, in increasing key order."""
    return np.asarray(gtsam.utilities.extractPoint3(values), dtype=np.float64).reshape(-1, 3)
