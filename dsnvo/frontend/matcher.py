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
from dsnvo.core.lie import inverse_matrix

from .kernels.patches import affine_warp_batch, align_features_kernel, clip_batch, epipolar_match_kernel

PATCH_HALF = 5.0  # half patch (px at level 0) used to estimate the affine warp (SVO: halfpatch_size + 1)


def _f64(x) -> np.ndarray:
    """A C-contiguous float64 array (the kernels' argument types)."""
    return np.ascontiguousarray(x, dtype=np.float64)


def _pyr(ref) -> tuple:
    """A reference image's pyramid as the kernels take it: a tuple of levels (a bare image: level 0 only)."""
    return tuple(ref) if isinstance(ref, (list, tuple)) else (ref,)


def _levels(level, n: int) -> np.ndarray:
    """(n,) int64 reference feature levels (None: all 0)."""
    return np.zeros(n, np.int64) if level is None else np.ascontiguousarray(level, dtype=np.int64).reshape(n)


def affine_warp(camera: PinholeCamera, T_cur_ref: np.ndarray, ref_uv: np.ndarray, p_ref: np.ndarray) -> np.ndarray:
    """(N, 2, 2) ``A_cur_ref`` mapping level-0 pixel offsets in the reference to the current view.

    The warp is centred on the reference *observation*: the point is taken at
    its range ``|p_ref|`` along the bearing of ``ref_uv`` (SVO
    ``getWarpMatrixAffine`` with ``f_ref * depth_ref``), so a point that
    structure refinement or BA moved off its observation ray does not skew the
    warp; the patch is fronto-parallel at that point's z-depth. (The matchers
    below compute it per point inside their kernels, :func:`.kernels.patches.affine_warp_one`.)
    """
    c = camera
    return affine_warp_batch(c.fx, c.fy, c.cx, c.cy, _f64(T_cur_ref), _f64(ref_uv), _f64(p_ref), PATCH_HALF)


def align_features(
    cur_pyr: list[np.ndarray],
    camera: PinholeCamera,
    T_cur_w: np.ndarray,
    ref_images: list,
    ref_T_w_c: list[np.ndarray],
    ref_index: np.ndarray,
    ref_uv: np.ndarray,
    points_w: np.ndarray,
    patch_size: int,
    max_iter: int,
    max_level: int,
    max_shift: float,
    ref_level: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine the projections of map points in the current image.

    Each point's patch in its reference keyframe is warped by :func:`affine_warp` for the
    pyramid level where it has about its reference size (SVO ``getBestSearchLevel``) and
    aligned there (2-D inverse compositional, with an intensity offset), starting at the
    projection by ``T_cur_w``; ok where it converged within ``max_shift`` px of that
    projection and inside the image (a half-patch border).

    ref_images / ref_T_w_c : pyramids (lists of levels, level 0 first; a bare image is level 0
        only) and poses of the reference keyframes.
    ref_index : (N,) which reference each point is aligned against.
    ref_uv : (N, 2) the point's level-0 pixel in its reference keyframe.
    points_w : (N, 3) world points.
    ref_level : (N,) the level of the point's feature in its reference keyframe, whose pyramid
        level the patch is sampled from (SVO); None: level 0.
    Returns (uv (N, 2) level 0, level (N,) search level, ok (N,) bool).
    """
    n = len(ref_index)
    uv = np.full((n, 2), np.nan)
    lev = np.zeros(n, np.int64)
    ok = np.zeros(n, bool)
    pyr = tuple(cur_pyr)
    c = camera
    T_cur_w = _f64(T_cur_w)
    ref_level = _levels(ref_level, n)
    for r in np.unique(ref_index):
        m = np.flatnonzero(ref_index == r)
        T_w_r = _f64(ref_T_w_c[r])
        uv[m], lev[m], ok[m] = align_features_kernel(
            pyr, _pyr(ref_images[r]), ref_level[m], T_cur_w, inverse_matrix(T_w_r), T_cur_w @ T_w_r, _f64(ref_uv[m]),
            _f64(points_w[m]), c.fx, c.fy, c.cx, c.cy, patch_size, max_iter, max_level, max_shift, PATCH_HALF)
    return uv, lev, ok


def clip_segments(a: np.ndarray, b: np.ndarray, x0: float, y0: float, x1: float, y1: float):
    """Clip segments a->b (N, 2) to the box [x0, x1] x [y0, y1] (Liang-Barsky).

    Returns (a', b', ok (N,) bool: some part of the segment is inside)."""
    return clip_batch(_f64(a), _f64(b), float(x0), float(y0), float(x1), float(y1))


def epipolar_match(
    cur_pyr: list[np.ndarray],
    camera: PinholeCamera,
    T_cur_ref: np.ndarray,
    ref_image,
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
    ref_level: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match seeds of one reference keyframe along their epipolar segments.

    The segment between the projections of a seed's nearest and farthest hypotheses is
    clipped to the image (a ``patch_size`` border) and searched at the pyramid level of the
    mean's affine warp (:func:`affine_warp`) with a ZMSSD score every ``step`` px, the best
    position refined to sub-pixel (segments shorter than 2 px: the refinement only, at their
    middle). A segment longer than ``max_epi_length`` px at its level is not searched.

    ref_image : the reference keyframe's pyramid (a list of levels; a bare image: level 0 only).
    ref_level : (N,) the seeds' feature levels, whose pyramid level the patch is sampled from
        (None: 0).
    f_ref : (N, 3) unit bearings of the seeds in the reference camera.
    r_mu, r_near, r_far : (N,) ranges (distance along the bearing) of the
        seed's mean, nearest and farthest depth hypotheses.
    Returns (uv (N, 2) level-0 match, found (N,) bool, searched (N,) bool);
    ``searched`` is False when the segment left the image or was too long, so
    no measurement (not even a failed one) was made. (The depth filter runs the
    same per seed inside :func:`.kernels.seeds.update_seed_group`.)
    """
    c = camera
    return epipolar_match_kernel(tuple(cur_pyr), _pyr(ref_image), _levels(ref_level, len(ref_uv)), _f64(T_cur_ref),
                                 _f64(ref_uv), _f64(f_ref), _f64(r_mu), _f64(r_near), _f64(r_far), c.fx, c.fy, c.cx, c.cy, patch_size, max_level, step,
                                 zmssd_thresh, max_epi_length, ratio, PATCH_HALF)
