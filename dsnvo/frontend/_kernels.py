"""Numba kernels of the front end's hot loops.

Each stage that runs per feature or per seed is one kernel call per reference keyframe
(or per pyramid level), with the per-item geometry inside it, instead of a dozen numpy
passes over small arrays: feature alignment (:func:`align_features_kernel`), the depth
filter's epipolar search, triangulation and seed update (:func:`update_seed_group`),
the Gauss-Newton loop of sparse image alignment (:func:`align_level`), motion-only pose
optimisation's normal equations, and the pyramid's box half-sampling. The numpy-facing
functions of :mod:`.matcher` and :mod:`.depth_filter` (``affine_warp``,
``clip_segments``, ``epipolar_match``, ``update_seeds``) are thin wrappers of the same
scalar helpers, so tests of those functions test the code the kernels run.

Conventions: images are float32 (H, W) of one pyramid level; a patch of side
``S`` centred at ``c`` samples the offsets ``k - (S - 1) / 2`` (k = 0..S-1)
in x and y, so the centre is the patch's geometric centre. A *bordered* patch
has side ``S + 2`` (one pixel of border for central-difference gradients).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dsnvo.core.numba_linalg import cholesky_solve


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
        out[i] = _bil(img, xs[i], ys[i])
    return out


@njit(cache=True, inline="always")
def _warp_patch(img_ref, x0, y0, a00, a01, a10, a11, out):
    """One bordered patch ``out`` (size, size) sampled around ``(x0, y0)`` of ``img_ref`` through the
    affine map ``[[a00, a01], [a10, a11]]`` of patch offsets; False if it leaves the image (zeros there)."""
    size = out.shape[0]
    half = (size - 1) * 0.5
    ok = True
    for yy in range(size):
        dy = yy - half
        for xx in range(size):
            dx = xx - half
            v = _bil(img_ref, x0 + a00 * dx + a01 * dy, y0 + a10 * dx + a11 * dy)
            if np.isnan(v):
                ok = False
                v = 0.0
            out[yy, xx] = v
    return ok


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
    for i in range(n):
        ok[i] = _warp_patch(img_ref, ref_xy[i, 0], ref_xy[i, 1], A_ref_cur[i, 0, 0], A_ref_cur[i, 0, 1],
                            A_ref_cur[i, 1, 0], A_ref_cur[i, 1, 1], out[i])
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


@njit(cache=True, inline="always")
def _epi_one(img, pb, ax, ay, ex, ey, step, zmssd_thresh, max_iter, min_update2, ratio):
    """ZMSSD search of one bordered patch ``pb`` along the segment (ax, ay) -> (ex, ey) of ``img``
    (search level), then sub-pixel 2-D refinement (SVO ``findEpipolarMatchDirect``).

    step : sampling step along the segment (px); zmssd_thresh : maximal zero-mean SSD per pixel of
    the best position; ratio : the best score must be below ``ratio`` times the best score farther
    than 2 px from it (distinctiveness; 1 disables the test). Returns (x, y, found).
    """
    size = pb.shape[0]
    S = size - 2
    npx = S * S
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
    dx = ex - ax
    dy = ey - ay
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
        return np.nan, np.nan, False
    second = 1e30
    min_dk = 2.0 / max(length / max(nstep, 1), 1e-9)
    for k in range(nstep + 1):
        if abs(k - kb) > min_dk and scores[k] < second:
            second = scores[k]
    if second < 1e29 and best > ratio * second:
        return np.nan, np.nan, False
    t = kb / nstep if nstep > 0 else 0.0
    bx = np.floor(ax + t * dx) + 0.5
    by = np.floor(ay + t * dy) + 0.5
    x, y, c = _align2d_one(img, pb, bx, by, max_iter, min_update2)
    if c and (x - bx) ** 2 + (y - by) ** 2 < 4.0:
        return x, y, True
    return np.nan, np.nan, False


@njit(cache=True, inline="always")
def _transform(T, px, py, pz):
    """The point ``T @ p`` of a (4, 4) rigid transform: ``(X, Y, Z)``."""
    return (T[0, 0] * px + T[0, 1] * py + T[0, 2] * pz + T[0, 3],
            T[1, 0] * px + T[1, 1] * py + T[1, 2] * pz + T[1, 3],
            T[2, 0] * px + T[2, 1] * py + T[2, 2] * pz + T[2, 3])


@njit(cache=True, inline="always")
def _project(fx, fy, cx, cy, T, px, py, pz):
    """Pixel of the point ``T @ p`` (its z too): ``(u, v, z)``; z <= 0 is the caller's to reject."""
    X, Y, Z = _transform(T, px, py, pz)
    return fx * X / Z + cx, fy * Y / Z + cy, Z


