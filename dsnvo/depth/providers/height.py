"""Metric scale from the camera height above the road (any depth provider).

A network trained on other cameras is often biased in scale as a whole. On a
car the height of the camera above the road is known (KITTI: 1.65 m), and the
road is visible in the lower part of the image, so the depth map itself says
how far the road plane is from the camera. :class:`CameraHeightScale` fits that
plane in every predicted map and rescales the depth so the plane lies at the
configured height:

1. back-project the valid pixels of the lower image (rows below the principal
   point plus ``row_margin`` of the height, up to ``max_range`` m), subsampled;
2. RANSAC a plane through them (OpenCV-free, numpy: 3-point hypotheses, inliers
   within ``inlier_m`` x the median range scale) and refine it by least squares
   on the inliers; the plane must face up: its normal within ``max_tilt_deg``
   of the camera's down axis (+y);
3. confidence test: at least ``min_inliers`` inlier pixels and an inlier
   fraction >= ``min_inlier_frac`` of the candidates (0.15: on KITTI 07 the road
   holds 13-20 % of the lower image's valid pixels); otherwise (no road in
   view: a wall, a car right ahead, a corrupt map) the frame keeps the last
   factor and is counted as ``rejected``;
4. the raw factor ``h_true / h_plane`` enters a running median over the last
   ``window`` accepted frames, and the applied factor moves towards it by at
   most ``max_step`` (relative) per frame.

It corrects a global scale bias; it cannot fix a range-dependent compression
(near right, far too short), which is the network's to fix. It is a depth-map tool
(``KIND,scale=height,height=H``: on unseen LiDAR it brings the shipped DSN's AbsRel from
0.183 to 0.148, BENCHMARKS.md "Depth quality"); the VO's metric scale comes from the
camera height over the map instead (``frontend.camera_height``,
:mod:`dsnvo.frontend.ground_scale`), which measures the plane in triangulated points
rather than in the biased prediction: with this adapter the VO's Sim(3) scale was 1.15 on
06, 0.83 on 07 and 1.06 on raw drive 0009 (median of seeds 0-2, BA on), against 0.99, 1.00
and 1.01 with the map's (seeds 0-4, BENCHMARKS.md "Camera-height scale"). ``factors`` holds
``(frame index, raw, applied)`` per accepted frame, for metrics.json.
"""

from __future__ import annotations

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.types import DepthMap, Frame


def fit_ground_plane(depth: np.ndarray, camera: PinholeCamera, *, row_margin: float = 0.05, max_range: float = 30.0,
                     max_points: int = 3000, iters: int = 100, inlier_m: float = 0.05, max_tilt_deg: float = 20.0,
                     rng: np.random.Generator | None = None):
    """RANSAC road plane in a depth map: ``(height m, normal (3,), inliers, candidates)`` or None.

    ``height`` is the camera's distance to the plane; ``normal`` points from the
    plane to the camera (camera frame, y down)."""
    depth = np.asarray(depth, np.float64)
    h, w = depth.shape
    r0 = int(min(h - 1, camera.cy + row_margin * h))
    v, u = np.mgrid[r0:h, 0:w]
    z = depth[r0:h]
    ok = np.isfinite(z) & (z > 0.1) & (z < max_range)
    if ok.sum() < 50:
        return None
    u, v, z = u[ok], v[ok], z[ok]
    rng = rng or np.random.default_rng(0)
    if u.size > max_points:
        sel = rng.choice(u.size, max_points, replace=False)
        u, v, z = u[sel], v[sel], z[sel]
    P = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], 1)
    thr = inlier_m * max(1.0, float(np.median(z)) / 10.0)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    best_in = None
    for _ in range(iters):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-9:
            continue
        n /= nn
        if n[1] > 0:
            n = -n  # from the plane towards the camera: -y is up
        if -n[1] < cos_tilt:
            continue
        d = -n @ a
        inl = np.abs(P @ n + d) < thr
        if best_in is None or inl.sum() > best_in.sum():
            best_in = inl
    if best_in is None or best_in.sum() < 3:
        return None
    Q = P[best_in]
    c = Q.mean(0)
    n = np.linalg.svd(Q - c)[2][-1]
    if n[1] > 0:
        n = -n
    if -n[1] < cos_tilt:
        return None
    height = float(abs(n @ c))
    return height, n, int(best_in.sum()), int(len(P))


class CameraHeightScale:
    """Wrap a depth provider; rescale its maps so the road lies ``camera_height`` m below the camera."""

    has_sigma = False

    def __init__(self, inner, camera_height: float, *, window: int = 10, max_step: float = 0.05, min_inliers: int = 300,
                 min_inlier_frac: float = 0.15, **fit_options):
        if not camera_height > 0:
            from dsnvo.core.errors import ConfigError

            raise ConfigError(f"camera height must be > 0 m, got {camera_height}")
        self.inner = inner
        self.camera_height = float(camera_height)
        self.window, self.max_step = int(window), float(max_step)
        self.min_inliers, self.min_inlier_frac = int(min_inliers), float(min_inlier_frac)
        self.fit_options = fit_options
        self.name = f"{inner.name},scale=height"
        self.metric = True
        self.has_sigma = bool(getattr(inner, "has_sigma", False))
        self.meta = getattr(inner, "meta", None)
        self.grey_input = getattr(inner, "grey_input", True)
        self.notes = list(inner.notes) + [
            f"scale from the camera height: road plane fitted in the depth, rescaled to {self.camera_height:g} m "
            f"(running median of {self.window} frames, <= {self.max_step:.0%} change per frame)"]
        self.scale = 1.0
        self._raw: list[float] = []
        self.factors: list[tuple[int, float, float]] = []
        self.rejected = 0

    def update(self, frame_index: int, depth: np.ndarray, camera: PinholeCamera) -> bool:
        """Fit the plane in ``depth`` (unscaled) and update ``scale``; False when the frame fails the confidence test."""
        fit = fit_ground_plane(depth, camera, rng=np.random.default_rng(frame_index), **self.fit_options)
        if fit is None or fit[2] < self.min_inliers or fit[2] < self.min_inlier_frac * fit[3]:
            self.rejected += 1
            return False
        raw = self.camera_height / fit[0]
        self._raw = (self._raw + [raw])[-self.window:]
        target = float(np.median(self._raw))
        if not self.factors:
            self.scale = target  # the first estimate is taken whole
        else:
            lo, hi = self.scale * (1.0 - self.max_step), self.scale * (1.0 + self.max_step)
            self.scale = float(np.clip(target, lo, hi))
        self.factors.append((int(frame_index), float(raw), float(self.scale)))
        return True

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap | None:
        """The inner provider's depth (and sigma) times the running camera-height scale, updated from this frame first; None when the inner provider gives none."""
        dm = self.inner.predict(frame, camera)
        if dm is None:
            return None
        self.update(frame.index, dm.depth, camera)
        s = self.scale
        return DepthMap(dm.depth * s, None if dm.sigma is None else dm.sigma * s)

    def summary(self) -> dict:
        """For metrics.json: applied factors, their spread and the rejected frames."""
        app = np.array([f[2] for f in self.factors]) if self.factors else np.zeros(0)
        return {"camera_height": self.camera_height, "accepted": len(self.factors), "rejected": self.rejected,
                "final": float(self.scale), "median": float(np.median(app)) if app.size else None,
                "min": float(app.min()) if app.size else None, "max": float(app.max()) if app.size else None,
                "factors": [list(f) for f in self.factors]}
