"""Numba kernels of the hot pixel loops (bilinear sampling, patch warping,
2-D inverse-compositional alignment, epipolar ZMSSD search).

Conventions: images are float32 (H, W) of one pyramid level; a patch of side
``S`` centred at ``c`` samples the offsets ``k - (S - 1) / 2`` (k = 0..S-1)
in x and y, so the centre is the patch's geometric centre. A *bordered* patch
has side ``S + 2`` (one pixel of border for central-difference gradients).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _bil(img, x, y):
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
def sample_bilinear(img, xs, ys):
    """Bilinear samples of ``img`` at float arrays ``xs``, ``ys`` (same shape, 1-D);
    NaN outside the image."""
    n = xs.shape[0]
    out = np.empty(n, np.float64)
    for i in range(n):
        out[i] = _bil(img, xs[i], ys[i])
    return out


@njit(cache=True)
def warp_patches(img_ref, ref_xy, A_ref_cur, size):
    """Affine-warped bordered patches (Forster 2014, eq. 8: affine warp between views).

    img_ref : (H, W) float32 reference image at the feature's level.
    ref_xy : (N, 2) feature centre in that image.
    A_ref_cur : (N, 2, 2) maps a pixel offset at the *search level* of the current
        image to a pixel offset in ``img_ref``.
    size : bordered side (patch side + 2).
    Returns ((N, size, size) float32 patches, (N,) bool ok).
    """
    n = ref_xy.shape[0]
    out = np.zeros((n, size, size), np.float32)
    ok = np.ones(n, np.bool_)
    half = (size - 1) * 0.5
    for i in range(n):
        a00 = A_ref_cur[i, 0, 0]
        a01 = A_ref_cur[i, 0, 1]
        a10 = A_ref_cur[i, 1, 0]
        a11 = A_ref_cur[i, 1, 1]
        for yy in range(size):
            dy = yy - half
            for xx in range(size):
                dx = xx - half
                x = ref_xy[i, 0] + a00 * dx + a01 * dy
                y = ref_xy[i, 1] + a10 * dx + a11 * dy
                v = _bil(img_ref, x, y)
                if np.isnan(v):
                    ok[i] = False
                    v = 0.0
                out[i, yy, xx] = v
    return out, ok


@njit(cache=True, inline="always")
def _align2d_one(img, pb, cx, cy, max_iter, min_update2):
    """2-D inverse-compositional alignment of one bordered patch with a bias term.

    Minimises sum_o (I(c + o) - P(o) - m)^2 over the centre ``c`` and the
    intensity offset ``m`` (SVO ``align2D``); returns (cx, cy, converged).
    """
    size = pb.shape[0]
    S = size - 2
    half = (S - 1) * 0.5
    # Reference gradients and inverse Hessian (constant: inverse compositional).
    gx = np.empty((S, S))
    gy = np.empty((S, S))
    H = np.zeros((3, 3))
    for yy in range(S):
        for xx in range(S):
            a = 0.5 * (pb[yy + 1, xx + 2] - pb[yy + 1, xx])
            b = 0.5 * (pb[yy + 2, xx + 1] - pb[yy, xx + 1])
            gx[yy, xx] = a
            gy[yy, xx] = b
            H[0, 0] += a * a
            H[0, 1] += a * b
            H[0, 2] += a
            H[1, 1] += b * b
            H[1, 2] += b
            H[2, 2] += 1.0
    H[1, 0] = H[0, 1]
    H[2, 0] = H[0, 2]
    H[2, 1] = H[1, 2]
    if abs(np.linalg.det(H)) < 1e-6:
        return cx, cy, False
    Hinv = np.linalg.inv(H)
    m = 0.0
    converged = False
    for _ in range(max_iter):
        j0 = 0.0
        j1 = 0.0
        j2 = 0.0
        for yy in range(S):
            for xx in range(S):
                v = _bil(img, cx + xx - half, cy + yy - half)
                if np.isnan(v):
                    return cx, cy, False
                e = v - pb[yy + 1, xx + 1] - m
                j0 += gx[yy, xx] * e
                j1 += gy[yy, xx] * e
                j2 += e
        du = Hinv[0, 0] * j0 + Hinv[0, 1] * j1 + Hinv[0, 2] * j2
        dv = Hinv[1, 0] * j0 + Hinv[1, 1] * j1 + Hinv[1, 2] * j2
        dm = Hinv[2, 0] * j0 + Hinv[2, 1] * j1 + Hinv[2, 2] * j2
        cx -= du
        cy -= dv
        m += dm
        if du * du + dv * dv < min_update2:
            converged = True
            break
    return cx, cy, converged


@njit(cache=True)
def align2d_batch(img, patches, xy0, max_iter, min_update2):
    """:func:`_align2d_one` for N bordered patches (N, S+2, S+2) from starts (N, 2).

    Returns ((N, 2) refined centres at the image's level, (N,) bool converged).
    """
    n = patches.shape[0]
    out = np.empty((n, 2))
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        x, y, c = _align2d_one(img, patches[i], xy0[i, 0], xy0[i, 1], max_iter, min_update2)
        out[i, 0] = x
        out[i, 1] = y
        ok[i] = c
    return out, ok


@njit(cache=True)
def epipolar_search(img, patches, seg_a, seg_b, step, zmssd_thresh, max_iter, min_update2, ratio):
    """ZMSSD search along epipolar segments, then sub-pixel 2-D refinement (SVO ``findEpipolarMatchDirect``).

    img : (H, W) float32 current image at the search level.
    patches : (N, S+2, S+2) bordered reference patches warped to the search level.
    seg_a, seg_b : (N, 2) segment end points at the search level.
    step : sampling step along the segment (px).
    zmssd_thresh : maximal zero-mean SSD per pixel of the best position.
    ratio : the best score must be below ``ratio`` times the best score farther
        than 2 px from it (distinctiveness; 1 disables the test).
    Returns ((N, 2) match at the search level, (N,) bool found).
    """
    n = patches.shape[0]
    size = patches.shape[1]
    S = size - 2
    half = (S - 1) * 0.5
    npx = S * S
    out = np.full((n, 2), np.nan)
    found = np.zeros(n, np.bool_)
    for i in range(n):
        pb = patches[i]
        rmean = 0.0
        for yy in range(S):
            for xx in range(S):
                rmean += pb[yy + 1, xx + 1]
        rmean /= npx
        r2 = 0.0
        for yy in range(S):
            for xx in range(S):
                r = pb[yy + 1, xx + 1] - rmean
                r2 += r * r
        ax = seg_a[i, 0]
        ay = seg_a[i, 1]
        dx = seg_b[i, 0] - ax
        dy = seg_b[i, 1] - ay
        length = np.sqrt(dx * dx + dy * dy)
        nstep = int(length / step) + 1
        scores = np.full(nstep + 1, 1e30)
        h, w = img.shape
        ox = -(S // 2 - 1)  # even S: a centre at floor(x) + 0.5 has integer patch pixels
        lastx = -1 << 30
        lasty = -1 << 30
        for k in range(nstep + 1):
            t = k / nstep if nstep > 0 else 0.0
            # coarse scan at integer pixels (as SVO): no interpolation, duplicates skipped
            ix = int(np.floor(ax + t * dx))
            iy = int(np.floor(ay + t * dy))
            if ix == lastx and iy == lasty:
                continue
            lastx = ix
            lasty = iy
            x0 = ix + ox
            y0 = iy + ox
            if x0 < 0 or y0 < 0 or x0 + S > w or y0 + S > h:
                continue
            s = 0.0
            s2 = 0.0
            sc = 0.0
            for yy in range(S):
                for xx in range(S):
                    v = img[y0 + yy, x0 + xx]
                    r = pb[yy + 1, xx + 1] - rmean
                    s += v
                    s2 += v * v
                    sc += v * r
            # sum((c - cm) - r)^2 = sum c^2 - npx cm^2 - 2 sum c r + sum r^2
            cm = s / npx
            scores[k] = s2 - npx * cm * cm - 2.0 * sc + r2
        kb = 0
        for k in range(nstep + 1):
            if scores[k] < scores[kb]:
                kb = k
        best = scores[kb]
        if best > 1e29 or best / npx > zmssd_thresh:
            continue
        second = 1e30
        min_dk = 2.0 / max(length / max(nstep, 1), 1e-9)
        for k in range(nstep + 1):
            if abs(k - kb) > min_dk and scores[k] < second:
                second = scores[k]
        if second < 1e29 and best > ratio * second:
            continue
        t = kb / nstep if nstep > 0 else 0.0
        bx = np.floor(ax + t * dx) + 0.5
        by = np.floor(ay + t * dy) + 0.5
        x, y, c = _align2d_one(img, pb, bx, by, max_iter, min_update2)
        if c and (x - bx) ** 2 + (y - by) ** 2 < 4.0:
            out[i, 0] = x
            out[i, 1] = y
            found[i] = True
    return out, found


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
        X = T[0, 0] * pts[i, 0] + T[0, 1] * pts[i, 1] + T[0, 2] * pts[i, 2] + T[0, 3]
        Y = T[1, 0] * pts[i, 0] + T[1, 1] * pts[i, 1] + T[1, 2] * pts[i, 2] + T[1, 3]
        Z = T[2, 0] * pts[i, 0] + T[2, 1] * pts[i, 1] + T[2, 2] * pts[i, 2] + T[2, 3]
        if Z <= 1e-6:
            continue
        u = fx * X / Z + cx
        v = fy * Y / Z + cy
        allv = True
        for k in range(npx):
            c = _bil(img, u + offx[k], v + offy[k])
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
        X = T[0, 0] * pts[i, 0] + T[0, 1] * pts[i, 1] + T[0, 2] * pts[i, 2] + T[0, 3]
        Y = T[1, 0] * pts[i, 0] + T[1, 1] * pts[i, 1] + T[1, 2] * pts[i, 2] + T[1, 3]
        Z = T[2, 0] * pts[i, 0] + T[2, 1] * pts[i, 1] + T[2, 2] * pts[i, 2] + T[2, 3]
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
