"""Feature alignment and epipolar search (Forster et al. 2014, sec. IV-B and V).

* :func:`affine_warp` — the 2x2 affine warp between a reference and the
  current view of a patch around a point of known depth (SVO
  ``getWarpMatrixAffine``), and the pyramid level whose scale best matches it.
* :func:`align_features` — 2-D inverse-compositional alignment of 8x8 patches
  warped from the reference keyframe (eq. 8 of the paper, "feature alignment").
* :func:`epipolar_match` — search along the epipolar segment covered by a
  depth seed's uncertainty, ZMSSD score, sub-pixel refinement.
"""

from __future__ import annotations

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.lie import inverse_matrix, transform_points

from ._kernels import align2d_batch, epipolar_search, warp_patches
from .pyramid import from_level, to_level

_HALF = 5.0  # half patch (px at level 0) used to estimate the affine warp (SVO: halfpatch_size + 1)


def affine_warp(camera: PinholeCamera, T_cur_ref: np.ndarray, ref_uv: np.ndarray, p_ref: np.ndarray) -> np.ndarray:
    """(N, 2, 2) ``A_cur_ref`` mapping level-0 pixel offsets in the reference to the current view.

    The warp is centred on the reference *observation*: the point is taken at
    its range ``|p_ref|`` along the bearing of ``ref_uv`` (SVO
    ``getWarpMatrixAffine`` with ``f_ref * depth_ref``), so a point that
    structure refinement or BA moved off its observation ray does not skew the
    warp; the patch is fronto-parallel at that point's z-depth.
    """
    f = camera.bearing(ref_uv)
    f = f / np.linalg.norm(f, axis=1, keepdims=True)
    p0 = f * np.linalg.norm(p_ref, axis=1)[:, None]
    z = p0[:, 2]
    pu = camera.backproject(ref_uv + np.array([_HALF, 0.0]), z)
    pv = camera.backproject(ref_uv + np.array([0.0, _HALF]), z)
    c0 = camera.project(transform_points(T_cur_ref, p0))
    cu = camera.project(transform_points(T_cur_ref, pu))
    cv = camera.project(transform_points(T_cur_ref, pv))
    A = np.empty((len(z), 2, 2))
    A[:, :, 0] = (cu - c0) / _HALF
    A[:, :, 1] = (cv - c0) / _HALF
    return A


def search_level(A: np.ndarray, max_level: int) -> np.ndarray:
    """(N,) pyramid level where the warped patch has about its reference size (SVO ``getBestSearchLevel``)."""
    D = np.abs(np.linalg.det(A))
    level = np.zeros(len(A), np.int64)
    for _ in range(max_level):
        up = D > 3.0
        level[up] += 1
        D = np.where(up, D * 0.25, D)
    return level


