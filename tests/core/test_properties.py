"""Property tests of the geometry (hypothesis): Lie-group round trips, projection and
back-projection, and the Sim(3) alignment of the evaluation, on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from dsnvo.core.camera import PinholeCamera  # noqa: E402
from dsnvo.core.lie import SE3, Sim3, inverse_matrix, so3_exp, so3_log  # noqa: E402

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
#: rotation vectors with an angle below pi - 1e-3 (the log is unique there)
rotvec = st.tuples(finite, finite, finite).map(np.array).filter(lambda w: np.linalg.norm(w) < np.pi - 1e-3)
twist = st.tuples(*(st.floats(-5.0, 5.0, allow_nan=False) for _ in range(3)), finite, finite, finite).map(np.array) \
    .filter(lambda x: np.linalg.norm(x[3:]) < np.pi - 1e-3)
SETTINGS = settings(max_examples=60, deadline=None)


@SETTINGS
@given(rotvec)
def test_so3_exp_log_round_trip(w):
    R = so3_exp(w)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-10) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(so3_log(R), w, atol=1e-7)


@SETTINGS
@given(twist, twist)
def test_se3_exp_log_inverse_and_composition(a, b):
    A, B = SE3.exp(a), SE3.exp(b)
    assert np.allclose(A.log(), a, atol=1e-7)
    assert np.allclose((A @ A.inverse()).matrix(), np.eye(4), atol=1e-9)
    assert np.allclose(inverse_matrix(A.matrix()), np.linalg.inv(A.matrix()), atol=1e-9)
    p = np.array([[0.3, -1.2, 4.0], [2.0, 0.5, -1.0]])
    assert np.allclose((A @ B).act(p), A.act(B.act(p)), atol=1e-9)


@SETTINGS
@given(twist, st.floats(-2.0, 2.0, allow_nan=False))
def test_sim3_exp_log_round_trip(x, log_s):
    xi = np.concatenate([x, [log_s]])
    S = Sim3.exp(xi)
    assert np.allclose(Sim3.exp(S.log()).matrix(), S.matrix(), atol=1e-8)


@SETTINGS
@given(st.floats(100, 1500), st.floats(-300, 300), st.floats(-300, 300),
       st.lists(st.tuples(st.floats(0, 1241), st.floats(0, 376), st.floats(0.5, 80.0)), min_size=1, max_size=20))
def test_backproject_then_project_is_the_pixel(f, dcx, dcy, samples):
    cam = PinholeCamera(f, f * 1.01, 620.0 + dcx, 188.0 + dcy, 1241, 376)
    uv = np.array([[u, v] for u, v, _ in samples])
    z = np.array([d for _, _, d in samples])
    P = cam.backproject(uv, z)
    assert np.allclose(P[:, 2], z)
    assert np.allclose(cam.project(P), uv, atol=1e-7)


@SETTINGS
@given(twist, st.floats(0.2, 5.0), st.integers(0, 10_000))
def test_sim3_alignment_recovers_a_known_similarity(x, scale, seed):
    """The evaluation's Umeyama alignment (evo) maps a trajectory moved by a known similarity
    back onto the original: the scale is found and the aligned positions match."""
    from dsnvo.core.types import Trajectory
    from dsnvo.eval.metrics import align_trajectory

    rng = np.random.default_rng(seed)
    n = 12
    gt = np.repeat(np.eye(4)[None], n, axis=0)
    gt[:, :3, 3] = np.cumsum(rng.normal(0, 1.0, (n, 3)), axis=0)
    for i in range(n):
        gt[i, :3, :3] = so3_exp(rng.normal(0, 0.3, 3))
    S = SE3.exp(x).matrix()
    est = gt.copy()
    est[:, :3, 3] = (scale * (S[:3, :3] @ gt[:, :3, 3].T)).T + S[:3, 3]
    est[:, :3, :3] = S[:3, :3] @ gt[:, :3, :3]
    ts = np.arange(n, dtype=float)
    T_gt = Trajectory(ts, gt, np.zeros(n, bool), np.zeros(n, np.int8))
    T_est = Trajectory(ts, est, np.zeros(n, bool), np.zeros(n, np.int8))
    aligned, s = align_trajectory(T_gt, T_est, "sim3")
    assert s == pytest.approx(1.0 / scale, rel=1e-6)
    assert np.allclose(aligned.poses[:, :3, 3], gt[:, :3, 3], atol=1e-6 * max(1.0, np.abs(gt[:, :3, 3]).max()))
