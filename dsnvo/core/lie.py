"""SE(3) and Sim(3) value types (numpy only).

Conventions
-----------
* A transform named ``T_a_b`` maps points expressed in frame ``b`` into frame
  ``a``: ``p_a = T_a_b * p_b``.  Poses of cameras are ``T_w_c``
  (camera-to-world) throughout dsnvo.
* Tangent vectors are ordered ``xi = (rho, phi)`` = (translation part, rotation
  part), as in Sophus/SVO.  (GTSAM's ``Pose3`` uses (rotation, translation);
  the back end converts explicitly.)
* ``exp`` / ``log`` are the group exponential / logarithm, so
  ``SE3.exp(xi).log() == xi`` for ``|phi| < pi``.
* Left-multiplicative perturbations: ``T' = exp(delta) * T``; the adjoint
  satisfies ``T * exp(xi) * T^-1 = exp(Ad_T xi)``.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-10


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric 3x3 matrix of a 3-vector, ``hat(a) @ b == cross(a, b)``."""
    w = np.asarray(w, dtype=float)
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`."""
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix of the rotation vector ``phi`` (rad)."""
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    K = hat(phi)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    a = np.sin(theta) / theta
    b = (1.0 - np.cos(theta)) / theta**2
    return np.eye(3) + a * K + b * K @ K


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix; robust near 0 and pi."""
    R = np.asarray(R, dtype=float)
    cos_t = np.clip((np.trace(R) - 1.0) * 0.5, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-8:
        return vee(R - R.T) * 0.5
    if np.pi - theta < 1e-6:
        # Near pi: axis from the symmetric part, sign from the skew part.
        B = (R + np.eye(3)) * 0.5
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], _EPS))
        axis /= np.linalg.norm(axis)
        skew = vee(R - R.T)
        if np.dot(skew, axis) < 0:
            axis = -axis
        return axis * theta
    return vee(R - R.T) * (theta / (2.0 * np.sin(theta)))


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian ``J_l(phi)`` of SO(3) (so that ``t = J_l rho`` in SE(3) exp)."""
    theta = float(np.linalg.norm(phi))
    K = hat(phi)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * K
        + (theta - np.sin(theta)) / theta**3 * K @ K
    )


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix to a 3x3 matrix (polar decomposition by SVD, ``det = +1``).

    The one re-orthonormalisation of dsnvo: poses composed frame after frame
    (constant-velocity prediction, alignment increments) drift from ``R^T R = I``
    by round-off, which every composition with an inverse that assumes
    orthonormality amplifies; an orthonormal input is unchanged to ~1e-16.

    Parameters
    ----------
    R : (3, 3) array, a rotation up to round-off.

    Returns
    -------
    (3, 3) float64 rotation ``U V^T`` (last column of ``U`` flipped if the
    determinant would be -1).
    """
    U, _, Vt = np.linalg.svd(R)
    Rn = U @ Vt
    if np.linalg.det(Rn) < 0:
        U[:, -1] *= -1
        Rn = U @ Vt
    return Rn


_orthonormalize = orthonormalize  # ``SE3.from_matrix``'s argument of the same name shadows it


class SE3:
    """Rigid transform ``(R, t)``: ``p' = R p + t``."""

    __slots__ = ("R", "t")

    def __init__(self, R: np.ndarray | None = None, t: np.ndarray | None = None):
        self.R = np.eye(3) if R is None else np.asarray(R, dtype=float).reshape(3, 3)
        self.t = np.zeros(3) if t is None else np.asarray(t, dtype=float).reshape(3)

    # construction -------------------------------------------------------
    @classmethod
    def identity(cls) -> "SE3":
        """The identity transform."""
        return cls()

    @classmethod
    def from_matrix(cls, M: np.ndarray, orthonormalize: bool = False) -> "SE3":
        """From a 3x4 or 4x4 matrix (or a flat 12-vector, KITTI row order)."""
        M = np.asarray(M, dtype=float)
        if M.size == 12:
            M = M.reshape(3, 4)
        if M.shape not in ((3, 4), (4, 4)):
            raise ValueError(f"SE3.from_matrix expects 3x4 or 4x4, got {M.shape}")
        R = M[:3, :3]
        if orthonormalize:
            R = _orthonormalize(R)
        return cls(R, M[:3, 3])

    @classmethod
    def exp(cls, xi: np.ndarray) -> "SE3":
        """Group exponential of ``xi = (rho, phi)``."""
        xi = np.asarray(xi, dtype=float).reshape(6)
        rho, phi = xi[:3], xi[3:]
        return cls(so3_exp(phi), so3_left_jacobian(phi) @ rho)

    # conversion ---------------------------------------------------------
    def matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3] = self.R
        M[:3, 3] = self.t
        return M

    def matrix3x4(self) -> np.ndarray:
        """3x4 matrix ``[R | t]``."""
        return self.matrix()[:3]

    def log(self) -> np.ndarray:
        """Tangent vector ``(rho, phi)`` with ``SE3.exp(log) == self``."""
        phi = so3_log(self.R)
        rho = np.linalg.solve(so3_left_jacobian(phi), self.t)
        return np.concatenate([rho, phi])

    # group operations ----------------------------------------------------
    def __matmul__(self, other):
        if isinstance(other, SE3) and not isinstance(other, Sim3):
            return SE3(self.R @ other.R, self.R @ other.t + self.t)
        if isinstance(other, Sim3):
            return Sim3.from_se3(self) @ other
        return self.act(other)

    __mul__ = __matmul__

    def inverse(self) -> "SE3":
        """The inverse transform ``(R^T, -R^T t)``."""
        Rt = self.R.T
        return SE3(Rt, -Rt @ self.t)

    def act(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape (3,) or (N, 3)."""
        p = np.asarray(points, dtype=float)
        return p @ self.R.T + self.t

    def adjoint(self) -> np.ndarray:
        """6x6 adjoint for ``(rho, phi)`` ordering: ``T exp(xi) T^-1 = exp(Ad xi)``."""
        A = np.zeros((6, 6))
        A[:3, :3] = self.R
        A[:3, 3:] = hat(self.t) @ self.R
        A[3:, 3:] = self.R
        return A

    # helpers ---------------------------------------------------------------
    def rotation_angle(self) -> float:
        """Rotation angle in radians."""
        return float(np.linalg.norm(so3_log(self.R)))

    def copy(self) -> "SE3":
        """A copy with its own arrays."""
        return SE3(self.R.copy(), self.t.copy())

    def __repr__(self) -> str:
        return f"SE3(t={np.round(self.t, 4).tolist()}, angle={np.degrees(self.rotation_angle()):.3f} deg)"

    def allclose(self, other: "SE3", atol: float = 1e-9) -> bool:
        """True when rotation and translation agree within ``atol``."""
        return bool(np.allclose(self.R, other.R, atol=atol) and np.allclose(self.t, other.t, atol=atol))


def inverse_matrix(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform, through :class:`SE3` (``R^T, -R^T t``).

    Parameters
    ----------
    T : (4, 4) array ``T_a_b``.

    Returns
    -------
    (4, 4) float64 ``T_b_a``.
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        return SE3.from_matrix(T).inverse().matrix()
    # the same operations as SE3.inverse().matrix(), without the objects (a per-frame hot path)
    Rt = T[:3, :3].T
    M = np.eye(4)
    M[:3, :3] = Rt
    M[:3, 3] = -Rt @ T[:3, 3]
    return M


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """(4, 4) rigid transform with the rotation block of ``T`` re-orthonormalised (:func:`orthonormalize`).

    Parameters
    ----------
    T : (4, 4) or (3, 4) array, a rigid transform up to round-off.

    Returns
    -------
    (4, 4) float64 matrix of ``SE3.from_matrix(T, orthonormalize=True)``.
    """
    return SE3.from_matrix(T, orthonormalize=True).matrix()


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform ``T_a_b`` to points (N, 3) or (3,) of frame ``b`` (:meth:`SE3.act`).

    Parameters
    ----------
    T : (4, 4) array ``T_a_b``.
    points : (N, 3) or (3,) array in frame ``b``.

    Returns
    -------
    Points in frame ``a``, same shape.
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        return SE3.from_matrix(T).act(points)
    return np.asarray(points, dtype=float) @ T[:3, :3].T + T[:3, 3]  # SE3.act without the object


class Sim3:
    """Similarity ``(s, R, t)``: ``p' = s R p + t``."""

    __slots__ = ("R", "t", "s")

    def __init__(self, R=None, t=None, s: float = 1.0):
        self.R = np.eye(3) if R is None else np.asarray(R, dtype=float).reshape(3, 3)
        self.t = np.zeros(3) if t is None else np.asarray(t, dtype=float).reshape(3)
        self.s = float(s)
        if self.s <= 0:
            raise ValueError("Sim3 scale must be positive")

    @classmethod
    def identity(cls) -> "Sim3":
        """The identity similarity."""
        return cls()

    @classmethod
    def from_se3(cls, T: SE3, s: float = 1.0) -> "Sim3":
        """The similarity of a rigid transform with scale ``s``."""
        return cls(T.R, T.t, s)

    @classmethod
    def from_matrix(cls, M: np.ndarray) -> "Sim3":
        """From a 3x4 or 4x4 matrix whose 3x3 block is ``s R``."""
        M = np.asarray(M, dtype=float)
        if M.size == 12:
            M = M.reshape(3, 4)
        A = M[:3, :3]
        s = float(np.cbrt(np.linalg.det(A)))
        return cls(A / s, M[:3, 3], s)

    @classmethod
    def exp(cls, xi: np.ndarray) -> "Sim3":
        """Exponential of ``xi = (rho, phi, sigma)`` with scale ``s = e^sigma``.

        Uses the closed form of the Sim(3) left Jacobian ``W`` (Eade, "Lie groups
        for computer vision", section on Sim(3)).
        """
        xi = np.asarray(xi, dtype=float).reshape(7)
        rho, phi, sigma = xi[:3], xi[3:6], xi[6]
        R = so3_exp(phi)
        W = _sim3_W(phi, sigma)
        return cls(R, W @ rho, np.exp(sigma))

    def log(self) -> np.ndarray:
        """Tangent vector ``(rho, phi, sigma)`` with ``Sim3.exp(log) == self``."""
        phi = so3_log(self.R)
        sigma = np.log(self.s)
        rho = np.linalg.solve(_sim3_W(phi, sigma), self.t)
        return np.concatenate([rho, phi, [sigma]])

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix with ``s R`` as its 3x3 block."""
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M

    def matrix3x4(self) -> np.ndarray:
        """3x4 matrix ``[s R | t]``."""
        return self.matrix()[:3]

    def __matmul__(self, other):
        if isinstance(other, Sim3):
            return Sim3(self.R @ other.R, self.s * self.R @ other.t + self.t, self.s * other.s)
        if isinstance(other, SE3):
            return self @ Sim3.from_se3(other)
        return self.act(other)

    __mul__ = __matmul__

    def inverse(self) -> "Sim3":
        """The inverse similarity."""
        Rt = self.R.T
        return Sim3(Rt, -(Rt @ self.t) / self.s, 1.0 / self.s)

    def act(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape (3,) or (N, 3): ``s R p + t``."""
        p = np.asarray(points, dtype=float)
        return self.s * (p @ self.R.T) + self.t

    def adjoint(self) -> np.ndarray:
        """7x7 adjoint for ``(rho, phi, sigma)`` ordering."""
        A = np.zeros((7, 7))
        A[:3, :3] = self.s * self.R
        A[:3, 3:6] = hat(self.t) @ self.R
        A[:3, 6] = -self.t
        A[3:6, 3:6] = self.R
        A[6, 6] = 1.0
        return A

    def to_se3(self) -> SE3:
        """Drop the scale (rotation and translation kept)."""
        return SE3(self.R, self.t)

    def apply_to_pose(self, T_w_c: SE3) -> SE3:
        """Map a camera pose by this similarity: rotation composed, centre moved.

        The result is a rigid pose (``S * T`` with the scale removed from the
        rotation block), which is what aligning a trajectory means.
        """
        return SE3(self.R @ T_w_c.R, self.act(T_w_c.t))

    def __repr__(self) -> str:
        return f"Sim3(s={self.s:.5f}, t={np.round(self.t, 4).tolist()})"


def _sim3_W(phi: np.ndarray, sigma: float) -> np.ndarray:
    """``W`` with ``t = W rho`` in the Sim(3) exponential (series-safe)."""
    theta = float(np.linalg.norm(phi))
    K = hat(phi)
    K2 = K @ K
    s = sigma
    I = np.eye(3)
    if abs(s) < 1e-8:
        if theta < 1e-8:
            return I + 0.5 * K + K2 / 6.0
        return so3_left_jacobian(phi)
    es = np.exp(s)
    A_ = (es - 1.0) / s
    if theta < 1e-8:
        B_ = ((s - 1.0) * es + 1.0) / s**2
        C_ = (es * (s * s - 2.0 * s + 2.0) - 2.0) / (2.0 * s**3)
        return A_ * I + B_ * K + C_ * K2
    st, ct = np.sin(theta), np.cos(theta)
    a = es * st
    b = es * ct
    c = theta**2 + s**2
    B_ = (a * s + (1.0 - b) * theta) / (theta * c)
    C_ = (A_ - ((b - 1.0) * s + a * theta) / c) / theta**2
    return A_ * I + B_ * K + C_ * K2
