"""Stereo depth computed only at the pixels the front end asks for (``stereo``, ``stereo,corners=1``).

The semi-direct front end reads a keyframe's depth at its corners only (seeds,
map points from depth, the scale checks of new maps). Dense SGBM with its
left-right check costs ~180 ms per 1241x376 pair on one core; matching only the
~300-600 asked-for pixels along their rectified rows costs a few milliseconds,
as ORB-SLAM2's stereo matching of its keypoints does.

Per asked pixel (u, v) of the left image:

* the (2h+1)^2 left patch is compared with every right patch on row v at
  disparities ``min_disparity_px .. num_disparities`` by zero-mean normalised
  cross-correlation (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``);
* the best score must reach ``min_ncc`` and beat every score more than 2 px away
  by ``uniqueness`` (repeated texture, e.g. fences, is rejected);
* left-right check: the right patch at the match, searched back along the left
  row, must land within ``max_lr_diff`` px of u;
* the disparity is refined to sub-pixel by a parabola through the three scores
  around the peak;
* ``depth = fx b / d``, ``sigma = depth^2 / (fx b) * sigma_disp + sigma_rel * depth``: the dense
  provider's disparity noise plus an error proportional to the depth. Against the LiDAR of
  KITTI raw drive 0009 the matches err more than the disparity term alone says, most at short
  range (slanted road patches, corners on depth edges): their median |error| / sigma is
  1.72 / 1.27 / 0.91 / 0.93 in the 0-10 / 10-20 / 20-40 / 40-80 m bins with ``sigma_rel = 0``,
  against 0.67 for a calibrated sigma, and 0.55 / 0.59 / 0.59 / 0.72 with the default 0.02
  (docs/design.md, "Stereo depth at range"). Rejected pixels are NaN (invalid).

The returned :class:`CornerStereoDepth` answers :meth:`~CornerStereoDepth.sample`
this way and computes the dense SGBM map (the :class:`~.stereo.StereoProvider`)
only if something reads ``depth`` / ``sigma`` as images (a recording, the
camera-height adapter, a depth sample radius > 0).
"""

from __future__ import annotations

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.types import DepthMap, Frame

from .stereo import stereo_pair


def match_rows(left: np.ndarray, right: np.ndarray, uv: np.ndarray, half: int = 5, num_disparities: int = 128,
               min_disparity: float = 3.0, min_ncc: float = 0.8, uniqueness: float = 0.02,
               max_lr_diff: float = 1.0) -> np.ndarray:
    """Disparity (N,) in pixels at left pixels ``uv`` (N, 2) of a rectified pair, NaN where rejected.

    Parameters
    ----------
    left, right : (H, W) uint8 or float32 rectified grey images.
    uv : (N, 2) pixels of the left image (rounded to the nearest pixel).
    half : patch half size (the patch is 2 half + 1 pixels square).
    num_disparities : largest disparity searched, pixels.
    min_disparity : smallest disparity kept, pixels.
    min_ncc : smallest accepted NCC of the best match.
    uniqueness : the best NCC must exceed every NCC more than 2 px away by this.
    max_lr_diff : largest disagreement of the right-to-left match, pixels.
    """
    import cv2

    L = np.ascontiguousarray(left, dtype=np.float32)
    R = np.ascontiguousarray(right, dtype=np.float32)
    h, w = L.shape
    out = np.full(len(uv), np.nan)
    if len(uv) == 0:
        return out
    ui = np.rint(np.asarray(uv, float)).astype(int)
    n = half
    for k, (u, v) in enumerate(ui):
        if v < n or v >= h - n or u < n or u >= w - n:
            continue
        tmpl = L[v - n : v + n + 1, u - n : u + n + 1]
        x0 = max(n, u - num_disparities)  # leftmost right-image patch centre searched
        if u - x0 < min_disparity:
            continue
        strip = R[v - n : v + n + 1, x0 - n : u + n + 1]
        s = cv2.matchTemplate(strip, tmpl, cv2.TM_CCOEFF_NORMED)[0]  # centre x0 + j, disparity u - x0 - j
        j = int(np.argmax(s))
        best = float(s[j])
        if not np.isfinite(best) or best < min_ncc:
            continue
        far = np.abs(np.arange(len(s)) - j) > 2
        if far.any() and best - float(np.max(s[far])) < uniqueness:
            continue
        d = float(u - x0 - j)
        if 0 < j < len(s) - 1:  # parabola through the peak and its neighbours (disparity grows as j falls)
            a, b, c = float(s[j - 1]), best, float(s[j + 1])
            den = a - 2.0 * b + c
            if den < 0:
                d -= 0.5 * (a - c) / den
        if d < min_disparity:
            continue
        # left-right check: the right patch at the match, searched back along the left row
        xr = u - int(round(d))
        if xr < n:
            continue
        tr = R[v - n : v + n + 1, xr - n : xr + n + 1]
        x1 = min(w - 1 - n, xr + num_disparities)
        strip_l = L[v - n : v + n + 1, xr - n : x1 + n + 1]
        sl = cv2.matchTemplate(strip_l, tr, cv2.TM_CCOEFF_NORMED)[0]  # centre xr + j
        if abs(xr + int(np.argmax(sl)) - u) > max_lr_diff:
            continue
        out[k] = d
    return out


