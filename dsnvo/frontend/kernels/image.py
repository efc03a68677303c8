"""Numba kernels shared by the front end's stages: bilinear sampling, the pyramid's box
half-sampling, rigid transforms, pinhole projection and the SE(3) exponential.

Conventions (every kernel module): images are float32 (H, W) of one pyramid level; a patch of
side ``S`` centred at ``c`` samples the offsets ``k - (S - 1) / 2`` (k = 0..S-1) in x and y, so
the centre is the patch's geometric centre. A *bordered* patch has side ``S + 2`` (one pixel of
border for central-difference gradients).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def bil(img, x, y):
    """Bilinear sample of ``img`` at (x, y) (pixel centres at integers)."""
    h, w = img.shape
    x0 = int(np.floor(x))
    y0 = int(np.floor(y))
    if x0 < 0 or y0 < 0 or x0 + 1 >= w or y0 + 1 >= h:
        return np.nan
    ax = x - x0
    ay = y - y0
    return (1.0 - ay) * ((1.0 - ax) * img[y0, x0] + ax * img[y0, x0 + 1]) + ay * (
        (1.0 - ax) * img[y0 + 1, x0] + ax * img[y0 + 1, x0 + 1]
    )


@njit(cache=True)
def half_sample(img):
    """(H, W) float32 -> (H // 2, W // 2) float32 mean of each 2x2 block (odd last row / column dropped),
    summed in float32 in the order ``((a + c) + b) + d`` of rows / columns (as numpy would)."""
    h = img.shape[0] // 2
    w = img.shape[1] // 2
    out = np.empty((h, w), np.float32)
    q = np.float32(0.25)
    for y in range(h):
        for x in range(w):
            out[y, x] = q * (((img[2 * y, 2 * x] + img[2 * y + 1, 2 * x]) + img[2 * y, 2 * x + 1])
                             + img[2 * y + 1, 2 * x + 1])
    return out


@njit(cache=True)
def sample_bilinear(img, xs, ys):
    """Bilinear samples of ``img`` at float arrays ``xs``, ``ys`` (same shape, 1-D);
    NaN outside the image."""
    n = xs.shape[0]
    out = np.empty(n, np.float64)
    for i in range(n):
        out[i] = bil(img, xs[i], ys[i])
    return out


@njit(cache=True, inline="always")
def transform_point(T, px, py, pz):
    """The point ``T @ p`` of a (4, 4) rigid transform: ``(X, Y, Z)``."""
    return (T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3],
            T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3],
            T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3])


@njit(cache=True, inline="always")
def project_point(fx, fy, cx, cy, T, px, py, pz):
    """Pixel of the point ``T @ p`` (its z too): ``(u, v, z)``; z <= 0 is the caller's to reject."""
    X, Y, Z = transform_point(T, px, py, pz)
    return fx * X / Z + cx, fy * Y / Z + cy, Z


@njit(cache=True, inline="always")
def se3_exp(xi):
    """(4, 4) ``Exp(xi)`` of ``xi = (rho, phi)`` (:meth:`dsnvo.core.lie.SE3.exp`): Rodrigues for the
    rotation, the SO(3) left Jacobian times ``rho`` for the translation."""
    w0, w1, w2 = xi[3], xi[4], xi[5]
    th = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.zeros((3, 3))
    K[0, 1] = -w2
    K[0, 2] = w1
    K[1, 0] = w2
    K[1, 2] = -w0
    K[2, 0] = -w1
    K[2, 1] = w0
    KK = np.zeros((3, 3))
    for r in range(3):
        for q in range(3):
            for k in range(3):
                KK[r, q] += K[r, k] * K[k, q]
    if th < 1e-8:
        a, b, c, jb = 1.0, 0.5, 1.0 / 6.0, 0.5
    else:
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th**2
        c = (th - np.sin(th)) / th**3
        jb = b
    M = np.eye(4)
    for r in range(3):
        t = 0.0
        for q in range(3):
            e = 1.0 if r == q else 0.0
            M[r, q] = e + a * K[r, q] + b * KK[r, q]
            t += (e + jb * K[r, q] + c * KK[r, q]) * xi[q]
        M[r, 3] = t
    return M
