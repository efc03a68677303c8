"""Sparse depth for the depth-completion input (paper section "Depth Completion Pipeline").

* :func:`sample_sparse` - categorical (multinomial, n = 1, k = 2) sampling of the
  ground truth (paper Eq. ``prob1``): each valid pixel is kept independently with
  ``phi_1 = d / d*`` (``d`` desired samples, ``d*`` valid pixels), so on average
  ``d`` points survive (Ma & Karaman 2018).
* :func:`densify_closing` - densification of sparse LiDAR ground truth by
  morphological closing (3x3 kernel, ``iterations`` configurable), the paper's
  "KITTI Morphological" set (Table tab:densification, k = 3, it = 2).
"""

from __future__ import annotations

import numpy as np


def sample_sparse(depth: np.ndarray, d: int, rng: np.random.Generator) -> np.ndarray:
    """Sparse copy of ``depth`` (H, W) metres keeping each valid pixel with probability ``d / d*``.

    Invalid pixels (<= 0 or non-finite) are never kept; the result has 0 where no
    sample was drawn. ``d >= d*`` keeps every valid pixel.
    """
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    n_valid = int(valid.sum())
    out = np.zeros_like(depth)
    if n_valid == 0 or d <= 0:
        return out
    phi1 = min(1.0, d / n_valid)
    keep = valid & (rng.random(depth.shape) < phi1)
    out[keep] = depth[keep]
    return out


def densify_closing(depth: np.ndarray, kernel: int = 3, iterations: int = 2) -> np.ndarray:
    """Morphological closing (dilation then erosion, square ``kernel``) of depth (H, W) metres.

    Invalid pixels are 0 going in; pixels the closing cannot fill stay 0. Valid
    input pixels keep their original value (closing only fills holes).
    """
    import cv2

    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    k = np.ones((kernel, kernel), np.uint8)
    closed = cv2.morphologyEx(d, cv2.MORPH_CLOSE, k, iterations=int(iterations))
    return np.where(d > 0, d, closed).astype(np.float32)