class CornerStereoDepth:
    """A frame's stereo depth, matched at the pixels asked for (duck-types :class:`DepthMap`).

    Parameters
    ----------
    left, right : the rectified grey pair.
    fb : ``fx * baseline`` (pixel metres).
    sigma_disp : disparity noise (px) of ``sigma``.
    dense : zero-argument callable giving the dense :class:`DepthMap` (computed on first use).
    sigma_rel : relative depth error added to ``sigma`` (``sigma_rel * depth``).
    match : keyword arguments of :func:`match_rows`.
    """

    def __init__(self, left, right, fb: float, sigma_disp: float, dense, sigma_rel: float = 0.0, **match):
        self._l, self._r, self.fb, self.sigma_disp = left, right, float(fb), float(sigma_disp)
        self.sigma_rel = float(sigma_rel)
        self._dense_fn, self._dense = dense, None
        self._match = match
        self._disp: dict[tuple[int, int], float] = {}  # (u, v) -> disparity (NaN: rejected), matched once

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the frame."""
        return self._l.shape[:2]

    def sample(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth (N,) and sigma (N,) in metres at pixels ``uv`` (N, 2); NaN where no confident match.
        A pixel is matched once (the nearest pixel, as :func:`match_rows`); later calls reuse it."""
        keys = [(int(u), int(v)) for u, v in np.rint(np.asarray(uv, float).reshape(-1, 2)).astype(int)]
        new = sorted({k for k in keys if k not in self._disp})
        if new:
            self._disp.update(zip(new, match_rows(self._l, self._r, np.array(new, float), **self._match)))
        disp = np.array([self._disp[k] for k in keys], float)
        z = self.fb / disp
        return z, z**2 / self.fb * self.sigma_disp + self.sigma_rel * z

    def _dense_map(self) -> DepthMap:
        if self._dense is None:
            self._dense = self._dense_fn()
        return self._dense

    @property
    def depth(self) -> np.ndarray:
        """Dense depth image (SGBM, computed on first access)."""
        return self._dense_map().depth

    @property
    def sigma(self) -> np.ndarray | None:
        """Dense sigma image (SGBM, computed on first access)."""
        return self._dense_map().sigma

    def valid(self) -> np.ndarray:
        """Mask of the dense map's valid pixels (computes it)."""
        return self._dense_map().valid()


class CornerStereoProvider:
    """``stereo`` (``corners=1``, the default): stereo depth matched at the asked-for pixels only
    (module docstring); ``stereo,corners=0`` is the dense :class:`~.stereo.StereoProvider`.

    Parameters
    ----------
    dense : the :class:`~.stereo.StereoProvider` used where a dense map is read (its ``sigma_disp``
        is the matches' disparity noise too).
    half, num_disparities, min_ncc, uniqueness, max_lr_diff : see :func:`match_rows`.
    sigma_rel : the matches' relative depth error, added to the disparity term of ``sigma``
        (module docstring; ``stereo,sigma_rel=R``).
    """

    name = "stereo"
    metric = True
    has_sigma = True
    sparse = True  # its maps answer sample(); check_depth_units would force the dense map

    def __init__(self, dense, half: int = 5, num_disparities: int = 128, min_ncc: float = 0.8, uniqueness: float = 0.02,
                 max_lr_diff: float = 1.0, sigma_rel: float = 0.02):
        if not 0.0 <= sigma_rel < 1.0:
            raise ConfigError(f"stereo sigma_rel must be in [0, 1), got {sigma_rel}")
        self.dense = dense
        self.sigma_rel = float(sigma_rel)
        self.match = dict(half=int(half), num_disparities=int(num_disparities), min_disparity=dense.min_disparity_px,
                          min_ncc=float(min_ncc), uniqueness=float(uniqueness), max_lr_diff=float(max_lr_diff))
        self.notes = [f"stereo matched at the front end's corners only (NCC {2 * half + 1}x{2 * half + 1} patches along the "
                      f"rectified rows, >= {min_ncc:g}, left-right check; sigma = z^2 / (fx b) * {dense.sigma_disp:g} px "
                      f"+ {sigma_rel:g} z); dense SGBM where a map is read: " + dense.notes[0]]

    def predict(self, frame: Frame, camera: PinholeCamera) -> CornerStereoDepth:
        """The frame's :class:`CornerStereoDepth` (no matching happens until it is sampled)."""
        left, right = stereo_pair(frame, camera)
        return CornerStereoDepth(left, right, camera.fx * camera.baseline, self.dense.sigma_disp,
                                 lambda: self.dense.predict(frame, camera), self.sigma_rel, **self.match)
