import numpy as np
import pytest

from dsnvo.core.lie import SE3, Sim3, hat, so3_exp, so3_log


def rng():
    return np.random.default_rng(0)


def random_se3(r, scale=1.0):
    return SE3.exp(np.concatenate([r.normal(size=3) * scale, r.normal(size=3) * 0.5]))


def test_so3_exp_is_rotation_and_matches_rodrigues_axis_angle():
    axis = np.array([0.0, 0.0, 1.0])
    R = so3_exp(axis * np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    r = rng()
    for _ in range(20):
        R = so3_exp(r.normal(size=3))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("angle", [1e-12, 1e-5, 0.3, 2.0, np.pi - 1e-4, np.pi - 1e-8])
def test_so3_log_round_trip_including_near_zero_and_pi(angle):
    axis = np.array([0.3, -0.5, 0.8])
    axis /= np.linalg.norm(axis)
    phi = axis * angle
    np.testing.assert_allclose(so3_log(so3_exp(phi)), phi, atol=1e-6)


def test_se3_exp_log_round_trip():
    r = rng()
    for _ in range(50):
        xi = np.concatenate([r.normal(size=3) * 3, r.normal(size=3)])
        xi[3:] *= min(1.0, 3.0 / np.linalg.norm(xi[3:]))
        np.testing.assert_allclose(SE3.exp(xi).log(), xi, atol=1e-9)


def test_se3_composition_inverse_and_action_agree_with_matrices():
    r = rng()
    A, B = random_se3(r), random_se3(r)
    np.testing.assert_allclose((A @ B).matrix(), A.matrix() @ B.matrix(), atol=1e-12)
    np.testing.assert_allclose(A.inverse().matrix(), np.linalg.inv(A.matrix()), atol=1e-12)
    p = r.normal(size=(7, 3))
    ph = np.c_[p, np.ones(7)]
    np.testing.assert_allclose(A.act(p), (A.matrix() @ ph.T).T[:, :3], atol=1e-12)
    np.testing.assert_allclose(A @ p[0], A.act(p[0]))


def test_se3_from_3x4_and_4x4_and_flat_kitti_row():
    r = rng()
    A = random_se3(r)
    for M in (A.matrix(), A.matrix3x4(), A.matrix3x4().reshape(-1)):
        assert SE3.from_matrix(M).allclose(A)
    with pytest.raises(ValueError):
        SE3.from_matrix(np.eye(3))


def test_se3_adjoint_identity_and_numeric_jacobian_of_exp():
    r = rng()
    T = random_se3(r)
    xi = r.normal(size=6) * 0.3
    lhs = (T @ SE3.exp(xi) @ T.inverse()).matrix()
    rhs = SE3.exp(T.adjoint() @ xi).matrix()
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)
    # Numeric Jacobian of p' = exp(d) * T * p at d = 0 equals [I, -hat(p')].
    p = r.normal(size=3)
    q = T.act(p)
    J = np.zeros((3, 6))
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        J[:, k] = ((SE3.exp(d) @ T).act(p) - (SE3.exp(-d) @ T).act(p)) / (2 * h)
    np.testing.assert_allclose(J, np.hstack([np.eye(3), -hat(q)]), atol=1e-6)


def test_sim3_round_trips_and_action():
    r = rng()
    for _ in range(30):
        xi = np.concatenate([r.normal(size=3), r.normal(size=3) * 0.5, [r.normal() * 0.5]])
        S = Sim3.exp(xi)
        np.testing.assert_allclose(S.log(), xi, atol=1e-8)
        p = r.normal(size=(4, 3))
        np.testing.assert_allclose(S.act(p), (S.matrix() @ np.c_[p, np.ones(4)].T).T[:, :3], atol=1e-12)
        np.testing.assert_allclose((S @ S.inverse()).matrix(), np.eye(4), atol=1e-12)
        assert Sim3.from_matrix(S.matrix()).s == pytest.approx(S.s)


def test_sim3_exp_numeric_derivative_of_W():
    # d/deps exp(eps * xi) at eps -> 0 must match the generator of xi.
    xi = np.array([0.2, -0.1, 0.5, 0.1, 0.3, -0.2, 0.4])
    h = 1e-6
    dM = (Sim3.exp(h * xi).matrix() - Sim3.exp(-h * xi).matrix()) / (2 * h)
    G = np.zeros((4, 4))
    G[:3, :3] = hat(xi[3:6]) + xi[6] * np.eye(3)
    G[:3, 3] = xi[:3]
    np.testing.assert_allclose(dM, G, atol=1e-6)


def test_sim3_adjoint_identity():
    r = rng()
    S = Sim3.exp(np.r_[r.normal(size=3), r.normal(size=3) * 0.4, 0.3])
    xi = np.r_[r.normal(size=3), r.normal(size=3) * 0.2, 0.1] * 0.5
    lhs = (S @ Sim3.exp(xi) @ S.inverse()).matrix()
    rhs = Sim3.exp(S.adjoint() @ xi).matrix()
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)


def test_matrix_helpers_equal_the_se3_objects_bit_for_bit():
    """``inverse_matrix`` / ``transform_points`` of a 4x4 skip the SE3 objects (a hot path) and give
    their values bit for bit; a 3x4 matrix still goes through SE3."""
    from dsnvo.core.lie import inverse_matrix, transform_points

    rng = np.random.default_rng(3)
    for _ in range(20):
        T = SE3.exp(rng.normal(size=6) * [5, 5, 5, 1, 1, 1]).matrix()
        pts = rng.normal(size=(50, 3)) * 20
        assert np.array_equal(inverse_matrix(T), SE3.from_matrix(T).inverse().matrix())
        assert np.array_equal(transform_points(T, pts), SE3.from_matrix(T).act(pts))
        assert np.array_equal(transform_points(T, pts[0]), SE3.from_matrix(T).act(pts[0]))
        assert np.array_equal(inverse_matrix(T[:3]), SE3.from_matrix(T).inverse().matrix())
