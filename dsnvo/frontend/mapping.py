"""Mapping: keyframe selection, seeds, depth-filter updates and new map points (Forster et al. 2014, sec. V).

SVO's mapping thread, run in line after each tracked frame: a frame far from
every nearby keyframe (relative to the scene depth) or with few features
becomes a keyframe; its new corners start depth-filter seeds, from the
predicted depth (CNN-SVO, Loo et al. 2019) or SVO's default prior; every
frame updates the seeds of the active keyframes, and converged seeds become
map points (:meth:`Mapper.absorb`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import inverse_matrix, transform_points
from dsnvo.core.types import DepthMap, TrackStatus

from .depth_filter import DepthFilter, prior_sigma_from_range
from .features import detect_corners_at_levels
from .map import DepthPrior, Keyframe, Map
from .two_view import sample_depth

if TYPE_CHECKING:  # mapping reads the feature, seed and keyframe fields
    from .options import FrontendOptions


#: ``kf_min_dist = -1`` per provider: stereo's measured depth takes keyframes twice as densely
#: (see :class:`KeyframeOptions`)
KF_MIN_DIST = {"stereo": 0.06, "default": 0.12}


@dataclass
class KeyframeOptions:
    """Keyframe selection and the active window (SVO ``needNewKf``).

    kf_min_dist : a new keyframe is taken when the camera is farther than this
        fraction of the mean scene depth from every nearby keyframe (SVO
        ``kfselect_mindist``). -1 (default): the provider's, resolved by the pipeline,
        :data:`KF_MIN_DIST` (a front end built without it uses 0.12). Stereo measures each
        keyframe's depth anew, so denser keyframes add information; a network's errors
        repeat from keyframe to keyframe, so they add more of the same bias. Median Sim(3)
        ATE, BA on, 0.12 -> 0.06: ``stereo`` KITTI 06 0.025 -> 0.019 m, drive 0009 0.100 ->
        0.094 m, synthetic sim03 / sim04 / sim05 (200 frames) 0.102 / 0.076 / 0.200 -> 0.082 /
        0.064 / 0.116 m (0.08, 0.05, 0.04 and 0.03 each lose on at least one of the five);
        ``dsn`` (seeds 0-4) 06 0.023 -> 0.019, 07 0.241 -> 0.390 m (scale 0.868), 0009 0.093 ->
        0.098 m; ``none`` 06 0.100 -> 0.155, 07 0.396 -> 0.508 m; ``gt`` on sim03-05 worse on
        two of three, ``lidar`` on 0009 0.091 -> 0.097 m.
    kf_min_tracked : ... or when fewer features than this are tracked.
    kf_window : active keyframes kept in the map (older ones and their points
        are retired), so the cost per frame stays flat on long runs.
    """

    kf_min_dist: float = -1.0
    kf_min_tracked: int = 50
    kf_window: int = 10

    def __post_init__(self):
        self.validate()

    @property
    def kf_distance(self) -> float:
        """``kf_min_dist``, or the default of :data:`KF_MIN_DIST` where it is -1 (unresolved)."""
        return self.kf_min_dist if self.kf_min_dist > 0 else KF_MIN_DIST["default"]

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if not (self.kf_min_dist == -1.0 or self.kf_min_dist > 0):
            raise ConfigError(f"frontend.kf_min_dist must be > 0 or -1 (the provider's), got {self.kf_min_dist}")
        if self.kf_window < 1:
            raise ConfigError("frontend.kf_window must be >= 1")
        if self.kf_window < 3:
            raise ConfigError("frontend.kf_window must be >= 3")


def scene_depth(map_: Map, T_w_c: np.ndarray, pid) -> tuple[float, float]:
    """(median, minimum) z-depth of the points ``pid`` seen from ``T_w_c`` (the last keyframe's without points)."""
    if len(pid) == 0:
        kf = map_.last_keyframe
        return (kf.depth_median, kf.depth_min) if kf else (1.0, 0.5)
    z = transform_points(inverse_matrix(T_w_c), map_.positions(pid))[:, 2]
    z = z[z > 0]
    if len(z) == 0:
        return 1.0, 0.5
    return float(np.median(z)), float(np.min(z))


def confident_depth(d: np.ndarray, s: np.ndarray | None, max_rel_sigma: float, min_count: int) -> np.ndarray:
    """Mask (N,) of the depths ``d`` confident enough to become map points at once.

    Where the provider gives a sigma ``s``: ``s / d <= max_rel_sigma``, topped up with the
    most confident of the others to ``min_count`` points; all of them without a sigma or
    with ``max_rel_sigma <= 0``. On KITTI 06 frame 0 the shipped DSN's corners with
    ``s / d <= 0.2`` have a median |log error| against SGBM of 0.07 (90th percentile 0.23),
    all corners 0.21 (0.95): a factor 2.6 for one point in ten, which a robust pose
    optimiser does not reject when it is one of hundreds (the first map's rotation
    drifted 0.3-0.9 deg per frame). Those corners become depth-filter seeds instead.
    """
    keep = np.ones(len(d), bool)
    if s is None or max_rel_sigma <= 0 or len(d) == 0:
        return keep
    rel = np.where(np.isfinite(s) & (s > 0), s / np.maximum(d, 1e-9), np.inf)
    keep = rel <= max_rel_sigma
    if keep.sum() < min_count:
        keep[np.argsort(rel, kind="stable")[:min_count]] = True
    return keep


class Mapper:
    """Keyframes, seeds and new points of the current map; owns the depth filter.

    Parameters
    ----------
    camera : the pinhole camera.
    options : the front end's options (feature, seed and keyframe fields).
    """

    def __init__(self, camera: PinholeCamera, options: "FrontendOptions"):
        self.camera = camera
        self.o = options
        self.df = DepthFilter(camera, options)
        self.extra_pids = np.zeros(0, np.int64)  #: ids of the last keyframe's ``extra`` points

    def need_keyframe(self, map_: Map, last_index: int | None, T_w_cur, pid, n_inl: int) -> bool:
        """SVO ``needNewKf``: far (relative to the scene depth) from every nearby keyframe, or few features.

        ``last_index`` is the index of the last tracked frame (None without one).
        """
        o = self.o
        kf_last = map_.last_keyframe
        if kf_last is None:
            return True
        if n_inl < o.kf_min_tracked and last_index is not None and last_index != kf_last.id:
            return True
        d_med, _ = scene_depth(map_, T_w_cur, pid)
        T_cur_w = inverse_matrix(T_w_cur)
        dist = o.kf_distance
        for kf in map_.nearest_keyframes(T_w_cur[:3, 3], o.reproject_n_keyframes):
            rel = np.abs(transform_points(T_cur_w, kf.centre[None])[0]) / max(d_med, 1e-6)
            if rel[0] < dist and rel[1] < dist * 0.8 and rel[2] < dist * 1.3:
                return False
        return True

    def update_seeds(self, map_: Map, pyr, T_w_c, status: TrackStatus | None) -> None:
        """A frame that is not a keyframe updates the seeds of the active keyframes."""
        self.absorb(map_, self.df.update(pyr, T_w_c, map_.keyframes, rel=self._seed_rel(status)))

    def add_keyframe(self, map_: Map, index, T_w_c, pyr, depth: DepthMap | None, pid, uv, lev,
                     direct: bool = False, status: TrackStatus = TrackStatus.GOOD, extra=None) -> Keyframe:
        """New keyframe: observations of the tracked points, seeds (or, ``direct``, points) at new
        corners, backward filtering of the new seeds from the previous keyframes. ``extra``:
        ``(points_w (M, 3), uv (M, 2))``, new map points observed by the keyframe at those pixels
        (the monocular standby's triangulations; their ids: ``self.extra_pids``); no seed starts
        next to them."""
        o = self.o
        direct = direct and depth is not None
        d_med, d_min = scene_depth(map_, T_w_c, pid)
        kf = Keyframe(index, T_w_c.copy(), pyr, set(), d_med, d_min)
        # the previous frames' seeds see this frame too
        self.absorb(map_, self.df.update(pyr, T_w_c, map_.keyframes, rel=self._seed_rel(status)))
        map_.add_keyframe(kf)
        self.df.remove_old(kf.seq)
        for p, u, l in zip(pid, uv, lev):
            map_.add_observation(int(p), kf.id, u, int(l))
        if o.ba_prior_views == "all" and depth is not None:
            self.add_view_priors(map_, kf, depth, pid, uv)
        if extra is not None and len(extra[0]):
            new = []
            for X, u in zip(*extra):
                pt = map_.new_point(np.asarray(X, float))
                map_.add_observation(pt.id, kf.id, u, 0)
                new.append(pt.id)
            self.extra_pids = np.array(new, np.int64)
            pid = np.concatenate([np.asarray(pid, np.int64), self.extra_pids])
            uv = np.concatenate([np.asarray(uv, float).reshape(-1, 2), np.asarray(extra[1], float)])
        if direct:
            self.add_depth_points(map_, kf, pyr, depth, uv)
        else:
            self.add_seeds(map_, kf, pyr, depth, uv, pid)
        # backward filtering: update the new seeds (or all, CNN-SVO) from the previous keyframes
        prev = [k for k in map_.keyframes.values() if k.id != kf.id and k.pyr is not None]
        for k in prev[-o.n_backward_keyframes:][::-1] if o.n_backward_keyframes > 0 else []:
            if o.backward_seeds == "all":
                self.absorb(map_, self.df.update(k.pyr, k.T_w_c, map_.keyframes, skip_kf=k.id))
            else:
                self.absorb(map_, self.df.update(k.pyr, k.T_w_c, map_.keyframes, only_kf=kf.id))
        return kf

    def _seed_rel(self, status) -> float:
        """Extra relative convergence threshold while tracking is weak (0 = none, the default)."""
        if status is not None and status != TrackStatus.GOOD:
            return self.o.weak_seed_convergence_rel
        return 0.0

    def new_corners(self, pyr, occupied_uv):
        """New corners of a keyframe: (uv (M, 2), level (M,)); the levels are 0 with ``ref_patch_level = zero``
        (the feature's level then names no pyramid level of its patches)."""
        uv, _, lev = detect_corners_at_levels(pyr, self.o, occupied=occupied_uv)
        return uv, (lev if self.o.ref_patch_level == "feature" else np.zeros_like(lev))

    def _depth_sigma(self, d, s):
        return prior_sigma_from_range(d, self.o, s if self.o.seed_rule == "provider" else None)

    def add_depth_points(self, map_: Map, kf: Keyframe, pyr, depth: DepthMap, occupied_uv) -> list[int]:
        """Corners of free cells with a valid and confident depth (:func:`confident_depth`) become
        map points of ``kf`` at once; returns their ids. The other corners are left to seeds."""
        o = self.o
        uv, lev = self.new_corners(pyr, occupied_uv)
        if len(uv) == 0:
            return []
        d, s = sample_depth(depth, uv, o.depth_sample_radius)
        ok = np.isfinite(d) & (d > 0)
        uv, d, lev = uv[ok], d[ok], lev[ok]
        s = None if s is None else s[ok]
        keep = confident_depth(d, s, o.depth_point_max_rel_sigma, o.depth_point_min_count)
        uv, d, lev, s = uv[keep], d[keep], lev[keep], (None if s is None else s[keep])
        pts_w = transform_points(kf.T_w_c, self.camera.backproject(uv, d))
        pids = []
        for pw, u, lv, dd, ss in zip(pts_w, uv, lev, d, self._depth_sigma(d, s)):
            pt = map_.new_point(pw, DepthPrior(kf.id, float(dd), float(ss)))
            map_.add_observation(pt.id, kf.id, u, int(lv))
            pids.append(pt.id)
        return pids

    def add_view_priors(self, map_: Map, kf: Keyframe, depth: DepthMap, pid, uv) -> None:
        """The provider's depth at the tracked points' pixels ``uv`` (N, 2) in ``kf``, as more BA
        depth priors of those points (``ba_prior_views = "all"``): a stereo pair measures every point
        again in each keyframe that sees it, with an error of its own."""
        if len(pid) == 0:
            return
        d, s = sample_depth(depth, np.asarray(uv, float).reshape(-1, 2), self.o.depth_sample_radius)
        ok = np.isfinite(d) & (d > 0)
        # a pixel without a provider sigma takes the range rule's, as the first view's prior does
        sig = self._depth_sigma(d[ok], None if s is None else s[ok])
        for p, dd, ss in zip(np.asarray(pid)[ok].tolist(), d[ok].tolist(), sig.tolist()):
            pt = map_.points.get(int(p))
            if pt is not None and kf.id in pt.obs:
                pt.view_priors[kf.id] = DepthPrior(kf.id, float(dd), float(ss))

    def add_seeds(self, map_: Map, kf: Keyframe, pyr, depth: DepthMap | None, occupied_uv, occupied_pid=None) -> None:
        """Seeds at new corners of ``kf``: from the depth, or (no depth) SVO's default prior,
        optionally narrowed to the depth of the nearest tracked features (``none_seed_neighbours``)."""
        o = self.o
        uv_new, lev = self.new_corners(pyr, occupied_uv)
        if len(uv_new) == 0:
            return
        if depth is not None:
            d, s = sample_depth(depth, uv_new, o.depth_sample_radius)
            if not o.seeds_without_depth:
                ok = np.isfinite(d)
                uv_new, d, s, lev = uv_new[ok], d[ok], (None if s is None else s[ok]), lev[ok]
            self.df.add_seeds(kf.id, kf.seq, uv_new, d, s, kf.depth_median, kf.depth_min, o.seed_rule, level=lev)
            return
        d = None
        k = o.none_seed_neighbours
        if k > 0 and occupied_pid is not None and len(occupied_pid) >= k:
            keep = np.array([int(p) in map_.points for p in occupied_pid], bool)
            if keep.sum() >= k:
                z_occ = transform_points(inverse_matrix(kf.T_w_c), map_.positions(np.asarray(occupied_pid)[keep]))[:, 2]
                uv_occ = np.asarray(occupied_uv)[keep]
                dist = np.linalg.norm(uv_new[:, None, :] - uv_occ[None], axis=2)
                nn = np.argsort(dist, axis=1)[:, :k]
                d = np.median(z_occ[nn], axis=1)
                near = np.take_along_axis(dist, nn, axis=1).max(axis=1) < 3 * o.grid_size
                d = np.where(near & (d > 0), d, np.nan)
        if d is None:
            self.df.add_seeds(kf.id, kf.seq, uv_new, None, None, kf.depth_median, kf.depth_min, "none", level=lev)
        else:
            self.df.add_seeds(kf.id, kf.seq, uv_new, d, None, kf.depth_median, kf.depth_min, "cnn",
                              divisor=o.none_seed_divisor, is_prediction=False, level=lev)

    def absorb(self, map_: Map, conv) -> None:
        """Converged seeds become map points observed by their keyframe."""
        for kid, u, lv, p_ref, pd, ps in zip(conv.kf_id, conv.uv, conv.level, conv.p_ref, conv.prior_depth,
                                             conv.prior_sigma):
            kf = map_.keyframes.get(int(kid))
            if kf is None:
                continue
            prior = DepthPrior(kf.id, float(pd), float(ps)) if np.isfinite(pd) and np.isfinite(ps) else None
            pt = map_.new_point(transform_points(kf.T_w_c, p_ref[None])[0], prior)
            map_.add_observation(pt.id, kf.id, u, int(lv))
