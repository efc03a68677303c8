"""FAST corners with grid bucketing (Forster et al. 2014, sec. V: one corner
per cell of the grid, the strongest FAST response, in cells that hold no
tracked feature yet)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dsnvo.core.errors import ConfigError

#: ``corner_score`` values.
CORNER_SCORES = ("shi_tomasi", "fast")
#: ``grid_size = 0``: the grid is at most 30 px and covers the image with at least this many cells (6x the
#: GOOD threshold ``quality_min_good`` = 50; KITTI's 1241x376 at 30 px has 492), at least 20 px.
AUTO_GRID_CELLS = 300


def auto_grid_size(width: int, height: int) -> int:
    """The ``grid_size = 0`` cell side for a ``width`` x ``height`` image:
    ``floor(sqrt(W H / AUTO_GRID_CELLS))`` clamped to 20-30 px (30 px on KITTI, 20 px at 640x192).

    At the presets' 640x192 a 30 px grid holds 126 cells and the 50 inliers of a GOOD frame are
    most of them: 54 % of the frames of the 4,000-frame synthetic drive were WEAK with ``gt``
    depth, 4 % at 20 px (``benchmarks/long_drive.py``).
    """
    return int(min(30, max(20, np.floor(np.sqrt(width * height / AUTO_GRID_CELLS)))))


def grid_size_for(options: "FeatureOptions", width: int, height: int) -> int:
    """``options.grid_size``, or :func:`auto_grid_size` of the image when it is 0."""
    return options.grid_size or auto_grid_size(width, height)


@dataclass
class FeatureOptions:
    """Feature grid, patches and corner detection (Forster et al. 2014, sec. IV-B and V).

    grid_size : cell side in px; one feature per cell is matched (reprojection)
        and detected (new seeds, map points). 0 (default): from the image size
        (:func:`auto_grid_size`): 30 px (SVO / CNN-SVO's KITTI grid) where that
        leaves at least ``AUTO_GRID_CELLS`` cells, else finer, down to 20 px.
    feature_patch_size : side of the patch of 2-D feature alignment (SVO: 8);
        also the image border kept free of new features.
    fast_threshold : FAST-9 intensity threshold (grey levels).
    corner_score : how new features are chosen per grid cell: "fast" (default:
        the strongest FAST response on level 0) or "shi_tomasi" (SVO: FAST
        corners on the ``corner_n_levels`` finest pyramid levels, the best
        Shi-Tomasi score per cell, kept above ``corner_min_score``; rejects
        edge-like corners along which 2-D alignment slides; used by ``--preset
        paper``). Not the default because it measured worse here (docs/design.md:
        KITTI 06 stereo 0.025 -> 0.058 m, 07 none 0.170 -> 0.329 m).
    corner_n_levels : pyramid levels searched for corners ("shi_tomasi").
    corner_min_score : Shi-Tomasi threshold (SVO ``triang_min_corner_score``: 20;
        CNN-SVO's vo_kitti.yaml: 30), grey levels squared scale of SVO.
    ref_patch_level : which level of the reference keyframe's pyramid a reference patch (feature
        alignment, epipolar search) is sampled from: "feature" (SVO and CNN-SVO: the level of the
        point's feature there, the corner's detection level or the level it was matched at; the
        search level grows with it) or "zero" (level 0, the patch warp taking the scale).
    """

    grid_size: int = 0
    feature_patch_size: int = 8
    fast_threshold: int = 15
    corner_score: str = "fast"
    corner_n_levels: int = 3
    corner_min_score: float = 20.0
    ref_patch_level: str = "zero"

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.feature_patch_size < 4 or self.feature_patch_size % 2:
            raise ConfigError("frontend.feature_patch_size must be even and >= 4")
        if self.corner_score not in CORNER_SCORES:
            raise ConfigError(f"frontend.corner_score must be 'shi_tomasi' or 'fast', got {self.corner_score!r}")
        if self.grid_size < 0:
            raise ConfigError("frontend.grid_size must be >= 1 (or 0: from the image size)")
        if self.corner_n_levels < 1:
            raise ConfigError("frontend.corner_n_levels must be in [1, n_pyr_levels]")
        if self.ref_patch_level not in ("feature", "zero"):
            raise ConfigError(f"frontend.ref_patch_level must be 'feature' or 'zero', got {self.ref_patch_level!r}")


def grid_shape(width: int, height: int, cell: int) -> tuple[int, int]:
    """(rows, cols) of a grid of ``cell``-px cells covering the image."""
    return (int(np.ceil(height / cell)), int(np.ceil(width / cell)))


def cell_index(uv: np.ndarray, width: int, height: int, cell: int) -> np.ndarray:
    """(N,) flat cell index of level-0 pixels (N, 2)."""
    rows, cols = grid_shape(width, height, cell)
    c = np.clip((uv[:, 0] // cell).astype(np.int64), 0, cols - 1)
    r = np.clip((uv[:, 1] // cell).astype(np.int64), 0, rows - 1)
    return r * cols + c


def detect_features(
    image: np.ndarray,
    cell: int,
    threshold: int,
    occupied: np.ndarray | None = None,
    border: int = 8,
    max_features: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Bucketed FAST-9 corners of a grey uint8/float (H, W) image.

    occupied : (N, 2) level-0 pixels of existing features; their cells get no new corner.
    border : corners closer than this (px) to the image edge are ignored.
    Returns (uv (M, 2) float64 level 0, score (M,) float64), strongest first.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    h, w = img.shape
    det = cv2.FastFeatureDetector_create(threshold=int(threshold), nonmaxSuppression=True)
    kps = det.detect(img, None)
    if not kps:
        return np.zeros((0, 2)), np.zeros(0)
    uv = cv2.KeyPoint_convert(kps).astype(np.float64).reshape(-1, 2)  # = [k.pt for k in kps], in C++
    score = np.array([k.response for k in kps], dtype=np.float64)
    keep = (uv[:, 0] >= border) & (uv[:, 1] >= border) & (uv[:, 0] < w - border) & (uv[:, 1] < h - border)
    uv, score = uv[keep], score[keep]
    uv, score = best_per_free_cell(uv, score, w, h, cell, occupied)
    if max_features is not None:
        uv, score = uv[:max_features], score[:max_features]
    return uv, score


def best_per_free_cell(uv: np.ndarray, score: np.ndarray, width: int, height: int, cell: int,
                       occupied: np.ndarray | None = None, min_score: float | None = None, extra=None):
    """Grid bucketing: the best-scoring candidate of every ``cell``-px cell that holds no
    ``occupied`` feature (and, with ``min_score``, only if its score exceeds it), strongest first.
    Returns (uv, score), and with ``extra`` (an (N,) array per candidate) its selected entries third."""
    cells = cell_index(uv, width, height, cell)
    if occupied is not None and len(occupied):
        occ = np.unique(cell_index(np.asarray(occupied, float), width, height, cell))
        free = ~np.isin(cells, occ)
        uv, score, cells = uv[free], score[free], cells[free]
        extra = None if extra is None else extra[free]
    # strongest corner per cell: sort by (cell, -score), keep the first of each cell
    order = np.lexsort((-score, cells))
    cells_sorted = cells[order]
    first = np.ones(len(order), bool)
    first[1:] = cells_sorted[1:] != cells_sorted[:-1]
    sel = order[first]
    if min_score is not None:
        sel = sel[score[sel] > min_score]
    sel = sel[np.argsort(-score[sel], kind="stable")]
    return (uv[sel], score[sel]) if extra is None else (uv[sel], score[sel], extra[sel])


def shi_tomasi_map(image: np.ndarray, half: int = 4) -> np.ndarray:
    """(H, W) float32 Shi-Tomasi score of every pixel: the smaller eigenvalue of the gradient
    structure tensor over the ``2 half`` x ``2 half`` box starting ``half`` px up-left of the pixel,
    with central-difference gradients, normalised by twice the box area (the scale of SVO's
    ``shiTomasiScore``: thresholds 20-30 on 8-bit images). Zero within ``half + 1`` px of the border."""
    img = np.asarray(image, np.float32)
    h, w = img.shape
    dx = np.zeros_like(img)
    dy = np.zeros_like(img)
    dx[:, 1:-1] = img[:, 2:] - img[:, :-2]
    dy[1:-1, :] = img[2:, :] - img[:-2, :]
    k = 2 * half
    box = dict(ksize=(k, k), anchor=(half, half), normalize=False, borderType=cv2.BORDER_CONSTANT)
    norm = 1.0 / (2.0 * k * k)
    a = cv2.boxFilter(dx * dx, -1, **box) * norm
    c = cv2.boxFilter(dy * dy, -1, **box) * norm
    b = cv2.boxFilter(dx * dy, -1, **box) * norm
    score = 0.5 * (a + c - np.sqrt(np.maximum((a - c) ** 2 + 4.0 * b * b, 0.0)))
    m = half + 1
    score[:m, :] = 0.0
    score[-m:, :] = 0.0
    score[:, :m] = 0.0
    score[:, -m:] = 0.0
    return score


def detect_corners(pyr, options: FeatureOptions, occupied: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """New features for a keyframe / map, as configured by ``options`` (a :class:`FeatureOptions`):
    :func:`detect_corners_at_levels` without the levels."""
    uv, score, _ = detect_corners_at_levels(pyr, options, occupied)
    return uv, score


def detect_corners_at_levels(pyr, options: FeatureOptions, occupied: np.ndarray | None = None):
    """New features for a keyframe / map, as configured by ``options`` (a :class:`FeatureOptions`).

    ``corner_score = "shi_tomasi"`` (SVO ``FastDetector``; ``--preset paper``): FAST corners on each of the
    ``corner_n_levels`` finest pyramid levels, scored by their Shi-Tomasi score at their level;
    per grid cell (level-0 ``grid_size`` px, 0: :func:`auto_grid_size`; cells holding an ``occupied`` feature excluded) the
    best-scoring corner is kept if its score exceeds ``corner_min_score``, so edge-like corners
    (small second eigenvalue: lane markings, façade edges) are rejected. ``"fast"`` (default): the
    strongest FAST-9 response per cell on level 0 (:func:`detect_features`).
    ``pyr`` is a pyramid (list, level 0 first) or a level-0 image.
    Returns (uv (M, 2) level-0 pixels, score (M,), level (M,) int64: the pyramid level each corner
    was found at), strongest first.
    """
    o = options
    if not isinstance(pyr, (list, tuple)):
        pyr = [np.asarray(pyr, np.float32)]
    h, w = np.asarray(pyr[0]).shape
    grid = grid_size_for(o, w, h)
    if o.corner_score == "fast":
        uv, score = detect_features(pyr[0], grid, o.fast_threshold, occupied=occupied, border=o.feature_patch_size)
        return uv, score, np.zeros(len(uv), np.int64)
    if len(pyr) < o.corner_n_levels:
        from .pyramid import build_pyramid

        pyr = build_pyramid(pyr[0], o.corner_n_levels)
    border = o.feature_patch_size
    uv_all, sc_all, lev_all = [], [], []
    for L in range(o.corner_n_levels):
        img = np.asarray(pyr[L])
        img8 = img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)
        det = cv2.FastFeatureDetector_create(threshold=int(o.fast_threshold), nonmaxSuppression=True)
        kps = det.detect(img8, None)
        if not kps:
            continue
        xy = np.rint(np.array([k.pt for k in kps], dtype=np.float64)).astype(np.int64)
        st = shi_tomasi_map(img)
        score = st[xy[:, 1], xy[:, 0]].astype(np.float64)
        uv = xy.astype(np.float64) * (2**L)
        keep = (uv[:, 0] >= border) & (uv[:, 1] >= border) & (uv[:, 0] < w - border) & (uv[:, 1] < h - border)
        uv_all.append(uv[keep])
        sc_all.append(score[keep])
        lev_all.append(np.full(int(keep.sum()), L, np.int64))
    if not uv_all:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64)
    return best_per_free_cell(np.concatenate(uv_all), np.concatenate(sc_all), w, h, grid, occupied,
                              min_score=o.corner_min_score, extra=np.concatenate(lev_all))