@njit(cache=True, inline="always")
def _affine_warp_one(fx, fy, cx, cy, T, u, v, px, py, pz, half):
    """``A_cur_ref`` (a00, a01, a10, a11) of one point (see :func:`dsnvo.frontend.matcher.affine_warp`):
    the point at its range ``|p|`` along the bearing of the reference pixel ``(u, v)``, a
    fronto-parallel patch there, its offsets of ``half`` px in u and v projected by ``T`` (T_cur_ref)."""
    bx = (u - cx) / fx
    by = (v - cy) / fy
    nb = np.sqrt(bx * bx + by * by + 1.0)
    r = np.sqrt(px * px + py * py + pz * pz)
    x0 = bx / nb * r
    y0 = by / nb * r
    z = 1.0 / nb * r
    u0, v0, _ = _project(fx, fy, cx, cy, T, x0, y0, z)
    uu, vu, _ = _project(fx, fy, cx, cy, T, (u + half - cx) / fx * z, by * z, z)
    uv_, vv, _ = _project(fx, fy, cx, cy, T, bx * z, (v + half - cy) / fy * z, z)
    return (uu - u0) / half, (uv_ - u0) / half, (vu - v0) / half, (vv - v0) / half


@njit(cache=True)
def affine_warp_batch(fx, fy, cx, cy, T, ref_uv, p_ref, half):
    """(N, 2, 2) :func:`_affine_warp_one` of N points ``p_ref`` (reference frame) seen at ``ref_uv``."""
    n = ref_uv.shape[0]
    A = np.empty((n, 2, 2))
    for i in range(n):
        a00, a01, a10, a11 = _affine_warp_one(fx, fy, cx, cy, T, ref_uv[i, 0], ref_uv[i, 1],
                                              p_ref[i, 0], p_ref[i, 1], p_ref[i, 2], half)
        A[i, 0, 0] = a00
        A[i, 0, 1] = a01
        A[i, 1, 0] = a10
        A[i, 1, 1] = a11
    return A


@njit(cache=True, inline="always")
def _search_level(det, max_level):
    """Pyramid level where a patch warped with determinant ``det`` has about its reference size
    (SVO ``getBestSearchLevel``)."""
    D = abs(det)
    level = 0
    while D > 3.0 and level < max_level:
        level += 1
        D *= 0.25
    return level


@njit(cache=True, inline="always")
def _reference_patch(img_ref, u, v, a00, a01, a10, a11, max_level, out):
    """Warp the bordered reference patch of a point whose ``A_cur_ref`` is (a00, a01, a10, a11) for
    its search level: ``(level, ok)``; ok False when the warp is degenerate (|det| <= 1e-3) or the
    patch leaves the reference image."""
    det = a00 * a11 - a01 * a10
    if not abs(det) > 1e-3:
        return 0, False
    level = _search_level(det, max_level)
    s = 2.0**level / det  # inverse warp: current search-level offsets -> level-0 reference offsets
    return level, _warp_patch(img_ref, u, v, a11 * s, -a01 * s, -a10 * s, a00 * s, out)


@njit(cache=True, inline="always")
def _clip(ax, ay, bx, by, x0, y0, x1, y1):
    """Liang-Barsky clip of the segment a -> b to [x0, x1] x [y0, y1]: (ax', ay', bx', by', ok)."""
    dx = bx - ax
    dy = by - ay
    t0 = 0.0
    t1 = 1.0
    for k in range(4):
        if k == 0:
            p, q = -dx, ax - x0
        elif k == 1:
            p, q = dx, x1 - ax
        elif k == 2:
            p, q = -dy, ay - y0
        else:
            p, q = dy, y1 - ay
        if abs(p) < 1e-12:
            if q < 0:
                return ax, ay, bx, by, False
            continue
        r = q / p
        if p < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
    if not t0 <= t1:
        return ax, ay, bx, by, False
    return ax + t0 * dx, ay + t0 * dy, ax + t1 * dx, ay + t1 * dy, True


