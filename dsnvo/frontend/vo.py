"""Semi-direct monocular visual odometry with depth-prior seeds (SVO + CNN-SVO): the façade.

:meth:`SemiDirectVO.process` follows SVO's ``FrameHandlerMono::processFrame`` (Forster et al., ICRA
2014): tracking (:mod:`.tracking`: sparse image alignment, map reprojection, pose optimisation),
then mapping (:mod:`.mapping`: keyframe selection, new seeds, depth-filter updates, converged seeds
become map points). Seeds start from the predicted depth (CNN-SVO, Loo et al. 2019). What happens to
a frame depends on the state of :mod:`.state` (START, INITIALIZING, TRACKING, RELOCALIZING); each
handler below reports one :class:`~.state.Event` and the transition table alone moves the state.

On loss it relocalises against recent keyframes (:mod:`.relocalizer`) from a constant-velocity
prior; when that fails it starts a new map (:mod:`.first_map`: at once from the depth, or by a new
two-view initialisation without depth) while the trajectory continues from the predicted pose; an
unusable frame (black, saturated) is LOST without dropping the map. A two-view initialisation runs
in standby while tracking is weak, and its map replaces the weak one (scaled to the motion measured
meanwhile, checked against the depth when there is one) before the old one is lost. It never raises
on bad tracking; only malformed input raises :class:`DataError`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DataError
from dsnvo.core.lie import inverse_matrix, nearest_rigid
from dsnvo.core.types import Frame, TrackStatus

from .ba_export import apply_result, map_problem
from .base import DepthInput, FrameResult, LazyDepth, resolve_depth
from .depth_correction import CorrectionOptions, RangeCorrection
from .features import detect_features, grid_size_for
from .first_map import MapInitialiser
from .ground_scale import HeightScale
from .map import Map
from .map_scale import height_scale_step, observe_range
from .mapping import Mapper
from .options import FrontendOptions
from .pyramid import build_pyramid
from .relocalizer import relocalise
from .state import Event, StateMachine, VOState
from .tracking import LastFrame, Tracker

__all__ = ["SemiDirectVO", "FrameResult"]


class SemiDirectVO:
    """The semi-direct front end (a :class:`~dsnvo.frontend.base.FrontEnd`). ``process`` one frame at a time, in order.

    Parameters
    ----------
    camera : the pinhole camera of the frames.
    options : :class:`FrontendOptions` (defaults when None).
    seed : seed of every random choice of the front end (the two-view
        initialisation's RANSAC order; 0 = detection order): the caller's run seed.

    Attributes
    ----------
    map : the current :class:`~.map.Map`. last : the last tracked frame (:class:`~.tracking.LastFrame`).
    T_w_last : (4, 4) last output pose (also of dropped / lost frames), None before the first frame.
    velocity : (4, 4) ``T_prev_last`` of the last two tracked output poses.
    n_maps : maps made so far. machine : the :class:`~.state.StateMachine`.
    """

    lazy_depth = True

    def __init__(self, camera: PinholeCamera, options: FrontendOptions | None = None, seed: int = 0):
        self.camera = camera
        self.o = options if options is not None else FrontendOptions()
        self.o.validate()
        if self.o.grid_size == 0:
            self.o = dataclasses.replace(self.o, grid_size=grid_size_for(self.o, camera.width, camera.height))
        self.seed = int(seed)
        self.map = Map(self.o.kf_window)
        self.tracker = Tracker(camera, self.o)
        self.mapper = Mapper(camera, self.o)
        self.initialiser = MapInitialiser(camera, self.o, self.mapper, self.tracker, seed=self.seed)
        self.machine = StateMachine()
        self.last: LastFrame | None = None
        self.T_w_last: np.ndarray | None = None
        self.velocity = np.eye(4)
        self._last_tracked = False
        self.n_last_inliers = 0
        self.n_maps = 0
        self._two_view_gave_up = False  # first_map = two_view: the attempt failed, map from depth
        self._old_points: list[np.ndarray] = []
        self._old_kf_poses: dict[int, np.ndarray] = {}
        self._old_kf_rescaled: dict[int, float] = {}
        #: the camera-height scale filter (:mod:`.ground_scale`), None when ``camera_height`` <= 0
        self.height = HeightScale(self.o.camera_height, self.o) if self.o.camera_height > 0 else None
        self.held_poses: list[tuple[int, np.ndarray]] = []  # (index, T_w_c) output before the scale settled
        #: the online range correction of the network's depth (:mod:`.depth_correction`), None when off
        self.correction = RangeCorrection(self.o.stage(CorrectionOptions)) if self.o.depth_correction else None
        #: optional callable: the next Frame if the pipeline's read-ahead has it, else None; the
        #: standby's KLT into that frame then starts as soon as this frame's tracks are known
        self.peek_next = None

    def __getstate__(self):  # resume snapshots: the read-ahead hook is the run's, not the state's
        return {**self.__dict__, "peek_next": None}

    @property
    def df(self):
        """The depth filter of the current map (:class:`~.depth_filter.DepthFilter`)."""
        return self.mapper.df

    @property
    def state(self) -> VOState:
        """The current :class:`~.state.VOState`."""
        return self.machine.state

    # ---------------------------------------------------------------- public API
    def process(self, frame: Frame, depth: DepthInput) -> FrameResult:
        """Track one frame (SVO processFrame) and update the map; never raises on tracking failure.

        Parameters
        ----------
        frame : the grey image (H, W) with its index and timestamp.
        depth : a :class:`DepthMap`, None (no depth source), or a zero-argument callable
            returning ``DepthMap | None``, called at most once and only where the depth is
            consumed (keyframe seeds, new maps, initialisation); the result is the same as
            passing its value directly.

        Returns
        -------
        The frame's :class:`FrameResult`.
        """
        img = np.asarray(frame.image)
        if img.ndim != 2 or img.shape != (self.camera.height, self.camera.width):
            raise DataError(
                f"frame {frame.index}: image shape {img.shape} does not match the camera "
                f"({self.camera.height}, {self.camera.width})"
            )
        if depth is not None:
            # the depth of later frames is in the map's corrected scale (camera height)
            cor = self.correction
            depth = LazyDepth(depth, img.shape, frame.index, self.depth_scale,
                              cor.factor if cor is not None and cor.active else None)
            if not depth.is_callable:
                depth.get()  # a given map is checked at once
        tm: dict[str, float] = {}
        t = time.perf_counter()
        pyr = build_pyramid(img, self.o.n_pyr_levels)
        tm["pyramid"] = time.perf_counter() - t
        ini = self.initialiser
        if ini.two_view.started and (ini.standby or not self.machine.has_map):
            ini.two_view.prefetch(pyr[0], frame.index)  # its KLT runs while the frame is tracked
        if self.machine.has_map:
            res, event = self._track(frame, pyr, depth, tm)
        else:
            res, event = self._initialise(frame, pyr, depth, tm)
        self.machine.fire(event)
        if res.recovered and self.held_poses:  # held frames whose pose the first map recovered
            got = {int(i): T for i, T, _ in res.recovered}
            self.held_poses = [(i, got.get(i, T)) for i, T in self.held_poses]
        if res.is_keyframe and self.height is not None and self.machine.has_map:
            t = time.perf_counter()
            height_scale_step(self, res, depth is not None)
            res.timings["height"] = time.perf_counter() - t
        if res.is_keyframe and self.correction is not None and depth is not None and self.machine.has_map:
            observe_range(self, res.index)
        if not np.all(np.isfinite(res.T_w_c)):  # never hand out a broken pose
            res.T_w_c, res.status = self._predict(), TrackStatus.LOST
        res.T_w_c = nearest_rigid(res.T_w_c)
        if self.T_w_last is not None and res.status.tracked and self._last_tracked:
            self.velocity = nearest_rigid(inverse_matrix(self.T_w_last) @ res.T_w_c)
        self._last_tracked = res.status.tracked
        self.T_w_last = res.T_w_c.copy()
        if self.scale_pending:
            self.held_poses.append((res.index, res.T_w_c.copy()))
        return res

    @property
    def scale_correction(self) -> float:
        """The camera-height scale correction applied so far (1: none, or the scale is off)."""
        return 1.0 if self.height is None else float(self.height.total)

    @property
    def depth_scale(self) -> float:
        """The factor the provider's depth is multiplied by to enter the map (its units per provider metre)."""
        return self.scale_correction if self.o.height_scale_depth else 1.0

    @property
    def scale_pending(self) -> bool:
        """True while the camera-height scale has not settled (and at most ``height_hold_frames``
        frames have been held): the caller holds this frame's output until a later
        :attr:`FrameResult.rescaled` gives its pose in the settled scale."""
        return (self.height is not None and not self.height.settled
                and len(self.held_poses) < self.o.height_hold_frames)

    @property
    def recoverable_from(self) -> int | None:
        """First frame index of the pending two-view attempt whose later frames get their pose once
        its map is made (:attr:`FrameResult.recovered`); None when no frame can be recovered (a map
        is tracked, no attempt is pending, or ``init_recover_poses`` is off)."""
        tv = self.initialiser.two_view
        if not self.o.init_recover_poses or self.machine.has_map or not tv.started:
            return None
        return tv.first_index

    def process_dropped(self, index: int, timestamp: float) -> FrameResult:
        """A frame that could not be read: pose from constant velocity, status DROPPED."""
        T = np.eye(4) if self.T_w_last is None else self.T_w_last @ self.velocity
        self.T_w_last = T.copy()
        self.machine.fire(Event.DROPPED)
        return FrameResult(int(index), float(timestamp), T, TrackStatus.DROPPED, 0, False, {})

    def map_points(self) -> np.ndarray:
        """(N, 3) converged map points (world), of every map of the run."""
        return np.concatenate(self._old_points + [self.map.all_points()], axis=0)

    def keyframe_poses(self) -> dict[int, np.ndarray]:
        """Frame index -> (4, 4) ``T_w_c`` of every keyframe of the run."""
        out = dict(self._old_kf_poses)
        out.update(self.map.all_keyframe_poses())
        return out

    def keyframe_scales(self) -> dict[int, float]:
        """Frame index -> the scale corrections a keyframe took after its own frame was output
        (``Map.kf_rescaled``, of every map; :func:`dsnvo.data.rundir.reanchored_on_keyframes`)."""
        return {**getattr(self, "_old_kf_rescaled", {}), **self.map.kf_rescaled}  # older snapshots: none

    def ba_problem(self, window: int = 10, depth_priors: bool = True, retired: bool = True) -> BAProblem | None:
        """The local-BA window of the current map (:func:`.ba_export.map_problem`)."""
        return map_problem(self.map, self.camera, self.o, window, depth_priors, retired)

    def apply_ba(self, problem: BAProblem, result: BAResult, snapshot_next_pid: int | None = None) -> None:
        """Write refined keyframe poses and points back (:func:`.ba_export.apply_result`) and
        re-anchor the last frame so its pose relative to the newest keyframe is kept."""
        D = apply_result(self.map, problem, result, snapshot_next_pid)
        if D is not None:
            if self.T_w_last is not None:
                self.T_w_last = D @ self.T_w_last
            if self.last is not None:
                self.last.T_w_c = D @ self.last.T_w_c

    # ---------------------------------------------------------------- TRACKING / RELOCALIZING
    def _predict(self) -> np.ndarray:
        return np.eye(4) if self.T_w_last is None else self.T_w_last @ self.velocity

    def _track(self, frame: Frame, pyr, depth, tm) -> tuple[FrameResult, Event]:
        """Track against the map; relocalise on failure; then mapping. Events: TRACKED,
        RELOCALIZED, MAP_REPLACED (standby), or those of :meth:`_lost`."""
        o = self.o
        T_pred = self._predict()
        T_opt, m, pr = self.tracker.track(self.map, self.last, pyr, T_pred, tm)
        n_inl = 0 if pr is None else int(pr.inliers.sum())
        event = Event.TRACKED
        failed = n_inl < o.quality_min_tracked
        # After a loss the coasted prediction may be far off (the camera jumped, or stood still):
        # a weak track from it may be a false one on a few chance matches, so relocalisation
        # is tried as well and the one with more inliers wins.
        doubtful = self.machine.state is VOState.RELOCALIZING and n_inl < o.quality_min_good
        if failed or doubtful:
            t = time.perf_counter()
            T_rel, m_rel, pr_rel = relocalise(self.tracker, self.map, pyr, T_pred, self.T_w_last)
            tm["reloc"] = time.perf_counter() - t
            if T_rel is not None and (failed or int(pr_rel.inliers.sum()) > n_inl):
                T_opt, m, pr, n_inl = T_rel, m_rel, pr_rel, int(pr_rel.inliers.sum())
                event = Event.RELOCALIZED
            elif failed:
                return self._lost(frame, pyr, depth, T_pred, tm)
        if event is Event.RELOCALIZED:
            status = TrackStatus.RELOCALIZED
        else:
            status = self.tracker.quality(n_inl, self.n_last_inliers)
        T_w_cur = T_opt
        inl = pr.inliers
        pid, uv, lev = m.pid[inl], m.uv[inl], m.level[inl]
        for p in pid:
            self.map.points[int(p)].n_found += 1
        if o.mono_standby_init and (depth is None or o.standby_with_depth == "always"):
            done, done_event = self._standby(frame, pyr, T_w_cur, n_inl, tm, status, depth, (pid, uv, lev))
            if done is not None:
                return done, done_event
        t = time.perf_counter()
        self.tracker.optimise_structure(self.map, frame.index, T_w_cur, pid, uv, lev)
        tm["structure"] = time.perf_counter() - t
        t = time.perf_counter()
        is_kf = self.mapper.need_keyframe(self.map, None if self.last is None else self.last.index, T_w_cur, pid, n_inl)
        if is_kf:
            direct = o.weak_depth_points and depth is not None and status != TrackStatus.GOOD
            self.mapper.add_keyframe(self.map, frame.index, T_w_cur, pyr, resolve_depth(depth), pid, uv, lev,
                                     direct, status)
        else:
            self.mapper.update_seeds(self.map, pyr, T_w_cur, status)
        tm["mapping"] = time.perf_counter() - t
        self.last = LastFrame(frame.index, T_w_cur, pyr, uv, pid)
        self.n_last_inliers = n_inl
        return FrameResult(frame.index, frame.timestamp, T_w_cur, status, n_inl, is_kf, tm), event

    def _standby(self, frame, pyr, T_w_cur, n_inl, tm, status, depth, tracked) -> tuple[FrameResult | None, Event | None]:
        """Once fewer than ``mono_standby_below`` features are tracked, a two-view
        initialisation runs alongside; when it succeeds while tracking is still weak, the map is
        replaced by the new one, scaled so that its baseline equals the motion the old map measured
        over the same frames (no frame is lost). A success while tracking is good is discarded.
        With a depth source (``standby_with_depth``) the new map's seeds start from the depth
        and its scale is checked against the depth (:meth:`MapInitialiser.standby_baseline`).
        ``tracked``: the frame's inlier features (point ids, level-0 pixels, levels). Returns the frame's result and event when
        the standby finished at this frame (points joined the map: TRACKED; the map was replaced:
        MAP_REPLACED), else ``(None, None)``."""
        t = time.perf_counter()
        ini, tv = self.initialiser, self.initialiser.two_view
        out = event = None
        if not tv.started:
            if n_inl < self.o.mono_standby_below and ini.start(frame.index, pyr, resolve_depth(depth)):
                ini.anchor = T_w_cur.copy()
                ini.standby = True
        elif ini.standby:
            points = self.o.mono_standby_mode == "points"  # ("auto" unresolved: "swap")
            # "points" knows the poses: no two-view solution unless a swap is due
            res = tv.add_frame(pyr[0], frame.index, solve=not points)
            if res is None:
                if not tv.started or tv.n_frames > self.o.init_max_frames:
                    tv.reset()
                    ini.standby = False
            elif n_inl >= self.o.mono_standby_below:
                tv.reset()
                ini.standby = False
            elif points and (
                    (out := self._standby_points(frame, pyr, T_w_cur, res, status, depth, tm, tracked)) is not None
                    or n_inl >= self.o.mono_standby_swap_below):
                event = Event.TRACKED  # points joined the map, or tracking is not weak enough to give the map up
            elif points and (res := tv.solve()) is None:
                pass  # no two-view solution to swap to: the tracks go on
            elif (baseline := ini.standby_baseline(res, T_w_cur)) is None:
                tv.reset()
                ini.standby = False
            else:
                t_init = time.perf_counter()
                anchor = ini.anchor
                self._retire_map()
                last, n_inl1, _ = ini.two_view_map(self.map, res, frame.index, pyr, anchor, baseline,
                                                   resolve_depth(depth))
                self._new_map(last, n_inl1)
                ini.standby = False
                tm["init"] = time.perf_counter() - t_init
                out = FrameResult(frame.index, frame.timestamp, last.T_w_c.copy(), status, len(last.pid), True, tm)
                event = Event.MAP_REPLACED
        if tv.started and ini.standby:
            self._prefetch_next()
        # the new map (init) and the standby points' keyframe (mapping) are timed on their own
        tm["standby"] = time.perf_counter() - t - tm.get("init", 0.0) - tm.get("mapping", 0.0)
        return out, event

    def _prefetch_next(self) -> None:
        """Start the pending attempt's KLT into the next frame now, if the read-ahead has it (see
        ``peek_next``): it then overlaps the rest of this frame too; ``process`` of that frame finds it
        running and :meth:`TwoViewInitialiser.add_frame` takes the same result as the inline call."""
        nxt = self.peek_next() if getattr(self, "peek_next", None) is not None else None
        if not isinstance(nxt, Frame):
            return
        img = nxt.image  # prefetch takes it as 8-bit, as it would that frame's pyramid level 0
        if img.dtype != np.uint8:
            img = np.asarray(img, dtype=np.float32)  # the level-0 values of a non-8-bit image
        if img.shape == (self.camera.height, self.camera.width):
            self.initialiser.two_view.prefetch(img, nxt.index)

    def _standby_points(self, frame, pyr, T_w_cur, res, status, depth, tm, tracked) -> FrameResult | None:
        """``mono_standby_mode = points``: the standby's tracks, triangulated with the tracked poses,
        join the map at a new keyframe here (:meth:`MapInitialiser.standby_points`); the frame's
        result, or None when too few triangulations pass (the attempt goes on with the next frame)."""
        ini = self.initialiser
        X, uv_new = ini.standby_points(res, T_w_cur)
        if len(X) < self.o.standby_min_points:  # too little parallax yet: the tracks go on
            if ini.two_view.n_frames > self.o.init_max_frames:
                ini.two_view.reset()
                ini.standby = False
            return None
        ini.two_view.reset()
        ini.standby = False
        pid, uv, lev = tracked
        t = time.perf_counter()
        self.mapper.add_keyframe(self.map, frame.index, T_w_cur, pyr, resolve_depth(depth), pid, uv, lev,
                                 False, status, extra=(X, uv_new))
        tm["mapping"] = time.perf_counter() - t
        self.last = LastFrame(frame.index, T_w_cur, pyr, np.concatenate([uv, uv_new]),
                              np.concatenate([pid, self.mapper.extra_pids]))
        self.n_last_inliers = len(pid) + len(X)
        return FrameResult(frame.index, frame.timestamp, T_w_cur, status, len(pid), True, tm)

    def _lost(self, frame, pyr, depth, T_pred, tm) -> tuple[FrameResult, Event]:
        """Tracking and relocalisation failed. An unusable frame (too few corners: black,
        saturated) or, without depth, the first ``reloc_max_frames`` failures keep the map
        (LOST_KEEP_MAP: the next frames relocalise against it); otherwise the map is retired
        and a new one starts here from the depth (MAP_STARTED) or by a new two-view
        initialisation (MAP_LOST)."""
        t = time.perf_counter()
        o = self.o
        usable = len(detect_features(pyr[0], o.grid_size, o.fast_threshold, border=o.feature_patch_size)[0]) >= o.quality_min_good
        if self.machine.n_failed < o.reloc_max_frames and (not usable or depth is None):
            tm["init"] = time.perf_counter() - t
            return FrameResult(frame.index, frame.timestamp, T_pred, TrackStatus.LOST, 0, False, tm), Event.LOST_KEEP_MAP
        self._retire_map()
        if depth is not None and self._map_from_depth(frame.index, T_pred, pyr, depth):
            tm["init"] = time.perf_counter() - t
            return (FrameResult(frame.index, frame.timestamp, T_pred, TrackStatus.NEW_MAP, self.n_last_inliers, True, tm),
                    Event.MAP_STARTED)
        # monocular: a new two-view initialisation starts here, the trajectory coasts meanwhile
        ini = self.initialiser
        ini.standby = False
        ini.anchor = T_pred.copy()
        ini.step = float(np.linalg.norm(self.velocity[:3, 3]))
        ini.two_view.reset()
        ini.start(frame.index, pyr)
        tm["init"] = time.perf_counter() - t
        return FrameResult(frame.index, frame.timestamp, T_pred, TrackStatus.LOST, 0, False, tm), Event.MAP_LOST

    # ---------------------------------------------------------------- START / INITIALIZING
    def _retire_map(self) -> None:
        """Keep the current map's points and keyframe poses for the outputs and start an empty one."""
        self._old_points.append(self.map.all_points())
        self._old_kf_poses.update(self.map.all_keyframe_poses())
        self._old_kf_rescaled.update(self.map.kf_rescaled)
        self.map = Map(self.o.kf_window)
        self.df.clear()
        self.last = None

    def _new_map(self, last: LastFrame, n_inliers: int) -> None:
        """A map was made (its first tracking reference ``last``)."""
        self.last = last
        self.n_maps += 1
        self.n_last_inliers = n_inliers

    def _map_from_depth(self, index, T_w_c, pyr, depth) -> int:
        """Metric map at this frame from the depth; the number of points (0 = failed)."""
        last = self.initialiser.from_depth(self.map, index, T_w_c, pyr, resolve_depth(depth))
        if last is None:
            return 0
        self._new_map(last, len(last.uv))
        return len(last.uv)

    def _initialise(self, frame: Frame, pyr, depth, tm) -> tuple[FrameResult, Event]:
        """No map: make one from the depth, or advance the two-view initialisation. Events:
        MAP_STARTED or NO_MAP. A map made at the run's first frame is INIT, later ones NEW_MAP
        (the first two-view map and the depth map after a failed first two-view attempt are INIT too)."""
        t = time.perf_counter()
        first = self.machine.state is VOState.START
        T_here = np.eye(4) if first else self._predict()
        idx, ts = frame.index, frame.timestamp
        if depth is not None and self.n_maps == 0 and self.o.first_map == "two_view" and not self._two_view_gave_up:
            return self._two_view_init(frame, pyr, depth, T_here, first, t, tm)
        if depth is not None:
            if not first:
                self._retire_map()
            if self._map_from_depth(idx, T_here, pyr, depth):
                tm["init"] = time.perf_counter() - t
                st = TrackStatus.INIT if first or (self.n_maps == 1 and self._two_view_gave_up) else TrackStatus.NEW_MAP
                return FrameResult(idx, ts, T_here, st, self.n_last_inliers, True, tm), Event.MAP_STARTED
            tm["init"] = time.perf_counter() - t
            st = TrackStatus.INITIALIZING if first else TrackStatus.LOST
            return FrameResult(idx, ts, T_here, st, 0, False, tm), Event.NO_MAP
        return self._two_view_init(frame, pyr, None, T_here, first, t, tm)

    def _two_view_init(self, frame: Frame, pyr, depth, T_here, first: bool, t: float, tm) -> tuple[FrameResult, Event]:
        """One frame of the two-view initialisation. Without depth the map keeps the previous
        map's scale (the baseline is the distance coasted meanwhile); with depth (``first_map =
        two_view``) its scale and seeds come from the depth, and an attempt that gives up
        (``init_max_frames``) or finds too few near points hands over to a map from depth."""
        idx, ts = frame.index, frame.timestamp
        ini, tv = self.initialiser, self.initialiser.two_view
        with_depth = depth is not None
        if not tv.started:
            if first:
                ini.step = 0.0
            ini.anchor = np.eye(4) if first else T_here.copy()
            ini.start(idx, pyr, resolve_depth(depth) if with_depth else None)
            tm["init"] = time.perf_counter() - t
            return FrameResult(idx, ts, T_here, TrackStatus.INIT if first else TrackStatus.LOST, 0, False, tm), Event.NO_MAP
        res = tv.add_frame(pyr[0], idx)
        baseline = None
        if res is not None and with_depth:
            baseline = ini.depth_baseline(res, depth)
        if res is None or (with_depth and baseline is None):
            if tv.n_frames > self.o.init_max_frames or not tv.started or res is not None:
                tv.reset()
                if with_depth:  # the depth's own map from the next frame on
                    self._two_view_gave_up = True
                else:
                    ini.anchor = T_here.copy()
                    ini.start(idx, pyr)
            tm["init"] = time.perf_counter() - t
            # Before the first map the pose of this frame is unknown (the anchor is the origin).
            st = TrackStatus.INITIALIZING if self.n_maps == 0 else TrackStatus.LOST
            return FrameResult(idx, ts, T_here, st, 0, False, tm), Event.NO_MAP
        if not with_depth:
            baseline = ini.step * max(idx - tv.first_index, 1) if ini.step > 0 else None
        last, n_inl, between = ini.two_view_map(self.map, res, idx, pyr, ini.anchor, baseline,
                                                resolve_depth(depth) if with_depth else None,
                                                recover=self.o.init_recover_poses)
        self._new_map(last, n_inl)
        tm["init"] = time.perf_counter() - t
        st = TrackStatus.INIT if self.n_maps == 1 else TrackStatus.NEW_MAP
        out = FrameResult(idx, ts, last.T_w_c.copy(), st, len(last.pid), True, tm)
        out.recovered = between
        return out, Event.MAP_STARTED