def _kernel_A(A_cur_ref: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Maps pixel offsets at the current search level to level-0 offsets in the reference."""
    Ainv = np.linalg.inv(A_cur_ref)
    return Ainv * (2.0 ** level)[:, None, None]


def align_features(
    cur_pyr: list[np.ndarray],
    camera: PinholeCamera,
    T_cur_w: np.ndarray,
    ref_images: list[np.ndarray],
    ref_T_w_c: list[np.ndarray],
    ref_index: np.ndarray,
    ref_uv: np.ndarray,
    points_w: np.ndarray,
    patch_size: int,
    max_iter: int,
    max_level: int,
    max_shift: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine the projections of map points in the current image.

    ref_images / ref_T_w_c : level-0 images and poses of the reference keyframes.
    ref_index : (N,) which reference each point is aligned against.
    ref_uv : (N, 2) the point's level-0 pixel in its reference keyframe.
    points_w : (N, 3) world points.
    Returns (uv (N, 2) level 0, level (N,) search level, ok (N,) bool).
    """
    n = len(ref_index)
    uv = np.full((n, 2), np.nan)
    lev = np.zeros(n, np.int64)
    ok = np.zeros(n, bool)
    if n == 0:
        return uv, lev, ok
    pc = transform_points(T_cur_w, points_w)
    front = pc[:, 2] > 1e-3
    pred = np.where(front[:, None], camera.project(np.where(front[:, None], pc, 1.0)), np.nan)
    patches = np.zeros((n, patch_size + 2, patch_size + 2), np.float32)
    pok = np.zeros(n, bool)
    for r in np.unique(ref_index):
        m = np.flatnonzero((ref_index == r) & front)
        if len(m) == 0:
            continue
        T_r_w = inverse_matrix(ref_T_w_c[r])
        T_c_r = T_cur_w @ ref_T_w_c[r]
        p_ref = transform_points(T_r_w, points_w[m])
        good = p_ref[:, 2] > 1e-6
        m, p_ref = m[good], p_ref[good]
        A = affine_warp(camera, T_c_r, ref_uv[m], p_ref)
        det_ok = np.abs(np.linalg.det(A)) > 1e-3
        m, A = m[det_ok], A[det_ok]
        lev[m] = search_level(A, max_level)
        pt, okk = warp_patches(ref_images[r], ref_uv[m].astype(np.float64), _kernel_A(A, lev[m]), patch_size + 2)
        patches[m] = pt
        pok[m] = okk
    pok &= np.isfinite(pred).all(axis=1)
    for L in np.unique(lev[pok]):
        m = np.flatnonzero(pok & (lev == L))
        xy0 = to_level(pred[m], int(L))
        res, conv = align2d_batch(cur_pyr[int(L)], patches[m], xy0, max_iter, 0.03**2)
        uv[m] = from_level(res, int(L))
        ok[m] = conv
    ok &= np.linalg.norm(np.nan_to_num(uv - pred, nan=1e9), axis=1) < max_shift
    ok &= camera.in_image(np.nan_to_num(uv, nan=-1.0), border=patch_size * 0.5 + 1)
    return uv, lev, ok


def clip_segments(a: np.ndarray, b: np.ndarray, x0: float, y0: float, x1: float, y1: float):
    """Clip segments a->b (N, 2) to the box [x0, x1] x [y0, y1] (Liang-Barsky).

    Returns (a', b', ok (N,) bool: some part of the segment is inside)."""
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    ok = np.ones(len(a), bool)
    for p, q in ((-d[:, 0], a[:, 0] - x0), (d[:, 0], x1 - a[:, 0]), (-d[:, 1], a[:, 1] - y0), (d[:, 1], y1 - a[:, 1])):
        par = np.abs(p) < 1e-12
        ok &= ~(par & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(par, 0.0, q / np.where(par, 1.0, p))
        neg = (p < 0) & ~par
        pos = (p > 0) & ~par
        t0 = np.where(neg, np.maximum(t0, r), t0)
        t1 = np.where(pos, np.minimum(t1, r), t1)
    ok &= t0 <= t1
    return a + t0[:, None] * d, a + t1[:, None] * d, ok


def epipolar_match(
    cur_pyr: list[np.ndarray],
    camera: PinholeCamera,
    T_cur_ref: np.ndarray,
    ref_image: np.ndarray,
    ref_uv: np.ndarray,
    f_ref: np.ndarray,
    r_mu: np.ndarray,
    r_near: np.ndarray,
    r_far: np.ndarray,
    patch_size: int,
    max_level: int,
    step: float,
    zmssd_thresh: float,
    max_epi_length: float,
    ratio: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match seeds of one reference keyframe along their epipolar segments.

    f_ref : (N, 3) unit bearings of the seeds in the reference camera.
    r_mu, r_near, r_far : (N,) ranges (distance along the bearing) of the
        seed's mean, nearest and farthest depth hypotheses.
    Returns (uv (N, 2) level-0 match, found (N,) bool, searched (N,) bool);
    ``searched`` is False when the segment left the image or was too long, so
    no measurement (not even a failed one) was made.
    """
    n = len(ref_uv)
    uv = np.full((n, 2), np.nan)
    found = np.zeros(n, bool)
    searched = np.zeros(n, bool)
    if n == 0:
        return uv, found, searched
    p_mu = f_ref * r_mu[:, None]
    pc_mu = transform_points(T_cur_ref, p_mu)
    pc_a = transform_points(T_cur_ref, f_ref * r_near[:, None])
    pc_b = transform_points(T_cur_ref, f_ref * r_far[:, None])
    front = (pc_mu[:, 2] > 1e-3) & (pc_a[:, 2] > 1e-3) & (pc_b[:, 2] > 1e-3)
    idx = np.flatnonzero(front)
    if len(idx) == 0:
        return uv, found, searched
    c_mu = camera.project(pc_mu[idx])
    pa, pb = camera.project(pc_a[idx]), camera.project(pc_b[idx])
    fin = np.isfinite(pa).all(axis=1) & np.isfinite(pb).all(axis=1) & (np.abs(pa).max(axis=1) < 1e6) & (np.abs(pb).max(axis=1) < 1e6)
    idx, c_mu, pa, pb = idx[fin], c_mu[fin], pa[fin], pb[fin]
    # clip the epipolar segment to the image (the mean may project outside)
    ca, cb, inside = clip_segments(
        pa, pb, patch_size, patch_size, camera.width - 1 - patch_size, camera.height - 1 - patch_size,
    )
    idx, c_mu, ca, cb = idx[inside], c_mu[inside], ca[inside], cb[inside]
    if len(idx) == 0:
        return uv, found, searched
    A = affine_warp(camera, T_cur_ref, ref_uv[idx], p_mu[idx])
    det_ok = np.abs(np.linalg.det(A)) > 1e-3
    idx, A, c_mu, a0, b0 = idx[det_ok], A[det_ok], c_mu[det_ok], ca[det_ok], cb[det_ok]
    lev = search_level(A, max_level)
    patches, pok = warp_patches(ref_image, ref_uv[idx].astype(np.float64), _kernel_A(A, lev), patch_size + 2)
    for L in np.unique(lev):
        m = np.flatnonzero((lev == L) & pok)
        if len(m) == 0:
            continue
        a = to_level(a0[m], int(L))
        b = to_level(b0[m], int(L))
        length = np.linalg.norm(b - a, axis=1)
        short = length < 2.0
        # short segments: align directly at the middle (SVO), no line search
        mid = 0.5 * (a + b)
        a = np.where(short[:, None], mid, a)
        b = np.where(short[:, None], mid, b)
        ok_len = length <= max_epi_length
        mm = m[ok_len]
        res, fnd = epipolar_search(
            cur_pyr[int(L)], patches[mm], a[ok_len], b[ok_len], step, zmssd_thresh, 10, 0.03**2, ratio
        )
        gi = idx[mm]
        searched[gi] = True
        uv[gi] = from_level(res, int(L))
        found[gi] = fnd
    found &= camera.in_image(np.nan_to_num(uv, nan=-1.0), border=patch_size * 0.5 + 1)
    return uv, found, searched
