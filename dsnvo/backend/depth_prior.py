"""Depth-prior factors: the network's depth of a point constrains BA scale.

A depth prior says "point ``p_w`` lies at z-depth ``d`` (metres, one-sigma
``sigma``) in the camera of keyframe ``T_w_c``". Its residual is

    r = (z(T_w_c, p_w) - d) / sigma,   z = e3^T R^T (p_w - t),

with ``T_w_c = (R, t)``. This is the dsnvo extension of CNN-SVO (Loo et al.,
ICRA 2019), whose seeds start from the network depth but whose BA ignores it;
here the same depth (mean ``mu`` and sigma, e.g. ``mu/6`` as in the DSN paper's
seed initialisation) stays in the graph and fights monocular scale drift.

Two realisations are offered:

* :func:`depth_prior_factor` (``"custom"``): a ``gtsam.CustomFactor`` with the
  exact residual above and analytic Jacobians (:func:`depth_residual`).
  Exact, but every linearisation calls back into Python (~10-20 us each).
* :func:`range_prior_factor` (``"range"``): GTSAM's C++ ``RangeFactor3D``
  (Pose3-Point3 Euclidean distance) with measurement ``d * ||b||`` and sigma
  ``sigma * ||b||``, where ``b = K^-1 (u, v, 1)`` is the ray of the observed
  pixel (``z = 1``). For a point on that ray the distance is exactly
  ``z * ||b||``, so the two residuals agree to first order while the
  projection factors hold the point on its ray; the range variant is much
  faster because it never leaves C++.
"""

from __future__ import annotations

import gtsam
import numpy as np


def depth_residual(pose: gtsam.Pose3, point: np.ndarray, depth: float, sigma: float):
    """Whitened depth residual and its Jacobians.

    Parameters
    ----------
    pose : ``T_w_c`` of the keyframe.
    point : (3,) world point, metres.
    depth, sigma : prior z-depth and its one-sigma, metres.

    Returns
    -------
    r : (1,) ``(z - depth) / sigma``, dimensionless.
    H_pose : (1, 6) d r / d xi, with GTSAM's Pose3 tangent ``xi = (omega, v)``
        (rotation first, then translation, both in the body frame, i.e.
        ``T' = T * Exp(xi)``).
    H_point : (1, 3) d r / d p_w.

    Derivation: ``T' = (R (I + [omega]x), t + R v)`` to first order, so
    ``p_c' = (I - [omega]x) R^T (p_w - t - R v) = p_c + [p_c]x omega - v``;
    the z-row of ``[p_c]x`` is ``(-y, x, 0)`` and of ``-I`` is ``(0, 0, -1)``.
    ``d p_c / d p_w = R^T`` whose z-row is ``R[:, 2]^T``.
    """
    R = pose.rotation().matrix()
    t = pose.translation()
    p_c = R.T @ (np.asarray(point, dtype=np.float64) - t)
    x, y, z = p_c
    r = np.array([(z - depth) / sigma])
    H_pose = np.array([[-y, x, 0.0, 0.0, 0.0, -1.0]]) / sigma
    H_point = R[:, 2].reshape(1, 3) / sigma
    return r, H_pose, H_point


def _robust(noise, huber_k):
    if huber_k is None:
        return noise
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(float(huber_k)), noise)


_UNIT = gtsam.noiseModel.Unit.Create(1)


def depth_prior_factor(pose_key: int, point_key: int, depth: float, sigma: float, huber_k: float | None = None):
    """``gtsam.CustomFactor`` on (Pose3 ``pose_key``, Point3 ``point_key``) with the exact depth residual.

    The residual is already whitened by ``sigma`` inside :func:`depth_residual`,
    so the factor's noise model is unit (optionally wrapped in Huber ``huber_k``
    sigmas).
    """
    depth = float(depth)
    sigma = float(sigma)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians):
        keys = this.keys()
        r, H_pose, H_point = depth_residual(values.atPose3(keys[0]), values.atPoint3(keys[1]), depth, sigma)
        if jacobians is not None:
            jacobians[0] = H_pose
            jacobians[1] = H_point
        return r

    return gtsam.CustomFactor(_robust(_UNIT, huber_k), [pose_key, point_key], error)


def range_prior_factor(
    pose_key: int, point_key: int, depth: float, sigma: float, ray_norm: float, huber_k: float | None = None
):
    """C++ ``RangeFactor3D`` equivalent of the depth prior (see module docstring).

    ``ray_norm`` is ``||K^-1 (u, v, 1)||`` of the point's pixel in that
    keyframe (>= 1).
    """
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma) * float(ray_norm))
    return gtsam.RangeFactor3D(pose_key, point_key, float(depth) * float(ray_norm), _robust(noise, huber_k))