@njit(cache=True)
def clip_batch(a, b, x0, y0, x1, y1):
    """:func:`_clip` of N segments a -> b (N, 2): (a' (N, 2), b' (N, 2), ok (N,))."""
    n = a.shape[0]
    ca = np.empty((n, 2))
    cb = np.empty((n, 2))
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        ca[i, 0], ca[i, 1], cb[i, 0], cb[i, 1], ok[i] = _clip(a[i, 0], a[i, 1], b[i, 0], b[i, 1], x0, y0, x1, y1)
    return ca, cb, ok


@njit(cache=True, inline="always")
def _in_image(u, v, w, h, border):
    return u >= border and v >= border and u <= w - 1 - border and v <= h - 1 - border


@njit(cache=True, inline="always")
def _epi_match_one(cur_pyr, ref_img, T, u, v, f0, f1, f2, r_mu, r_near, r_far, fx, fy, cx, cy, patch_size,
                   max_level, step, zmssd_thresh, max_epi_length, ratio, half, pb):
    """The epipolar match of one seed (see :func:`epipolar_match_kernel`; ``pb``: patch buffer):
    ``(x, y, found, searched)`` with (x, y) the level-0 match."""
    h0, w0 = cur_pyr[0].shape
    lo = float(patch_size)
    _, _, zm = _project(fx, fy, cx, cy, T, f0 * r_mu, f1 * r_mu, f2 * r_mu)
    ua, va, za = _project(fx, fy, cx, cy, T, f0 * r_near, f1 * r_near, f2 * r_near)
    ub, vb, zb = _project(fx, fy, cx, cy, T, f0 * r_far, f1 * r_far, f2 * r_far)
    if not (zm > 1e-3 and za > 1e-3 and zb > 1e-3):
        return np.nan, np.nan, False, False
    if not (abs(ua) < 1e6 and abs(va) < 1e6 and abs(ub) < 1e6 and abs(vb) < 1e6):
        return np.nan, np.nan, False, False  # also non-finite
    ax, ay, bx, by, inside = _clip(ua, va, ub, vb, lo, lo, w0 - 1 - lo, h0 - 1 - lo)
    if not inside:
        return np.nan, np.nan, False, False
    a00, a01, a10, a11 = _affine_warp_one(fx, fy, cx, cy, T, u, v, f0 * r_mu, f1 * r_mu, f2 * r_mu, half)
    L, pok = _reference_patch(ref_img, u, v, a00, a01, a10, a11, max_level, pb)
    if not pok:
        return np.nan, np.nan, False, False
    s = 2.0**-L
    ax = (ax + 0.5) * s - 0.5
    ay = (ay + 0.5) * s - 0.5
    bx = (bx + 0.5) * s - 0.5
    by = (by + 0.5) * s - 0.5
    length = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
    if not length <= max_epi_length:
        return np.nan, np.nan, False, False
    if length < 2.0:  # short segments: align directly at the middle (SVO), no line search
        ax = bx = 0.5 * (ax + bx)
        ay = by = 0.5 * (ay + by)
    x, y, ok = _epi_one(cur_pyr[L], pb, ax, ay, bx, by, step, zmssd_thresh, 10, 0.03**2, ratio)
    x = (x + 0.5) * 2.0**L - 0.5
    y = (y + 0.5) * 2.0**L - 0.5
    return x, y, ok and _in_image(x, y, w0, h0, patch_size * 0.5 + 1.0), True


