"""Image pyramid by 2x2 box half-sampling (as rpg_vikit ``halfSample``).

Level ``L`` has size ``(w // 2, h // 2)`` applied ``L`` times (an odd last
row / column is dropped) and
pixel ``u_L = (u_0 + 0.5) / 2**L - 0.5``, which is exactly the geometry of
:meth:`dsnvo.core.camera.PinholeCamera.pyramid_level`.
"""

from __future__ import annotations

import numpy as np

from dsnvo.core.errors import DataError

from .kernels.image import half_sample  # (H, W) float32 -> the 2x2 box mean, (H // 2, W // 2)


def build_pyramid(image: np.ndarray, n_levels: int) -> list[np.ndarray]:
    """Grey image (H, W) uint8/float -> list of ``n_levels`` float32 images, level 0 first."""
    img = np.asarray(image)
    if img.ndim != 2:
        raise DataError(f"frontend: expected a grey (H, W) image, got shape {img.shape}")
    pyr = [np.ascontiguousarray(img, dtype=np.float32)]
    for _ in range(1, n_levels):
        pyr.append(half_sample(pyr[-1]))
    return pyr


def to_level(uv: np.ndarray, level: int) -> np.ndarray:
    """Level-0 pixels (..., 2) -> pixels of pyramid level ``level``.

    Non-finite inputs (projections of points at or behind the camera) stay
    non-finite without a floating-point warning; callers mask them.
    """
    s = 2.0**-level
    with np.errstate(invalid="ignore", over="ignore"):
        return (np.asarray(uv, dtype=float) + 0.5) * s - 0.5


def from_level(uv: np.ndarray, level: int) -> np.ndarray:
    """Pixels of pyramid level ``level`` (..., 2) -> level-0 pixels (non-finite stays non-finite)."""
    s = 2.0**level
    with np.errstate(invalid="ignore", over="ignore"):
        return (np.asarray(uv, dtype=float) + 0.5) * s - 0.5
