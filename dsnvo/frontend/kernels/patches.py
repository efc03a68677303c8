"""Numba kernels of feature alignment and the epipolar search (:mod:`dsnvo.frontend.matcher`).

The affine warp of a reference patch, the 2-D inverse-compositional alignment of bordered
patches, the ZMSSD search along an epipolar segment, and per reference keyframe the whole
feature alignment (:func:`align_features_kernel`) and epipolar matching
(:func:`epipolar_match_kernel`). The numpy-facing functions of :mod:`dsnvo.frontend.matcher`
(``affine_warp``, ``clip_segments``, ``epipolar_match``) wrap the same scalar helpers, so tests
of those functions test the code the kernels run. Conventions: :mod:`.image`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .image import bil, project_point, transform_point


@njit(cache=True, inline="always")
def warp_patch(img_ref, x0, y0, a00, a01, a10, a11, out):
    """One bordered patch ``out`` (size, size) sampled around ``(x0, y0)`` of ``img_ref`` through the
    affine map ``[[a00, a01], [a10, a11]]`` of patch offsets; False if it leaves the image (zeros there)."""
    size = out.shape[0]
    half = (size - 1) * 0.5
    ok = True
    for yy in range(size):
        dy = yy - half
        for xx in range(size):
            dx = xx - half
            v = bil(img_ref, x0 + a00 * dx + a01 * dy, y0 + a10 * dx + a11 * dy)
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
        ok[i] = warp_patch(img_ref, ref_xy[i, 0], ref_xy[i, 1], A_ref_cur[i, 0, 0], A_ref_cur[i, 0, 1],
                            A_ref_cur[i, 1, 0], A_ref_cur[i, 1, 1], out[i])
    return out, ok


@njit(cache=True, inline="always")
def align2d_one(img, pb, cx, cy, max_iter, min_update2):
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
                v = bil(img, cx + xx - half, cy + yy - half)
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
    """:func:`align2d_one` for N bordered patches (N, S+2, S+2) from starts (N, 2).

    Returns ((N, 2) refined centres at the image's level, (N,) bool converged).
    """
    n = patches.shape[0]
    out = np.empty((n, 2))
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        x, y, c = align2d_one(img, patches[i], xy0[i, 0], xy0[i, 1], max_iter, min_update2)
        out[i, 0] = x
        out[i, 1] = y
        ok[i] = c
    return out, ok


@njit(cache=True, inline="always")
def epi_one(img, pb, ax, ay, ex, ey, step, zmssd_thresh, max_iter, min_update2, ratio):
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
    x, y, c = align2d_one(img, pb, bx, by, max_iter, min_update2)
    if c and (x - bx) ** 2 + (y - by) ** 2 < 4.0:
        return x, y, True
    return np.nan, np.nan, False


@njit(cache=True, inline="always")
def affine_warp_one(fx, fy, cx, cy, T, u, v, px, py, pz, half):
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
    u0, v0, _ = project_point(fx, fy, cx, cy, T, x0, y0, z)
    uu, vu, _ = project_point(fx, fy, cx, cy, T, (u + half - cx) / fx * z, by * z, z)
    uv_, vv, _ = project_point(fx, fy, cx, cy, T, bx * z, (v + half - cy) / fy * z, z)
    return (uu - u0) / half, (uv_ - u0) / half, (vu - v0) / half, (vv - v0) / half


@njit(cache=True)
def affine_warp_batch(fx, fy, cx, cy, T, ref_uv, p_ref, half):
    """(N, 2, 2) :func:`affine_warp_one` of N points ``p_ref`` (reference frame) seen at ``ref_uv``."""
    n = ref_uv.shape[0]
    A = np.empty((n, 2, 2))
    for i in range(n):
        a00, a01, a10, a11 = affine_warp_one(fx, fy, cx, cy, T, ref_uv[i, 0], ref_uv[i, 1],
                                              p_ref[i, 0], p_ref[i, 1], p_ref[i, 2], half)
        A[i, 0, 0] = a00
        A[i, 0, 1] = a01
        A[i, 1, 0] = a10
        A[i, 1, 1] = a11
    return A


@njit(cache=True, inline="always")
def search_level(det, max_level):
    """Pyramid level where a patch warped with determinant ``det`` has about its reference size
    (SVO ``getBestSearchLevel``)."""
    D = abs(det)
    level = 0
    while D > 3.0 and level < max_level:
        level += 1
        D *= 0.25
    return level


@njit(cache=True, inline="always")
def reference_patch(ref_pyr, u, v, ref_level, a00, a01, a10, a11, max_level, out):
    """Warp the bordered reference patch of a point whose ``A_cur_ref`` (level-0 offsets) is
    (a00, a01, a10, a11) for its search level: ``(level, ok)``; ok False when the warp is degenerate
    (|det| <= 1e-3) or the patch leaves the reference image.

    The patch is sampled from ``ref_pyr[ref_level]``, the level of the reference feature (SVO
    ``warpAffine`` on ``img_pyr_[ref_ftr.level]``): a level-``R`` patch covers ``2^R`` times the
    level-0 area, so the search level is the one where the current image shows it at about that
    size (the warp's determinant times ``4^R``), and the pixels come from the smoothed level
    rather than from level 0 with a stride. ``ref_level = 0`` samples level 0."""
    det = a00 * a11 - a01 * a10
    if not abs(det) > 1e-3:
        return 0, False
    R = min(max(ref_level, 0), len(ref_pyr) - 1)
    level = search_level(det * 4.0**R, max_level)
    s = 2.0 ** (level - R) / det  # inverse warp: current search-level offsets -> level-R reference offsets
    if R == 0:
        return level, warp_patch(ref_pyr[0], u, v, a11 * s, -a01 * s, -a10 * s, a00 * s, out)
    r = 2.0**-R
    return level, warp_patch(ref_pyr[R], (u + 0.5) * r - 0.5, (v + 0.5) * r - 0.5, a11 * s, -a01 * s, -a10 * s,
                             a00 * s, out)


@njit(cache=True, inline="always")
def clip_segment(ax, ay, bx, by, x0, y0, x1, y1):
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
    """:func:`clip_segment` of N segments a -> b (N, 2): (a' (N, 2), b' (N, 2), ok (N,))."""
    n = a.shape[0]
    ca = np.empty((n, 2))
    cb = np.empty((n, 2))
    ok = np.zeros(n, np.bool_)
    for i in range(n):
        ca[i, 0], ca[i, 1], cb[i, 0], cb[i, 1], ok[i] = clip_segment(a[i, 0], a[i, 1], b[i, 0], b[i, 1], x0, y0, x1, y1)
    return ca, cb, ok


@njit(cache=True, inline="always")
def in_image(u, v, w, h, border):
    """(u, v) lies at least ``border`` px inside a ``w`` x ``h`` image."""
    return u >= border and v >= border and u <= w - 1 - border and v <= h - 1 - border


@njit(cache=True, inline="always")
def epi_match_one(cur_pyr, ref_pyr, ref_level, T, u, v, f0, f1, f2, r_mu, r_near, r_far, fx, fy, cx, cy,
                   patch_size, max_level, step, zmssd_thresh, max_epi_length, ratio, half, pb):
    """The epipolar match of one seed (see :func:`epipolar_match_kernel`; ``pb``: patch buffer;
    ``ref_level``: the seed's feature level in ``ref_pyr``): ``(x, y, found, searched)`` with (x, y)
    the level-0 match."""
    h0, w0 = cur_pyr[0].shape
    lo = float(patch_size)
    _, _, zm = project_point(fx, fy, cx, cy, T, f0 * r_mu, f1 * r_mu, f2 * r_mu)
    ua, va, za = project_point(fx, fy, cx, cy, T, f0 * r_near, f1 * r_near, f2 * r_near)
    ub, vb, zb = project_point(fx, fy, cx, cy, T, f0 * r_far, f1 * r_far, f2 * r_far)
    if not (zm > 1e-3 and za > 1e-3 and zb > 1e-3):
        return np.nan, np.nan, False, False
    if not (abs(ua) < 1e6 and abs(va) < 1e6 and abs(ub) < 1e6 and abs(vb) < 1e6):
        return np.nan, np.nan, False, False  # also non-finite
    ax, ay, bx, by, inside = clip_segment(ua, va, ub, vb, lo, lo, w0 - 1 - lo, h0 - 1 - lo)
    if not inside:
        return np.nan, np.nan, False, False
    a00, a01, a10, a11 = affine_warp_one(fx, fy, cx, cy, T, u, v, f0 * r_mu, f1 * r_mu, f2 * r_mu, half)
    L, pok = reference_patch(ref_pyr, u, v, ref_level, a00, a01, a10, a11, max_level, pb)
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
    x, y, ok = epi_one(cur_pyr[L], pb, ax, ay, bx, by, step, zmssd_thresh, 10, 0.03**2, ratio)
    x = (x + 0.5) * 2.0**L - 0.5
    y = (y + 0.5) * 2.0**L - 0.5
    return x, y, ok and in_image(x, y, w0, h0, patch_size * 0.5 + 1.0), True


@njit(cache=True)
def epipolar_match_kernel(cur_pyr, ref_pyr, ref_level, T, ref_uv, f_ref, r_mu, r_near, r_far, fx, fy, cx, cy,
                          patch_size, max_level, step, zmssd_thresh, max_epi_length, ratio, half):
    """The epipolar matches of one reference keyframe's seeds (:func:`dsnvo.frontend.matcher.epipolar_match`).

    cur_pyr / ref_pyr : tuples of the current and reference images' pyramid levels (float32);
    ref_level : (N,) the seeds' feature levels in ``ref_pyr``; T : (4, 4) T_cur_ref. Per seed:
    the segment between the projections of its near and far hypotheses, clipped to the image (a
    ``patch_size`` border); the reference patch warped for the search level of its mean's affine
    warp; the ZMSSD search (:func:`epi_one`; segments shorter than 2 px: refinement at their middle
    only). Returns (uv (N, 2) level-0 match, found (N,), searched (N,): a search was made).
    """
    n = ref_uv.shape[0]
    uv = np.full((n, 2), np.nan)
    found = np.zeros(n, np.bool_)
    searched = np.zeros(n, np.bool_)
    pb = np.empty((patch_size + 2, patch_size + 2), np.float32)
    for i in range(n):
        uv[i, 0], uv[i, 1], found[i], searched[i] = epi_match_one(
            cur_pyr, ref_pyr, ref_level[i], T, ref_uv[i, 0], ref_uv[i, 1], f_ref[i, 0], f_ref[i, 1], f_ref[i, 2],
            r_mu[i], r_near[i], r_far[i], fx, fy, cx, cy, patch_size, max_level, step, zmssd_thresh, max_epi_length,
            ratio, half, pb)
    return uv, found, searched


@njit(cache=True)
def align_features_kernel(cur_pyr, ref_pyr, ref_level, T_c_w, T_r_w, T_c_r, ref_uv, points_w, fx, fy, cx, cy,
                          patch_size, max_iter, max_level, max_shift, half):
    """Feature alignment of the map points of one reference keyframe
    (:func:`dsnvo.frontend.matcher.align_features`): per point its projection predicted by
    ``T_c_w``, the reference patch (level ``ref_level[i]`` of ``ref_pyr``) warped (``T_c_r``) for its
    search level, 2-D inverse-compositional alignment there; ok where it converged within ``max_shift``
    px of the prediction and inside the image. Returns (uv (N, 2) level 0, level (N,), ok (N,))."""
    n = ref_uv.shape[0]
    h0, w0 = cur_pyr[0].shape
    uv = np.full((n, 2), np.nan)
    lev = np.zeros(n, np.int64)
    ok = np.zeros(n, np.bool_)
    S2 = patch_size + 2
    pb = np.empty((S2, S2), np.float32)
    border = patch_size * 0.5 + 1.0
    for i in range(n):
        pu, pv, pz = project_point(fx, fy, cx, cy, T_c_w, points_w[i, 0], points_w[i, 1], points_w[i, 2])
        if not pz > 1e-3:
            continue
        X, Y, Z = transform_point(T_r_w, points_w[i, 0], points_w[i, 1], points_w[i, 2])
        if not Z > 1e-6:
            continue
        a00, a01, a10, a11 = affine_warp_one(fx, fy, cx, cy, T_c_r, ref_uv[i, 0], ref_uv[i, 1], X, Y, Z, half)
        L, pok = reference_patch(ref_pyr, ref_uv[i, 0], ref_uv[i, 1], ref_level[i], a00, a01, a10, a11, max_level, pb)
        lev[i] = L  # 0 where the warp is degenerate
        if not (pok and np.isfinite(pu) and np.isfinite(pv)):
            continue
        s = 2.0**-L
        x, y, conv = align2d_one(cur_pyr[L], pb, (pu + 0.5) * s - 0.5, (pv + 0.5) * s - 0.5, max_iter, 0.03**2)
        x = (x + 0.5) * 2.0**L - 0.5
        y = (y + 0.5) * 2.0**L - 0.5
        uv[i, 0] = x
        uv[i, 1] = y
        ok[i] = conv and np.sqrt((x - pu) ** 2 + (y - pv) ** 2) < max_shift and in_image(x, y, w0, h0, border)
    return uv, lev, ok
