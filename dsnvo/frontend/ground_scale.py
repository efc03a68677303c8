"""Metric scale from the camera height over the VO's own map (the road plane under the camera).

A monocular map's scale comes from its first map (two-view geometry scaled by the
network's depth, or an arbitrary baseline without depth) and drifts from there; a
depth network biased in scale on an unseen drive hands its bias to the map. On a car
the camera's height above the road is known (the KITTI rig: 1.65 m) and the road
ahead is in the map: its points lie on a plane whose distance to the camera is that
height in metres and ``h`` in map units, so ``H / h`` is the map's scale error.
VISO2-M (Geiger et al., IV 2011) fits that plane to its own features frame by frame;
CNN-SVO has nothing of the kind. Here, at every keyframe:

1. :func:`fit_road_plane`: the map points (converged seeds and map points, world
   frame) in the keyframe's road region (``height_ahead`` camera heights ahead,
   within ``height_lateral`` of the optical axis, below the camera) -> RANSAC plane
   whose normal is within ``height_max_tilt_deg`` of the camera's down axis, inliers
   within ``height_inlier_rel`` of the height, refit by least squares on them; the
   fit is accepted with at least ``height_min_inliers`` inliers, an inlier fraction
   of ``height_min_inlier_frac`` and an RMS residual under ``height_inlier_rel`` x
   height. A keyframe without road in view gives no measurement;
2. :class:`HeightScale`: the measurements ``log(H / h)`` (made absolute with the
   corrections already applied) enter a running median over ``height_window``
   keyframes. The first correction waits for ``height_settle`` measurements and is
   their median, taken whole (the deadband below does not apply to it); the frames
   tracked until then are rescaled with it
   (their output lines are held back meanwhile), so the whole trajectory has the
   settled scale. After that a measurement more than ``height_gate`` from the current
   scale is rejected and, while the scale follows the median (``height_follow``: by
   default only without a depth source, whose map's scale drifts; a depth prior,
   rescaled by the first correction, holds it), the correction towards the median is
   bounded by ``height_max_step`` per keyframe; changes under ``height_deadband`` are
   not applied;
3. the front end (:meth:`~dsnvo.frontend.vo.SemiDirectVO`) applies it as a
   similarity about the keyframe's camera centre to the active map (keyframe
   positions, points, seeds, depth priors) and to the depth of later frames, so the
   trajectory before the keyframe is unchanged and every later pose, point and prior
   is in the corrected scale.

The road region is in units of the current height estimate (metres once a
measurement exists); before the first, in units of the map's median point depth
(without depth the map's units are arbitrary).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.errors import ConfigError

__all__ = ["ScaleOptions", "fit_road_plane", "road_region", "HeightScale", "PlaneFit", "HEIGHT_SETTLE"]

#: ``height_settle = -1`` per provider: a map without depth settles on more planes (see :class:`ScaleOptions`)
HEIGHT_SETTLE = {"none": 7, "default": 5}


@dataclass
class ScaleOptions:
    """Scale from the camera height over the map (:mod:`dsnvo.frontend.ground_scale`).

    camera_height : Camera height above the road, m. -1: the dataset's rig height (KITTI Odometry and raw
        drives, the synthetic presets: 1.65 m; off where the dataset does not know it) with network depth or
        none, off with the measured depth of stereo, gt and lidar; 0: off; > 0: this height, for every provider.
    height_ahead : Road region ahead of the keyframe, [near, far] in camera heights along the optical axis
        (KITTI: 4-25 m).
    height_lateral : Road region's half width, camera heights from the optical axis (KITTI: 3 m).
    height_max_tilt_deg : Largest angle between the plane's normal and the camera's down axis, degrees.
    height_inlier_rel : RANSAC inlier distance and largest RMS residual of the refit, as a fraction of the height.
    height_min_inliers : Fewest inlier points for a keyframe's plane to count.
    height_min_inlier_frac : Smallest inlier fraction of the region's points.
    height_iterations : RANSAC hypotheses per keyframe.
    height_pick : Which RANSAC plane is the road: "lowest" (the lowest with at least half the best support:
        parked cars and kerbs lie above the road) or "most" (the largest support).
    height_median_depth : Before the first measurement, without a depth source (map units arbitrary): the
        keyframe's median point depth in camera heights, the road region's yardstick (KITTI: about 7).
    height_lag : The plane is fit under the keyframe this many keyframes back (0: the newest), whose road
        region the later keyframes have seen and the keyframe BA has refined (1-2 measured worse on 06, 07, 0009).
    height_min_obs : Points observed in fewer keyframes than this are left out of the fit (2 measured worse: too
        few road points on 07).
    height_window : Keyframe measurements in the running median of the scale.
    height_settle : Measurements before the first correction, which is their median applied whole (the
        initial scale; the frames tracked until then are held back and rescaled with it); later changes are
        bounded by height_max_step. -1 (default): the provider's, resolved by the pipeline,
        :data:`HEIGHT_SETTLE`: 7 without a depth source, whose first map's scale is arbitrary and held by
        nothing but the planes, 5 with one (a front end built without it uses 5). Median Sim(3) ATE,
        ``none``, BA on, 5 -> 7: KITTI 06 0.100 -> 0.052, 07 0.415 -> 0.262, drive 0009 0.104 -> 0.098 m;
        ``dsn`` loses with 7 (docs/design.md).
    height_gate : After settling, a measurement more than this far (relative) from the current scale is
        another surface than the road and is rejected.
    height_hold_frames : Most frames held back while the scale settles (after that they are written as they are).
    height_follow : After the first correction, keep correcting the scale towards the running median: "always",
        "never", or "auto": always without a depth source (a monocular map's scale drifts), never with one (the depth
        priors, rescaled by the first correction, hold the map's scale; later corrections only added the
        plane fit's noise to it on KITTI 07). The measurements are logged either way.
    height_prior_sigma : > 0: after the first correction, every keyframe's accepted road plane also puts its inlier
        points, as BA depth priors, on the plane at the camera height, so that the keyframe BA bends the map's
        scale towards it between corrections; the relative one-sigma of one keyframe's plane as a scale prior
        (its points' priors together weigh as one, ``ba_prior_mode`` "keyframe"). 0: no road priors.
    height_prior_tilt : Radians; one-sigma of the road plane's normal in the road priors: a road point ``z`` ahead
        gets ``height_prior_tilt z / H`` more relative sigma (the far road, seen at a grazing angle, is the least sure).
    height_scale_depth : Multiply the depth of later frames (and the map's depth priors) by the scale correction
        too, so the prior has the corrected map's scale; False keeps the provider's metres (measured worse with
        the shipped DSN, BA on, seeds 0-1: 06 0.049 / 0.027 m against 0.033 / 0.024, 07 0.32 / 0.28 against
        0.24 / 0.25 m Sim(3) ATE).
    height_max_step : Largest correction per keyframe after the first measurements, relative (0.05 = 5 %).
    height_deadband : Corrections smaller than this (relative) are not applied.
    """

    camera_height: float = -1.0
    height_ahead: tuple[float, float] = (2.4, 15.0)
    height_lateral: float = 1.8
    height_max_tilt_deg: float = 15.0
    height_inlier_rel: float = 0.1
    height_min_inliers: int = 12
    height_min_inlier_frac: float = 0.3
    height_iterations: int = 1000
    height_pick: str = "most"
    height_median_depth: float = 7.0
    height_lag: int = 0
    height_min_obs: int = 1
    height_window: int = 9
    height_settle: int = -1
    height_gate: float = 0.25
    height_hold_frames: int = 100
    height_follow: str = "auto"
    height_prior_sigma: float = 0.0
    height_prior_tilt: float = 0.01
    height_scale_depth: bool = True
    height_max_step: float = 0.05
    height_deadband: float = 0.05

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an out-of-range value."""
        if not (self.camera_height == -1.0 or self.camera_height >= 0):
            raise ConfigError(f"frontend.camera_height must be -1 (the dataset's), 0 (off) or > 0 m, got {self.camera_height}")
        a = tuple(self.height_ahead)
        if len(a) != 2 or not 0 <= a[0] < a[1]:
            raise ConfigError(f"frontend.height_ahead must be [near, far] with 0 <= near < far, got {self.height_ahead}")
        if not self.height_lateral > 0 or not 0 < self.height_max_tilt_deg < 90 or not 0 < self.height_inlier_rel < 1:
            raise ConfigError("frontend.height_lateral must be > 0, height_max_tilt_deg in (0, 90), height_inlier_rel in (0, 1)")
        if self.height_pick not in ("lowest", "most"):
            raise ConfigError(f"frontend.height_pick must be 'lowest' or 'most', got {self.height_pick!r}")
        if not self.height_median_depth > 0:
            raise ConfigError(f"frontend.height_median_depth must be > 0, got {self.height_median_depth}")
        if self.height_min_inliers < 3 or not 0 <= self.height_min_inlier_frac <= 1 or self.height_iterations < 1:
            raise ConfigError("frontend.height_min_inliers must be >= 3, height_min_inlier_frac in [0, 1], height_iterations >= 1")
        if self.height_lag < 0 or self.height_min_obs < 1:
            raise ConfigError("frontend.height_lag must be >= 0 and height_min_obs >= 1")
        if not self.height_gate > 0 or self.height_hold_frames < 0:
            raise ConfigError("frontend.height_gate must be > 0 and height_hold_frames >= 0")
        if self.height_window < 1 or self.height_settle < -1 or not self.height_max_step > 0 or self.height_deadband < 0:
            raise ConfigError("frontend.height_window must be >= 1, height_settle >= 0 or -1 (the provider's), "
                              "height_max_step > 0, height_deadband >= 0")
        if self.height_follow not in ("auto", "always", "never"):
            raise ConfigError(f"frontend.height_follow must be auto, always or never, got {self.height_follow!r}")
        if not (self.height_prior_sigma >= 0 and self.height_prior_tilt >= 0):
            raise ConfigError(f"frontend.height_prior_sigma (0: off) and height_prior_tilt must be >= 0, got "
                              f"{self.height_prior_sigma} and {self.height_prior_tilt}")
        if self.height_max_step < self.height_deadband:
            raise ConfigError(f"frontend.height_max_step ({self.height_max_step}) < height_deadband ({self.height_deadband}): "
                              "no correction after the first could ever be applied")


@dataclass
class PlaneFit:
    """A road plane in the camera frame: ``n . X + d = 0`` with ``n`` pointing up (to the camera, -y).

    height : distance of the camera centre to the plane (map units). normal : (3,) unit normal.
    inliers / candidates : points on the plane / in the road region. rms : RMS point-to-plane residual of the inliers.
    mask : (candidates,) bool, the inliers among the points fitted.
    """

    height: float
    normal: np.ndarray
    inliers: int
    candidates: int
    rms: float
    mask: np.ndarray | None = None


def road_region(points_c: np.ndarray, unit: float, ahead=(2.4, 15.0), lateral: float = 2.4) -> np.ndarray:
    """Mask of camera-frame points (N, 3; x right, y down, z forward) in the road region:
    ``ahead[0] unit < z < ahead[1] unit``, ``|x| < lateral unit``, below the camera (``y > 0``)."""
    P = np.asarray(points_c, float).reshape(-1, 3)
    return ((P[:, 2] > ahead[0] * unit) & (P[:, 2] < ahead[1] * unit) & (np.abs(P[:, 0]) < lateral * unit)
            & (P[:, 1] > 0))


def fit_road_plane(points_c: np.ndarray, *, max_tilt_deg: float = 15.0, inlier_rel: float = 0.05, iterations: int = 200,
                   min_inliers: int = 12, min_inlier_frac: float = 0.3, lowest: bool = True,
                   rng: np.random.Generator | None = None) -> PlaneFit | None:
    """RANSAC + least-squares road plane through camera-frame points (N, 3) of the road region.

    A 3-point hypothesis counts when its normal is within ``max_tilt_deg`` of the
    camera's down axis; its inliers are the points within ``inlier_rel`` x its own
    height of it (so the test does not depend on the map's units). The best one (``lowest``:
    the lowest of those with at least half the largest support; else the largest support) is
    refit (SVD of the inliers) and its inliers recomputed once. None when there are
    fewer than ``min_inliers`` points or the best plane fails the inlier count, the
    inlier fraction, the tilt or the RMS residual test (RMS <= ``inlier_rel`` x height / 2).
    """
    P = np.asarray(points_c, float).reshape(-1, 3)
    n_pts = len(P)
    if n_pts < max(3, min_inliers):
        return None
    rng = rng or np.random.default_rng(0)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    idx = rng.integers(0, n_pts, size=(iterations, 3))
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    ok = nn > 1e-12
    n = n[ok] / nn[ok, None]
    a = a[ok]
    n = np.where((n[:, 1] > 0)[:, None], -n, n)  # towards the camera: up is -y
    up = -n[:, 1] >= cos_tilt
    n, a = n[up], a[up]
    if len(n) == 0:
        return None
    d = -np.einsum("ij,ij->i", n, a)  # plane n.X + d = 0; the camera (origin) is at distance |d|
    h = np.abs(d)
    good = h > 1e-9
    n, d, h = n[good], d[good], h[good]
    if len(n) == 0:
        return None
    res = np.abs(P @ n.T + d[None, :])  # (N, H)
    count = (res < inlier_rel * h[None, :]).sum(0)
    if lowest:
        # the road is the lowest surface under the camera: of the planes with at least half the best
        # support, the one farthest below (car bodies, kerbs and bonnets lie above it)
        strong = count >= max(min_inliers, 0.5 * count.max())
        best = int(np.argmax(np.where(strong, h, -np.inf))) if strong.any() else int(np.argmax(count))
    else:
        best = int(np.argmax(count))
    mask = res[:, best] < inlier_rel * h[best]
    for _ in range(2):  # refit on the inliers, then take the refit's inliers
        if mask.sum() < 3:
            return None
        Q = P[mask]
        cen = Q.mean(0)
        nr = np.linalg.svd(Q - cen, full_matrices=False)[2][-1]
        if nr[1] > 0:
            nr = -nr
        dr = -float(nr @ cen)
        hr = abs(dr)
        if hr <= 1e-9:
            return None
        mask = np.abs(P @ nr + dr) < inlier_rel * hr
    if -nr[1] < cos_tilt:
        return None
    k = int(mask.sum())
    if k < min_inliers or k < min_inlier_frac * n_pts:
        return None
    rms = float(np.sqrt(np.mean((P[mask] @ nr + dr) ** 2)))
    if rms > 0.5 * inlier_rel * hr:
        return None
    return PlaneFit(hr, nr, k, n_pts, rms, mask)


class HeightScale:
    """The camera-height scale filter of one run (kept across maps: the world's scale is one).

    ``measure(...)`` with a keyframe's plane height gives the correction to apply now
    (1.0 = none); ``total`` is the product of the corrections applied, ``log`` one
    entry per keyframe for metrics.json: the frame, the plane's height in the map's
    units before this keyframe's correction (None: no road found), inlier and region
    point counts, the correction applied and the scale after it.
    """

    def __init__(self, camera_height: float, options: ScaleOptions):
        if not camera_height > 0:
            raise ConfigError(f"camera height must be > 0 m, got {camera_height}")
        self.H = float(camera_height)
        self.o = options
        self.total = 1.0  #: product of the corrections applied so far
        self._abs: list[float] = []  # log(H / h) + log(total at the measurement): the map's absolute scale error
        self.log: list[dict] = []
        self.rejected = 0

    @property
    def n_settle(self) -> int:
        """Measurements before the first correction: ``height_settle``, or the default of
        :data:`HEIGHT_SETTLE` where it is -1 (unresolved)."""
        s = self.o.height_settle
        return s if s >= 0 else HEIGHT_SETTLE["default"]

    @property
    def height_unit(self) -> float | None:
        """The camera height in the map's current units (the road region's yardstick), None before a measurement."""
        if not self._abs:
            return None
        return self.H / float(np.exp(np.median(self._abs[-self.o.height_window:]) - np.log(self.total)))

    def measure(self, frame_index: int, fit: PlaneFit | None, candidates: int = 0, follow: bool = True) -> float:
        """Take one keyframe's plane (None: no road in view; ``candidates``: the road region's point
        count) and return the correction factor to apply now (``follow`` False: none after the first)."""
        if fit is None:
            self.rejected += 1
            self.log.append({"frame": int(frame_index), "height": None, "candidates": int(candidates),
                             "correction": 1.0, "scale": self.total})
            return 1.0
        o, n = self.o, self.n_settle
        m = float(np.log(self.H / fit.height) + np.log(self.total))
        cur = np.log(self.total)
        if self.settled and abs(m - cur) > np.log1p(o.height_gate):
            self.rejected += 1  # far from the settled scale: another surface than the road
            self.log.append({"frame": int(frame_index), "height": None, "gated": float(fit.height),
                             "candidates": fit.candidates, "correction": 1.0, "scale": self.total})
            return 1.0
        self._abs.append(m)
        target = float(np.median(self._abs[-o.height_window:]))
        step = target - cur
        if len(self._abs) < n:
            step = 0.0  # not settled: the first correction waits for height_settle measurements
        elif len(self._abs) > n:
            step = float(np.clip(step, -np.log1p(o.height_max_step), np.log1p(o.height_max_step))) if follow else 0.0
        first = len(self._abs) == n  # the settled scale: taken whole, however small
        c = float(np.exp(step)) if first or abs(step) >= np.log1p(o.height_deadband) else 1.0
        self.total *= c
        self.log.append({"frame": int(frame_index), "height": float(fit.height), "inliers": fit.inliers,
                         "candidates": fit.candidates, "correction": c, "scale": self.total})
        return c

    @property
    def whole_run(self) -> bool:
        """True while the running median still holds every plane measured (at most ``height_window``):
        a correction then refines the one scale of the whole run rather than following a drift."""
        return len(self._abs) <= self.o.height_window

    @property
    def settled(self) -> bool:
        """True once ``height_settle`` keyframes have been measured (the initial scale is set)."""
        return len(self._abs) >= self.n_settle

    def summary(self) -> dict:
        """For metrics.json: the camera height, accepted / rejected keyframes, the final scale and the log."""
        acc = [e for e in self.log if e["height"] is not None]
        return {"camera_height": self.H, "accepted": len(acc), "rejected": self.rejected, "scale": self.total,
                "keyframes": self.log}