@njit(cache=True)
def epipolar_match_kernel(cur_pyr, ref_img, T, ref_uv, f_ref, r_mu, r_near, r_far, fx, fy, cx, cy,
                          patch_size, max_level, step, zmssd_thresh, max_epi_length, ratio, half):
    """The epipolar matches of one reference keyframe's seeds (:func:`dsnvo.frontend.matcher.epipolar_match`).

    cur_pyr : tuple of the current image's pyramid levels (float32); T : (4, 4) T_cur_ref. Per seed:
    the segment between the projections of its near and far hypotheses, clipped to the image (a
    ``patch_size`` border); the reference patch warped for the search level of its mean's affine
    warp; the ZMSSD search (:func:`_epi_one`; segments shorter than 2 px: refinement at their middle
    only). Returns (uv (N, 2) level-0 match, found (N,), searched (N,): a search was made).
    """
    n = ref_uv.shape[0]
    uv = np.full((n, 2), np.nan)
    found = np.zeros(n, np.bool_)
    searched = np.zeros(n, np.bool_)
    pb = np.empty((patch_size + 2, patch_size + 2), np.float32)
    for i in range(n):
        uv[i, 0], uv[i, 1], found[i], searched[i] = _epi_match_one(
            cur_pyr, ref_img, T, ref_uv[i, 0], ref_uv[i, 1], f_ref[i, 0], f_ref[i, 1], f_ref[i, 2], r_mu[i],
            r_near[i], r_far[i], fx, fy, cx, cy, patch_size, max_level, step, zmssd_thresh, max_epi_length, ratio,
            half, pb)
    return uv, found, searched


@njit(cache=True, inline="always")
def _triangulate_range(T, f0, f1, f2, g0, g1, g2):
    """Range along the reference bearing ``f`` minimising ``|z_r R f + t - z_c g|`` (SVO; ``g``: the
    current bearing, T = T_cur_ref): ``(z_r, ok)``, ok when the system is regular and both ranges > 0."""
    r0 = T[0, 0] * f0 + T[0, 1] * f1 + T[0, 2] * f2
    r1 = T[1, 0] * f0 + T[1, 1] * f1 + T[1, 2] * f2
    r2 = T[2, 0] * f0 + T[2, 1] * f1 + T[2, 2] * f2
    t0, t1, t2 = T[0, 3], T[1, 3], T[2, 3]
    a11 = r0 * r0 + r1 * r1 + r2 * r2
    a12 = -(r0 * g0 + r1 * g1 + r2 * g2)
    a22 = g0 * g0 + g1 * g1 + g2 * g2
    b1 = -(r0 * t0 + r1 * t1 + r2 * t2)
    b2 = g0 * t0 + g1 * t1 + g2 * t2
    det = a11 * a22 - a12 * a12
    if not abs(det) > 1e-12:
        return 0.0, False
    z_r = (a22 * b1 - a12 * b2) / det
    z_c = (a11 * b2 - a12 * b1) / det
    return z_r, z_r > 0 and z_c > 0


@njit(cache=True, inline="always")
def _tau(T_ref_cur, f0, f1, f2, z, px_error_angle):
    """Range uncertainty of the range ``z`` along the unit reference bearing ``f`` for a one-pixel error
    (SVO ``computeTau``; Forster et al. 2014, sec. V, the angle construction of fig. 5)."""
    t0, t1, t2 = T_ref_cur[0, 3], T_ref_cur[1, 3], T_ref_cur[2, 3]
    tn = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if tn < 1e-12:
        return np.inf
    a0, a1, a2 = f0 * z - t0, f1 * z - t1, f2 * z - t2
    an = max(np.sqrt(a0 * a0 + a1 * a1 + a2 * a2), 1e-12)
    alpha = np.arccos(min(max((f0 * t0 + f1 * t1 + f2 * t2) / tn, -1.0), 1.0))
    beta = np.arccos(min(max(-(a0 * t0 + a1 * t1 + a2 * t2) / (tn * an), -1.0), 1.0))
    beta_plus = beta + px_error_angle
    gamma_plus = np.pi - alpha - beta_plus
    return tn * np.sin(beta_plus) / max(np.sin(gamma_plus), 1e-12) - z


