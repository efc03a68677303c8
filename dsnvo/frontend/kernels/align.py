"""Numba kernels of sparse image alignment (:mod:`dsnvo.frontend.sparse_align`): the normal
equations of the photometric error of reference patches and the Gauss-Newton loop of one pyramid
level (:func:`align_level`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dsnvo.core.numba_linalg import cholesky_solve

from .image import bil, se3_exp, transform_point


@njit(cache=True)
def align_normal_equations(img, pts, T, fx, fy, cx, cy, offx, offy, R, JI, gain, bias, affine):
    """One Gauss-Newton step of sparse image alignment (see :mod:`dsnvo.frontend.sparse_align`).

    img : current image at the level; pts : (n, 3) reference points; T : (4, 4) T_cur_ref;
    offx, offy : (P,) patch offsets; R : (n*P,) reference intensities; JI : (n*P, 6)
    photometric Jacobians at the reference. Huber weights (k = 1.345) at the MAD scale
    (at least 1 grey level). Returns (H (8, 8), g (8,), cost = mean weighted squared
    residual, number of valid residuals, number of fully visible patches).
    """
    n = pts.shape[0]
    npx = offx.shape[0]
    m = n * npx
    e = np.empty(m)
    valid = np.zeros(m, np.bool_)
    nvis = 0
    for i in range(n):
        X, Y, Z = transform_point(T, pts[i, 0], pts[i, 1], pts[i, 2])
        if Z <= 1e-6:
            continue
        u = fx * X / Z + cx
        v = fy * Y / Z + cy
        allv = True
        for k in range(npx):
            c = bil(img, u + offx[k], v + offy[k])
            j = i * npx + k
            if np.isnan(c):
                allv = False
                continue
            e[j] = c - (gain * R[j] + bias)
            valid[j] = True
        if allv:
            nvis += 1
    nv = 0
    for j in range(m):
        if valid[j]:
            nv += 1
    H = np.zeros((8, 8))
    g = np.zeros(8)
    if nv == 0:
        return H, g, np.inf, 0, 0
    absr = np.empty(nv)
    q = 0
    for j in range(m):
        if valid[j]:
            absr[q] = abs(e[j])
            q += 1
    scale = max(1.4826 * np.median(absr), 1.0)
    kh = 1.345 * scale
    cost = 0.0
    a = np.empty(8)
    for j in range(m):
        if not valid[j]:
            continue
        r = e[j]
        w = 1.0 if abs(r) <= kh else kh / abs(r)
        cost += w * r * r
        for c in range(6):
            a[c] = gain * JI[j, c]
        a[6] = R[j]
        a[7] = 1.0
        nc = 8 if affine else 6
        for c1 in range(nc):
            wa = w * a[c1]
            g[c1] += wa * r
            for c2 in range(c1, nc):
                H[c1, c2] += wa * a[c2]
    for c1 in range(8):
        for c2 in range(c1):
            H[c1, c2] = H[c2, c1]
    return H, g, cost / nv, nv, nvis


@njit(cache=True)
def align_level(img, pts, T, fx, fy, cx, cy, offx, offy, R, JI, gain, bias, affine, max_iter, eps):
    """Inverse-compositional Gauss-Newton of sparse image alignment at one pyramid level
    (:func:`dsnvo.frontend.sparse_align.sparse_align`): steps ``T <- T Exp(-delta)`` (and gain /
    bias += their deltas) from :func:`align_normal_equations` until the update is below ``eps``,
    ``max_iter`` steps, or a step raises the cost or loses too many residuals (then the state
    before it is kept). Returns (T, gain, bias, iterations, chi2, n_used); chi2 = inf and
    n_used = -1 when no step was evaluated."""
    npx = offx.shape[0]
    nd = 8 if affine else 6
    prev_cost = np.inf
    pT, pg, pb = T.copy(), gain, bias
    chi2 = np.inf
    n_used = -1
    it = 0
    for _ in range(max_iter):
        it += 1
        H, g, cost, nv, nvis = align_normal_equations(img, pts, T, fx, fy, cx, cy, offx, offy, R, JI, gain, bias,
                                                      affine)
        if nv < 6 * npx or cost > prev_cost:
            T, gain, bias = pT, pg, pb
            break
        prev_cost = cost
        pT, pg, pb = T.copy(), gain, bias
        chi2 = cost
        n_used = nvis
        Hs = H[:nd, :nd].copy()
        for d in range(nd):
            Hs[d, d] += 1e-9
        delta, ok = cholesky_solve(Hs, g[:nd].copy())
        if not ok:
            break
        E = se3_exp(-delta[:6])
        T2 = np.zeros((4, 4))
        for r in range(4):
            for q in range(4):
                for k in range(4):
                    T2[r, q] += T[r, k] * E[k, q]
        T = T2
        if affine:
            gain += delta[6]
            bias += delta[7]
        if np.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2 + delta[3] ** 2 + delta[4] ** 2 + delta[5] ** 2) < eps:
            break
    return T, gain, bias, it, chi2, n_used
