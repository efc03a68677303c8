"""Numba kernel of motion-only pose optimisation (:mod:`dsnvo.frontend.pose_optimizer`): the
robust normal equations of the reprojection errors.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .image import transform_point


@njit(cache=True)
def pose_normal_equations(T, pts, uv, s, fx, fy, cx, cy, tukey, fixed_scale=0.0):
    """Normal equations of motion-only pose optimisation (see :mod:`dsnvo.frontend.pose_optimizer`).

    T : (4, 4) T_c_w; pts : (N, 3) world points; uv : (N, 2) measured level-0 pixels;
    s : (N,) 1 / 2**level. Error ``e = (uv - pi(T p)) * s``; IRLS weights (Tukey c = 4.685
    or Huber k = 1.345) on ``|e|`` at the MAD scale (at least 0.5 px). Jacobian of ``e``
    w.r.t. a left increment ``exp(delta) T``, tangent (rho, phi).
    ``fixed_scale`` > 0 replaces the MAD scale (SVO keeps the scale of the first iteration).
    Returns (H (6, 6), g (6,), chi2, scale) with the GN step ``delta = -H^-1 g``, ``chi2`` the
    robust cost ``sum scale^2 rho(|e| / scale)`` at ``T`` (the objective the IRLS steps
    minimise, comparable across iterations at a fixed scale) and ``scale`` the scale used.
    """
    n = pts.shape[0]
    e = np.zeros((n, 2))
    en = np.zeros(n)
    front = np.zeros(n, np.bool_)
    P = np.zeros((n, 3))
    nf = 0
    for i in range(n):
        X, Y, Z = transform_point(T, pts[i, 0], pts[i, 1], pts[i, 2])
        if Z <= 1e-6:
            continue
        P[i, 0] = X
        P[i, 1] = Y
        P[i, 2] = Z
        e[i, 0] = (uv[i, 0] - (fx * X / Z + cx)) * s[i]
        e[i, 1] = (uv[i, 1] - (fy * Y / Z + cy)) * s[i]
        en[i] = np.sqrt(e[i, 0] ** 2 + e[i, 1] ** 2)
        front[i] = True
        nf += 1
    H = np.zeros((6, 6))
    g = np.zeros(6)
    chi2 = 0.0
    if nf == 0:
        return H, g, chi2, 0.0
    if fixed_scale > 0.0:
        scale = fixed_scale
    else:
        tmp = np.empty(nf)
        q = 0
        for i in range(n):
            if front[i]:
                tmp[q] = en[i]
                q += 1
        scale = max(1.4826 * np.median(tmp), 0.5)
    J = np.zeros((2, 6))
    for i in range(n):
        if not front[i]:
            continue
        x = en[i] / scale
        if tukey:
            w = (1.0 - (x / 4.685) ** 2) ** 2 if x <= 4.685 else 0.0
            u = min(x / 4.685, 1.0)
            chi2 += scale * scale * 4.685**2 / 6.0 * (1.0 - (1.0 - u * u) ** 3)
        else:
            w = 1.0 if x <= 1.345 else 1.345 / x
            chi2 += scale * scale * (0.5 * x * x if x <= 1.345 else 1.345 * x - 0.5 * 1.345**2)
        if w == 0.0:
            continue
        X, Y, Z = P[i, 0], P[i, 1], P[i, 2]
        zi = 1.0 / Z
        zi2 = zi * zi
        si = s[i]
        J[0, 0] = -fx * zi * si
        J[0, 1] = 0.0
        J[0, 2] = fx * X * zi2 * si
        J[0, 3] = fx * X * Y * zi2 * si
        J[0, 4] = -fx * (1.0 + X * X * zi2) * si
        J[0, 5] = fx * Y * zi * si
        J[1, 0] = 0.0
        J[1, 1] = -fy * zi * si
        J[1, 2] = fy * Y * zi2 * si
        J[1, 3] = fy * (1.0 + Y * Y * zi2) * si
        J[1, 4] = -fy * X * Y * zi2 * si
        J[1, 5] = -fy * X * zi * si
        for r in range(2):
            for a in range(6):
                wa = w * J[r, a]
                g[a] += wa * e[i, r]
                for b in range(a, 6):
                    H[a, b] += wa * J[r, b]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, g, chi2, scale