@njit(cache=True, inline="always")
def _update_seed(mu, sigma2, a, b, z_range, x, tau2, outlier_model=0):
    """One Gaussian x Beta update of a seed with the inverse-range measurement ``x`` of variance
    ``tau2`` (Vogiatzis & Hernandez 2011, moment matching as SVO ``updateSeed``): (mu, sigma2, a, b).

    ``outlier_model`` 0: the outlier density is uniform over the inverse-range interval, 1 / z_range
    (SVO). 1: CNN-SVO's term, which draws a depth in metres uniformly between the seed's
    1-sigma bounds (the far one capped at 150 m) and uses it as the density; here its expected
    value, the midpoint of those bounds, so the update stays deterministic.
    """
    norm_scale = np.sqrt(sigma2 + tau2)
    s2 = 1.0 / (1.0 / sigma2 + 1.0 / tau2)
    m = s2 * (mu / sigma2 + x / tau2)
    gauss = np.exp(-0.5 * ((x - mu) / norm_scale) ** 2) / (norm_scale * np.sqrt(2.0 * np.pi))
    C1 = a / (a + b) * gauss
    if outlier_model == 1:
        sig = np.sqrt(sigma2)
        C2 = b / (a + b) * 0.5 * (1.0 / (mu + sig) + 1.0 / max(mu - sig, 1.0 / 150.0))
    else:
        C2 = b / (a + b) / z_range
    nrm = C1 + C2
    C1 = C1 / nrm
    C2 = C2 / nrm
    f = C1 * (a + 1.0) / (a + b + 1.0) + C2 * a / (a + b + 1.0)
    e = C1 * (a + 1.0) * (a + 2.0) / ((a + b + 1.0) * (a + b + 2.0)) + C2 * a * (a + 1.0) / (
        (a + b + 1.0) * (a + b + 2.0))
    mu_new = C1 * m + C2 * mu
    sigma2_new = C1 * (s2 + m * m) + C2 * (sigma2 + mu * mu) - mu_new * mu_new
    a_new = (e - f) / (f - e / f)
    b_new = a_new * (1.0 - f) / f
    return mu_new, max(sigma2_new, 1e-30), a_new, b_new


@njit(cache=True)
def update_seeds_batch(mu, sigma2, a, b, z_range, x, tau2, outlier_model=0):
    """:func:`_update_seed` of N seeds (all (N,) arrays): the new (mu, sigma2, a, b)."""
    n = mu.shape[0]
    out = np.empty((4, n))
    for i in range(n):
        out[0, i], out[1, i], out[2, i], out[3, i] = _update_seed(mu[i], sigma2[i], a[i], b[i], z_range[i], x[i],
                                                                  tau2[i], outlier_model)
    return out[0], out[1], out[2], out[3]


@njit(cache=True)
def update_seed_group(cur_pyr, ref_img, T_cur_ref, T_ref_cur, idx, uv, f, mu, sigma2, a, b, z_range, n_upd,
                      search_sigmas, fx, fy, cx, cy, patch_size, max_level, step, zmssd_thresh, max_epi_length,
                      ratio, half, px_error_angle, outlier_model=0):
    """Update the seeds ``idx`` of one reference keyframe with the current frame, in place
    (:meth:`dsnvo.frontend.depth_filter.DepthFilter.update`).

    Per seed: the epipolar match (:func:`_epi_match_one`) over the ranges of ``mu +- search_sigmas
    sigma`` in inverse range (the far end capped at 1e4 / the group's mean mu); a search without a
    match adds 1 to ``b`` (evidence for the outlier model, SVO); a match is triangulated, its
    inverse-range variance taken from the one-pixel range error (:func:`_tau`), and the seed updated
    (:func:`_update_seed`). Returns the counts (searched, found, updated).
    """
    n = idx.shape[0]
    if n == 0:
        return 0, 0, 0
    pb = np.empty((patch_size + 2, patch_size + 2), np.float32)
    mean_mu = 0.0
    for j in range(n):
        mean_mu += mu[idx[j]]
    far_cap = 1e4 / max(mean_mu / n, 1e-9)
    n_searched = 0
    n_found = 0
    n_updated = 0
    for j in range(n):
        i = idx[j]
        sig = np.sqrt(sigma2[i])
        r_near = 1.0 / (mu[i] + search_sigmas * sig)
        r_far = min(1.0 / max(mu[i] - search_sigmas * sig, 1e-8), far_cap)
        f0, f1, f2 = f[i, 0], f[i, 1], f[i, 2]
        x, y, found, searched = _epi_match_one(
            cur_pyr, ref_img, T_cur_ref, uv[i, 0], uv[i, 1], f0, f1, f2, 1.0 / mu[i], r_near, r_far, fx, fy, cx, cy,
            patch_size, max_level, step, zmssd_thresh, max_epi_length, ratio, half, pb)
        n_searched += searched
        n_found += found
        if not found:
            if searched:
                b[i] += 1.0
            continue
        g0 = (x - cx) / fx
        g1 = (y - cy) / fy
        gn = np.sqrt(g0 * g0 + g1 * g1 + 1.0)
        z, ok = _triangulate_range(T_cur_ref, f0, f1, f2, g0 / gn, g1 / gn, 1.0 / gn)
        if not ok:
            continue
        tau = _tau(T_ref_cur, f0, f1, f2, z, px_error_angle)
        tau_inv = 0.5 * (1.0 / max(z - tau, 1e-7) - 1.0 / (z + tau))
        if not (np.isfinite(tau_inv) and tau_inv > 0):
            continue
        mu[i], sigma2[i], a[i], b[i] = _update_seed(mu[i], sigma2[i], a[i], b[i], z_range[i], 1.0 / z,
                                                    tau_inv * tau_inv, outlier_model)
        n_upd[i] += 1
        n_updated += 1
    return n_searched, n_found, n_updated


