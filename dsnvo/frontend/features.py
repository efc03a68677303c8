"""FAST corners with grid bucketing (Forster et al. 2014, sec. V: one corner
per cell of the grid, the strongest FAST response, in cells that hold no
tracked feature yet)."""

from __future__ import annotations

import cv2
import numpy as np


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
    uv = np.array([k.pt for k in kps], dtype=np.float64)
    score = np.array([k.response for k in kps], dtype=np.float64)
    keep = (uv[:, 0] >= border) & (uv[:, 1] >= border) & (uv[:, 0] < w - border) & (uv[:, 1] < h - border)
    uv, score = uv[keep], score[keep]
    cells = cell_index(uv, w, h, cell)
    if occupied is not None and len(occupied):
        occ = np.unique(cell_index(np.asarray(occupied, float), w, h, cell))
        free = ~np.isin(cells, occ)
        uv, score, cells = uv[free], score[free], cells[free]
    # strongest corner per cell: sort by (cell, -score), keep the first of each cell
    order = np.lexsort((-score, cells))
    cells_sorted = cells[order]
    first = np.ones(len(order), bool)
    first[1:] = cells_sorted[1:] != cells_sorted[:-1]
    sel = order[first]
    sel = sel[np.argsort(-score[sel], kind="stable")]
    if max_features is not None:
        sel = sel[:max_features]
    return uv[sel], score[sel]
