"""Depth-prior factor: analytic Jacobians vs numerical differentiation."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from dsnvo.backend.convert import pose_from_gtsam, pose_to_gtsam
from dsnvo.backend.depth_prior import depth_prior_factor, depth_residual, range_prior_factor
from dsnvo.core.lie import so3_exp


def _random_pose(rng):
    T = np.eye(4)
    T[:3, :3] = so3_exp(rng.normal(0, 0.5, 3))
    T[:3, 3] = rng.normal(0, 2, 3)
    return T


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobians_match_numerical_differentiation(seed):
    rng = np.random.default_rng(seed)
    T = _random_pose(rng)
    pose = pose_to_gtsam(T)
    point = T[:3, :3] @ np.array([1.0, -0.5, 12.0]) + T[:3, 3] + rng.normal(0, 0.3, 3)
    d, s = 11.0, 1.5
    r, H_pose, H_point = depth_residual(pose, point, d, s)
    eps = 1e-6
    num_pose = np.zeros((1, 6))
    for i in range(6):
        xi = np.zeros(6)
        xi[i] = eps
        rp = depth_residual(pose.retract(xi), point, d, s)[0]
        rm = depth_residual(pose.retract(-xi), point, d, s)[0]
        num_pose[0, i] = (rp - rm)[0] / (2 * eps)
    num_point = np.zeros((1, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        rp, rm = depth_residual(pose, point + e, d, s)[0], depth_residual(pose, point - e, d, s)[0]
        num_point[0, i] = (rp - rm)[0] / (2 * eps)
    np.testing.assert_allclose(H_pose, num_pose, atol=1e-6)
    np.testing.assert_allclose(H_point, num_point, atol=1e-6)
    # the residual is the z-depth error: compare with an independent transform
    z = (np.linalg.inv(T) @ np.append(point, 1.0))[2]
    assert r[0] == pytest.approx((z - d) / s, abs=1e-12)


def test_custom_factor_linearisation_uses_the_jacobians():
    rng = np.random.default_rng(3)
    T = _random_pose(rng)
    pose = pose_to_gtsam(T)
    point = T[:3, :3] @ np.array([0.3, 0.2, 8.0]) + T[:3, 3]
    v = gtsam.Values()
    v.insert(X(0), pose)
    v.insert(L(0), point)
    f = depth_prior_factor(X(0), L(0), 7.0, 0.5)
    assert f.error(v) == pytest.approx(0.5 * ((8.0 - 7.0) / 0.5) ** 2, rel=1e-9)
    A = f.linearize(v).jacobian()[0]
    _, H_pose, H_point = depth_residual(pose, point, 7.0, 0.5)
    np.testing.assert_allclose(A, np.hstack([H_pose, H_point]), atol=1e-12)


def test_range_prior_equals_depth_on_the_ray():
    rng = np.random.default_rng(4)
    T = _random_pose(rng)
    b = np.array([0.4, -0.1, 1.0])  # ray of the pixel, z = 1
    point = T[:3, :3] @ (b * 9.0) + T[:3, 3]
    v = gtsam.Values()
    v.insert(X(0), pose_to_gtsam(T))
    v.insert(L(0), point)
    f = range_prior_factor(X(0), L(0), 8.0, 0.5, np.linalg.norm(b))
    exact = depth_prior_factor(X(0), L(0), 8.0, 0.5)
    assert f.error(v) == pytest.approx(exact.error(v), rel=1e-9)


def test_pose_roundtrip():
    rng = np.random.default_rng(5)
    T = _random_pose(rng)
    np.testing.assert_allclose(pose_from_gtsam(pose_to_gtsam(T)), T, atol=1e-12)