@njit(cache=True)
def align_features_kernel(cur_pyr, ref_img, T_c_w, T_r_w, T_c_r, ref_uv, points_w, fx, fy, cx, cy,
                          patch_size, max_iter, max_level, max_shift, half):
    """Feature alignment of the map points of one reference keyframe
    (:func:`dsnvo.frontend.matcher.align_features`): per point its projection predicted by
    ``T_c_w``, the reference patch warped (``T_c_r``) for its search level, 2-D inverse-compositional
    alignment there; ok where it converged within ``max_shift`` px of the prediction and inside the
    image. Returns (uv (N, 2) level 0, level (N,), ok (N,))."""
    n = ref_uv.shape[0]
    h0, w0 = cur_pyr[0].shape
    uv = np.full((n, 2), np.nan)
    lev = np.zeros(n, np.int64)
    ok = np.zeros(n, np.bool_)
    S2 = patch_size + 2
    pb = np.empty((S2, S2), np.float32)
    border = patch_size * 0.5 + 1.0
    for i in range(n):
        pu, pv, pz = _project(fx, fy, cx, cy, T_c_w, points_w[i, 0], points_w[i, 1], points_w[i, 2])
        if not pz > 1e-3:
            continue
        X, Y, Z = _transform(T_r_w, points_w[i, 0], points_w[i, 1], points_w[i, 2])
        if not Z > 1e-6:
            continue
        a00, a01, a10, a11 = _affine_warp_one(fx, fy, cx, cy, T_c_r, ref_uv[i, 0], ref_uv[i, 1], X, Y, Z, half)
        L, pok = _reference_patch(ref_img, ref_uv[i, 0], ref_uv[i, 1], a00, a01, a10, a11, max_level, pb)
        lev[i] = L  # 0 where the warp is degenerate
        if not (pok and np.isfinite(pu) and np.isfinite(pv)):
            continue
        s = 2.0**-L
        x, y, conv = _align2d_one(cur_pyr[L], pb, (pu + 0.5) * s - 0.5, (pv + 0.5) * s - 0.5, max_iter, 0.03**2)
        x = (x + 0.5) * 2.0**L - 0.5
        y = (y + 0.5) * 2.0**L - 0.5
        uv[i, 0] = x
        uv[i, 1] = y
        ok[i] = conv and np.sqrt((x - pu) ** 2 + (y - pv) ** 2) < max_shift and _in_image(x, y, w0, h0, border)
    return uv, lev, ok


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


@njit(cache=True, inline="always")
def _se3_exp(xi):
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
        E = _se3_exp(-delta[:6])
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
