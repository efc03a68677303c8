"""(Re)initialisation: a new map from the depth or from a two-view initialisation.

* From depth (CNN-SVO, Loo et al. 2019): the frame's corners with a valid
  predicted depth become map points at once, so the map is metric
  (:meth:`MapInitialiser.from_depth`).
* Without depth (SVO two-view initialisation, :class:`~.two_view.TwoViewInitialiser`):
  corners tracked by KLT until their disparity suffices, an essential matrix,
  triangulation (:meth:`MapInitialiser.two_view_map`). A re-initialised map is
  scaled so its baseline equals the motion coasted (or, in the monocular
  standby, measured) meanwhile, keeping the scale of the run.

Which of these runs, and when, is the state machine's business
(:mod:`dsnvo.frontend.state`, :class:`dsnvo.frontend.vo.SemiDirectVO`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.lie import inverse_matrix, nearest_rigid, so3_exp, so3_log, transform_points
from dsnvo.core.types import DepthMap

from .base import resolve_depth
from .map import Keyframe, Map
from .mapping import Mapper, scene_depth
from .tracking import LastFrame, Tracker
from .two_view import TwoViewInitialiser, TwoViewResult, init_from_depth, sample_depth, triangulate

if TYPE_CHECKING:
    from .base import DepthInput
    from .options import FrontendOptions


def _near_log_ratios(depth: DepthMap, uv: np.ndarray, z: np.ndarray, radius: int) -> np.ndarray:
    """log(predicted / triangulated depth) of the points at level-0 pixels ``uv`` (N, 2) whose
    triangulated depth ``z`` (N,, map units) is at most the median of those with a depth."""
    d, _ = sample_depth(depth, uv, radius)
    ok = np.isfinite(d) & (d > 0) & (z > 0)
    if not ok.any():
        return np.zeros(0)
    near = ok & (z <= np.median(z[ok]))
    return np.log(d[near] / z[near])


class MapInitialiser:
    """Builds new maps; holds the pending two-view attempt.

    Parameters
    ----------
    camera : the pinhole camera.
    options : the front end's options.
    mapper : the :class:`Mapper` that adds the new map's points and seeds.
    tracker : the :class:`Tracker` whose pose optimisation places the second view.
    seed : RANSAC seed of the two-view initialisation (the caller's run seed).

    Attributes
    ----------
    two_view : the :class:`TwoViewInitialiser` (``two_view.started``: an attempt is pending).
    anchor : (4, 4) world pose given to the first frame of the pending attempt.
    step : map units per frame to give a re-initialised monocular map (0: the first map, unscaled).
    standby : the pending attempt runs alongside weak tracking (monocular standby).
    """

    def __init__(self, camera: PinholeCamera, options: "FrontendOptions", mapper: Mapper, tracker: Tracker,
                 seed: int = 0):
        self.camera = camera
        self.o = options
        self.mapper = mapper
        self.tracker = tracker
        self.two_view = TwoViewInitialiser(camera, options, seed=seed)
        self.anchor = np.eye(4)
        self.step = 0.0
        self.standby = False
        self._pyr0: list | None = None
        self._depth0: DepthMap | None = None

    def start(self, index: int, pyr, depth: DepthMap | None = None) -> bool:
        """Start a two-view attempt at this frame (``depth``: its predicted depth, for the
        new map's seeds and scale check); False when it has too few corners."""
        ok = self.two_view.add_first(index, pyr[0])
        if ok:
            self._pyr0 = pyr
            self._depth0 = depth
        return ok

    def depth_scale(self, depth: DepthMap, uv: np.ndarray, z: np.ndarray,
                    max_range: float | None = None) -> tuple[float, float] | None:
        """Metres per map unit of two-view points at level-0 pixels ``uv`` (N, 2) with z-depth
        ``z`` (N,, map units): ``(scale, mad)``, the median ratio of predicted to triangulated
        depth over the points predicted nearer than ``max_range`` (default
        ``standby_depth_max_range``; 0 = all) and the median
        absolute deviation of its log (how well the two-view structure and the depth agree in
        shape); None when fewer than 20 points qualify."""
        d, _ = sample_depth(depth, uv, self.o.depth_sample_radius)
        ok = np.isfinite(d) & (d > 0) & (z > 0)
        max_range = self.o.standby_depth_max_range if max_range is None else max_range
        if max_range > 0:
            ok &= d <= max_range
        if ok.sum() < 20:
            return None
        lr = np.log(d[ok] / z[ok])
        m = float(np.median(lr))
        return float(np.exp(m)), float(np.median(np.abs(lr - m)))

    def depth_baseline(self, res: TwoViewResult, depth1: "DepthInput" = None) -> float | None:
        """Map units (metres) of the pending attempt's baseline from the depth at its first frame
        and, with ``init_depth_scale = "near_triangulated"``, at its second (``depth1``, a
        :class:`~.base.LazyDepth` is computed only then), or None (no depth, fewer than 20 points
        with a depth). See ``init_depth_scale``."""
        if self._depth0 is None:
            return None
        unit = float(np.linalg.norm(res.T_1_0[:3, 3]))
        if self.o.init_depth_scale == "near_triangulated":
            lr = [_near_log_ratios(self._depth0, res.uv0, res.points0[:, 2], self.o.depth_sample_radius)]
            depth1 = resolve_depth(depth1)
            if depth1 is not None:
                z1 = transform_points(res.T_1_0, res.points0)[:, 2]
                lr.append(_near_log_ratios(depth1, res.uv1, z1, self.o.depth_sample_radius))
            lr = np.concatenate(lr)
            return float(np.exp(np.median(lr))) * unit if len(lr) >= 20 else None
        fit = self.depth_scale(self._depth0, res.uv0, res.points0[:, 2])
        if fit is None:  # too few points predicted near: all of them
            fit = self.depth_scale(self._depth0, res.uv0, res.points0[:, 2], max_range=0.0)
        return None if fit is None else fit[0] * unit

    def standby_points(self, res: TwoViewResult, T_w_cur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The standby's tracks triangulated with the poses the current map gave their two frames
        (the attempt's first frame, ``anchor``, and ``T_w_cur``): ``(points_w (M, 3), uv (M, 2))``
        at the current frame, keeping those in front of both cameras, reprojected within 2 px in
        both and seen under rays at least ``standby_min_parallax`` degrees apart. The current map's
        scale and heading are kept: no two-view solution is used."""
        T0, T1 = self.anchor, T_w_cur
        X, ok = triangulate(self.camera, inverse_matrix(T0), inverse_matrix(T1), res.uv0, res.uv1)
        r0, r1 = X - T0[:3, 3], X - T1[:3, 3]
        cosang = (r0 * r1).sum(1) / np.maximum(np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1), 1e-12)
        ok &= np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))) >= self.o.standby_min_parallax
        return X[ok], res.uv1[ok]

    def standby_baseline(self, res: TwoViewResult, T_w_cur: np.ndarray) -> float | None:
        """Map units to scale the pending standby map's baseline to, or None: the swap is off.

        The motion tracked since the anchor, unless there is a depth at the first frame and the
        two scales (tracked map units per two-view unit; :meth:`depth_scale`) differ by more
        than ``standby_max_scale_ratio``. Then either the track drifted in scale (KITTI 07 with
        the shipped DSN: x0.47 while the car slowed) and the depth's scale is taken, provided
        the two-view structure agrees with the depth in shape (log-ratio MAD at most
        ``standby_max_depth_mad``), or the two-view solution is poor (low parallax in fast
        forward motion: MAD 0.7-0.9 on the synthetic highway) and the swap is off. Without
        depth: always the tracked motion (the monocular standby, unchanged)."""
        baseline = float(np.linalg.norm((inverse_matrix(self.anchor) @ T_w_cur)[:3, 3]))
        o = self.o
        if self._depth0 is None or o.standby_max_scale_ratio <= 0:
            return baseline
        unit = float(np.linalg.norm(res.T_1_0[:3, 3]))
        fit = self.depth_scale(self._depth0, res.uv0, res.points0[:, 2])
        if fit is None or unit < 1e-9:
            return baseline
        s_d, mad = fit
        if baseline > 1e-9 and abs(np.log(baseline / unit / s_d)) <= np.log(o.standby_max_scale_ratio):
            return baseline
        return s_d * unit if mad <= o.standby_max_depth_mad else None

    def from_depth(self, map_: Map, index: int, T_w_c, pyr, depth: DepthMap | None) -> LastFrame | None:
        """Metric map at this frame from the depth, written into the empty ``map_``.

        Returns
        -------
        The new map's first frame as the tracking reference, or None (no depth, too few
        corners with a valid depth).
        """
        o = self.o
        if depth is None:
            return None
        uv, d, s = init_from_depth(pyr, depth, self.camera, o)
        if len(uv) < o.quality_min_good:
            return None
        d_med, d_min = float(np.median(d)), float(np.min(d))
        kf = Keyframe(index, T_w_c.copy(), pyr, set(), d_med, d_min)
        map_.add_keyframe(kf)
        pids = self.mapper.add_depth_points(map_, kf, pyr, depth, None)
        uv = np.array([map_.points[p].obs[kf.id][0] for p in pids]).reshape(-1, 2)
        self.mapper.add_seeds(map_, kf, pyr, depth, uv)
        return LastFrame(index, T_w_c.copy(), pyr, uv, np.array(pids, np.int64))

    def recover_between(self, res: TwoViewResult, points_w: np.ndarray, T_w0: np.ndarray,
                        T_w1: np.ndarray, i0: int, i1: int) -> list[tuple[int, np.ndarray, int]]:
        """Poses of the frames tracked between the two views of ``res`` (``res.between``), which had
        none while the map was awaited: each by the robust motion-only optimisation on its KLT
        positions of the new map's points ``points_w`` (N, 3), started from the pose interpolated
        between ``T_w0`` (frame ``i0``) and ``T_w1`` (frame ``i1``). Returns ``(index, T_w_c,
        inliers)`` per frame whose optimisation kept at least ``quality_min_tracked`` inliers."""
        out = []
        D = inverse_matrix(T_w0) @ T_w1
        phi, t = so3_log(D[:3, :3]), D[:3, 3]
        lev = np.zeros(len(points_w), np.int64)
        for index, uv in res.between:
            a = (index - i0) / max(i1 - i0, 1)
            G = np.eye(4)
            G[:3, :3], G[:3, 3] = so3_exp(a * phi), a * t
            pr = self.tracker.optimise_pose(T_w0 @ G, points_w, uv, lev)
            n = int(pr.inliers.sum())
            if n >= self.o.quality_min_tracked and np.all(np.isfinite(pr.T_c_w)):
                out.append((int(index), inverse_matrix(nearest_rigid(pr.T_c_w)), n))
        return out

    def two_view_map(self, map_: Map, res: TwoViewResult, index: int, pyr, T_w0, baseline,
                     depth1: DepthMap | None = None,
                     recover: bool = False) -> tuple[LastFrame, int, list[tuple[int, np.ndarray, int]]]:
        """Build a map in the empty ``map_`` from a two-view result anchored at ``T_w0`` (4, 4).

        ``baseline`` (or None) rescales it so the distance between its two keyframes is that many
        map units. With a depth at the first frame (:meth:`start`) the keyframes' seeds start from
        the depth (``depth1``: the second frame's). Returns the second frame as the tracking
        reference, the pose optimisation's inlier count there and, with ``recover``, the poses of
        the frames between the two views (:meth:`recover_between`; else ``[]``); the attempt is over.
        """
        T_1_0 = res.T_1_0.copy()
        pts0 = res.points0.copy()
        if baseline is not None and baseline > 0:
            s = baseline / max(float(np.linalg.norm(T_1_0[:3, 3])), 1e-9)
            T_1_0[:3, 3] *= s
            pts0 *= s
        T_w1 = T_w0 @ inverse_matrix(T_1_0)
        kf0 = Keyframe(self.two_view.first_index, T_w0.copy(), self._pyr0, set(),
                       float(np.median(pts0[:, 2])), float(np.min(pts0[:, 2])))
        map_.add_keyframe(kf0)
        pids = []
        for pw, u0 in zip(transform_points(T_w0, pts0), res.uv0):
            pt = map_.new_point(pw)
            map_.add_observation(pt.id, kf0.id, u0, 0)
            pids.append(pt.id)
        pids = np.array(pids, np.int64)
        pr = self.tracker.optimise_pose(T_w1, map_.positions(pids), res.uv1, np.zeros(len(pids), np.int64))
        d_med, d_min = scene_depth(map_, T_w1, pids)
        kf1 = Keyframe(index, T_w1.copy(), pyr, set(), d_med, d_min)
        map_.add_keyframe(kf1)
        for p, u1 in zip(pids, res.uv1):
            map_.add_observation(int(p), kf1.id, u1, 0)
        if self._depth0 is not None:
            self.mapper.add_seeds(map_, kf0, self._pyr0, self._depth0, res.uv0, pids)
            if depth1 is not None:
                self.mapper.add_seeds(map_, kf1, pyr, depth1, res.uv1, pids)
        else:
            self.mapper.add_seeds(map_, kf0, self._pyr0, None, res.uv0, pids)
            self.mapper.add_seeds(map_, kf1, pyr, None, res.uv1, pids)
        between = (self.recover_between(res, map_.positions(pids), T_w0, T_w1, self.two_view.first_index, index)
                   if recover else [])
        self._pyr0 = None
        self._depth0 = None
        self.two_view.reset()
        return LastFrame(index, T_w1.copy(), pyr, res.uv1, pids), int(pr.inliers.sum()), between
