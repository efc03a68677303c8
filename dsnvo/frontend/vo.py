"""Semi-direct monocular visual odometry with depth-prior seeds (SVO + CNN-SVO).

:meth:`SemiDirectVO.process` follows SVO's ``FrameHandlerMono::processFrame``
(Forster et al., ICRA 2014): sparse image alignment against the last frame
(sec. IV-A), map reprojection and feature alignment (IV-B), motion-only pose
optimisation and structure refinement (IV-C), then mapping: keyframe
selection, new seeds, depth-filter updates, converged seeds become map points
(sec. V). Seeds start from the predicted depth (CNN-SVO, Loo et al. 2019).
On loss it relocalises against recent keyframes from a constant-velocity
prior; when that fails it starts a new map (at once from the depth, or by a
new two-view initialisation without depth) while the trajectory continues
from the predicted pose; an unusable frame (black, saturated) is LOST without
dropping the map. Without depth, a two-view initialisation runs in standby
while tracking is weak, and its map replaces the weak one (scaled to the
motion measured meanwhile) before the old one is lost. It never raises on bad
tracking; only malformed input raises :class:`DataError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DataError
from dsnvo.core.types import DepthMap, Frame, TrackStatus

from .depth_filter import DepthFilter, prior_sigma_from_range
from .features import detect_corners, detect_features
from .initializer import TwoViewInitializer, init_from_depth, sample_depth
from .map import DepthPrior, Keyframe, Map, inv_T, rigid, transform
from .options import FrontendOptions
from .pose_optimizer import optimize_points, optimize_pose
from .pyramid import build_pyramid
from .reprojector import reproject_and_match
from .sparse_align import sparse_align


@dataclass
class FrameResult:
    """Output of one frame.

    T_w_c : (4, 4) camera-to-world pose (metres with depth, map units without).
    n_tracked : inlier features after pose optimisation.
    timings : seconds per stage that ran: ``pyramid``, ``align`` (sparse image
        alignment), ``reproject+pose`` (reprojection, feature alignment, pose
        optimisation), ``reloc``, ``standby`` (monocular standby initialisation),
        ``structure``, ``mapping`` (keyframe, seeds, depth filter), ``init``.
    """

    index: int
    timestamp: float
    T_w_c: np.ndarray
    status: TrackStatus
    n_tracked: int
    is_keyframe: bool
    timings: dict[str, float] = field(default_factory=dict)


class _LazyDepth:
    """The depth of one frame, computed on first use (``process`` may be given a callable).

    The front end asks for the depth only where it consumes it: a new keyframe's
    seeds (and their BA depth priors), a new map, the initialisation. Whether a
    depth source exists at all (``depth is None`` or not) decides the mode
    (monocular standby initialisation, new maps from depth) without computing it.
    """

    __slots__ = ("_src", "_value", "_done", "_shape", "_index")

    def __init__(self, src, shape, index):
        self._src, self._shape, self._index = src, shape, index
        self._done = not callable(src)
        self._value = None if callable(src) else src

    def get(self) -> DepthMap | None:
        if not self._done:
            self._value = self._src()
            self._done = True
        d = self._value
        if d is not None and d.shape != self._shape:
            raise DataError(f"frame {self._index}: depth shape {d.shape} does not match the image {self._shape}")
        return d


def _resolve(depth) -> DepthMap | None:
    return depth.get() if isinstance(depth, _LazyDepth) else depth


@dataclass
class _LastFrame:
    """The last tracked frame: reference of sparse image alignment."""

    index: int
    T_w_c: np.ndarray
    pyr: list
    uv: np.ndarray  #: (N, 2) level-0 pixels of its matched features
    pid: np.ndarray  #: (N,) their point ids


class SemiDirectVO:
    """The front end. ``process`` one frame at a time, in order."""

    def __init__(self, camera: PinholeCamera, options: FrontendOptions | None = None):
        self.camera = camera
        self.o = options if options is not None else FrontendOptions()
        self.o.validate()
        self.map = Map(self.o.kf_window)
        self.df = DepthFilter(camera, self.o)
        self.init = TwoViewInitializer(camera, self.o)
        self._init_pyr: list | None = None
        self._init_anchor = np.eye(4)
        self._init_status = TrackStatus.INIT
        self._init_step = 0.0  # metres per frame to give a re-initialised mono map
        self.tracking = False
        self.last: _LastFrame | None = None
        self.T_w_last: np.ndarray | None = None  # last output pose (also dropped / lost frames)
        self.velocity = np.eye(4)  # T_prev_last of the last two tracked output poses
        self._last_tracked = False
        self.n_last_inliers = 0
        self.n_maps = 0
        self._standby = False  # a two-view initialisation runs alongside weak tracking
        self._n_failed = 0  # consecutive frames that neither tracked nor relocalised
        self._old_points: list[np.ndarray] = []
        self._old_kf_poses: dict[int, np.ndarray] = {}

    # ---------------------------------------------------------------- public API
    def process(self, frame: Frame, depth) -> FrameResult:
        """Track one frame (SVO processFrame) and update the map; never raises on tracking failure.

        depth : a :class:`DepthMap`, None (no depth source), or a zero-argument callable
            returning ``DepthMap | None``, called at most once and only where the depth is
            consumed (keyframe seeds, new maps, initialisation); the result is the same as
            passing its value directly.
        """
        img = np.asarray(frame.image)
        if img.ndim != 2 or img.shape != (self.camera.height, self.camera.width):
            raise DataError(
                f"frame {frame.index}: image shape {img.shape} does not match the camera "
                f"({self.camera.height}, {self.camera.width})"
            )
        if depth is not None:
            depth = _LazyDepth(depth, img.shape, frame.index)
            if not callable(depth._src):
                depth.get()  # a given map is checked at once
        tm: dict[str, float] = {}
        t = time.perf_counter()
        pyr = build_pyramid(img, self.o.n_pyr_levels)
        tm["pyramid"] = time.perf_counter() - t
        if self.tracking:
            res = self._track(frame, pyr, depth, tm)
        else:
            res = self._initialise(frame, pyr, depth, tm)
        if not np.all(np.isfinite(res.T_w_c)):  # never hand out a broken pose
            res.T_w_c, res.status = self._predict(), TrackStatus.LOST
        res.T_w_c = rigid(res.T_w_c)
        if self.T_w_last is not None and res.status.tracked and self._last_tracked:
            self.velocity = rigid(inv_T(self.T_w_last) @ res.T_w_c)
        self._last_tracked = res.status.tracked
        self.T_w_last = res.T_w_c.copy()
        return res

    def process_dropped(self, index: int, timestamp: float) -> FrameResult:
        """A frame that could not be read: pose from constant velocity, status DROPPED."""
        T = np.eye(4) if self.T_w_last is None else self.T_w_last @ self.velocity
        self.T_w_last = T.copy()
        return FrameResult(int(index), float(timestamp), T, TrackStatus.DROPPED, 0, False, {})

    def map_points(self) -> np.ndarray:
        """(N, 3) converged map points (world), of every map of the run."""
        return np.concatenate(self._old_points + [self.map.all_points()], axis=0)

    def keyframe_poses(self) -> dict[int, np.ndarray]:
        """Frame index -> (4, 4) ``T_w_c`` of every keyframe of the run."""
        out = dict(self._old_kf_poses)
        out.update(self.map.all_keyframe_poses())
        return out

    # ---------------------------------------------------------------- tracking
    def _predict(self) -> np.ndarray:
        return np.eye(4) if self.T_w_last is None else self.T_w_last @ self.velocity

    def _align_to(self, ref_T_w_c, ref_pyr, ref_uv, ref_pid, pyr, T_w_init):
        """Sparse alignment of the current image against one reference; returns T_w_cur or None."""
        keep = np.array([int(p) in self.map.points for p in ref_pid], bool) if len(ref_pid) else np.zeros(0, bool)
        if keep.sum() < 6:
            return None
        pts = self.map.positions(ref_pid[keep])
        # SVO: the reference point is ``f_ref * range`` along the observed pixel's bearing, so a
        # point refined off that ray does not bias the photometric residual's geometry
        r = np.linalg.norm(transform(inv_T(ref_T_w_c), pts), axis=1)
        f = self.camera.bearing(ref_uv[keep])
        p_ref = f * (r / np.linalg.norm(f, axis=1))[:, None]
        T_cur_ref0 = inv_T(T_w_init) @ ref_T_w_c
        al = sparse_align(ref_pyr, pyr, self.camera, ref_uv[keep], p_ref, T_cur_ref0, self.o)
        if al.n_used < 6 or not np.all(np.isfinite(al.T_cur_ref)):
            return None
        return rigid(ref_T_w_c @ inv_T(rigid(al.T_cur_ref)))

    def _match_and_optimise(self, pyr, T_w_cur, count_failures: bool = True):
        m = reproject_and_match(pyr, self.camera, T_w_cur, self.map, self.o, count_failures)
        if len(m.pid) < 6:
            return None, m, None
        pos = self.map.positions(m.pid)
        pr = optimize_pose(inv_T(T_w_cur), pos, m.uv, m.level, self.camera, self.o.robust_kernel,
                           self.o.pose_max_iter, self.o.pose_outlier_px, self.o.pose_scale_rule,
                           self.o.pose_fix_scale_iter)
        if not np.all(np.isfinite(pr.T_c_w)):
            return None, m, None
        return inv_T(rigid(pr.T_c_w)), m, pr

    def _track(self, frame: Frame, pyr, depth, tm) -> FrameResult:
        o = self.o
        T_pred = self._predict()
        t = time.perf_counter()
        last = self.last
        T_w_cur = self._align_to(last.T_w_c, last.pyr, last.uv, last.pid, pyr, T_pred)
        if T_w_cur is None:
            T_w_cur = T_pred
        tm["align"] = time.perf_counter() - t
        t = time.perf_counter()
        T_opt, m, pr = self._match_and_optimise(pyr, T_w_cur)
        tm["reproject+pose"] = time.perf_counter() - t
        n_inl = 0 if pr is None else int(pr.inliers.sum())
        status = TrackStatus.GOOD
        if n_inl < o.quality_min_tracked:
            t = time.perf_counter()
            T_rel, m, pr = self._relocalise(pyr, T_pred)
            tm["reloc"] = time.perf_counter() - t
            if T_rel is None:
                return self._start_new_map(frame, pyr, depth, T_pred, tm)
            T_opt, n_inl, status = T_rel, int(pr.inliers.sum()), TrackStatus.RELOCALIZED
        else:
            # SVO / CNN-SVO setTrackingQuality: too few features, or an absolute drop of more
            # than quality_max_drop_fts from the previous frame (optionally a relative drop)
            drop = min(self.n_last_inliers, o.max_features) - n_inl
            if (n_inl < o.quality_min_good or drop > o.quality_max_drop_fts
                    or n_inl < (1.0 - o.quality_max_drop) * self.n_last_inliers):
                status = TrackStatus.WEAK
        T_w_cur = T_opt
        self._n_failed = 0
        if depth is None and o.mono_standby_init:
            swapped = self._standby_init(frame, pyr, T_w_cur, n_inl, tm, status)
            if swapped is not None:
                return swapped
        inl = pr.inliers
        pid, uv, lev = m.pid[inl], m.uv[inl], m.level[inl]
        for p in pid:
            self.map.points[int(p)].n_found += 1
        t = time.perf_counter()
        self._optimise_structure(frame.index, T_w_cur, pid, uv, lev)
        tm["structure"] = time.perf_counter() - t
        t = time.perf_counter()
        is_kf = self._need_keyframe(T_w_cur, pid, n_inl)
        if is_kf:
            direct = o.weak_depth_points and depth is not None and status != TrackStatus.GOOD
            self._add_keyframe(frame.index, T_w_cur, pyr, depth, pid, uv, lev, direct, status)
        else:
            self._absorb(self.df.update(pyr, T_w_cur, self.map.keyframes, rel=self._seed_rel(status)))
        tm["mapping"] = time.perf_counter() - t
        self.last = _LastFrame(frame.index, T_w_cur, pyr, uv, pid)
        self.n_last_inliers = n_inl
        return FrameResult(frame.index, frame.timestamp, T_w_cur, status, n_inl, is_kf, tm)

    def _standby_init(self, frame, pyr, T_w_cur, n_inl, tm, status):
        """Without depth: once fewer than ``mono_standby_below`` features are tracked, a two-view
        initialisation runs alongside; when it succeeds while tracking is still weak, the map is
        replaced by the new one, scaled so that its baseline equals the motion the old map measured
        over the same frames (no frame is lost). A success while tracking is good is discarded."""
        t = time.perf_counter()
        out = None
        if not self.init.started:
            if n_inl < self.o.mono_standby_below and self.init.add_first(frame.index, pyr[0]):
                self._init_pyr = pyr
                self._init_anchor = T_w_cur.copy()
                self._standby = True
        elif self._standby:
            res = self.init.add_frame(pyr[0])
            if res is None:
                if not self.init.started or self.init.n_frames > self.o.init_max_frames:
                    self.init.reset()
                    self._standby = False
            elif n_inl >= self.o.mono_standby_below:
                self.init.reset()
                self._standby = False
            else:
                baseline = float(np.linalg.norm((inv_T(self._init_anchor) @ T_w_cur)[:3, 3]))
                anchor = self._init_anchor
                self._retire_map()
                T_w1, n = self._two_view_map(res, frame.index, pyr, anchor, baseline)
                self._standby = False
                tm["init"] = time.perf_counter() - t
                out = FrameResult(frame.index, frame.timestamp, T_w1, status, n, True, tm)
        tm["standby"] = time.perf_counter() - t
        return out

    def _relocalise(self, pyr, T_pred):
        """Try the recent keyframes with the constant-velocity prior (and zero motion)."""
        o = self.o
        kfs = list(self.map.keyframes.values())[-o.reloc_n_keyframes:][::-1]
        priors = [T_pred] if self.T_w_last is None else [T_pred, self.T_w_last]
        for kf in kfs:
            if kf.pyr is None:
                continue
            pids = np.array(sorted(p for p in kf.point_ids if p in self.map.points), np.int64)
            if len(pids) < 6:
                continue
            uv = np.array([self.map.points[int(p)].obs[kf.id][0] for p in pids])
            for T0 in priors:
                T_w = self._align_to(kf.T_w_c, kf.pyr, uv, pids, pyr, T0)
                if T_w is None:
                    continue
                T_opt, m, pr = self._match_and_optimise(pyr, T_w, count_failures=False)
                if pr is not None and pr.inliers.sum() >= o.quality_min_good:
                    return T_opt, m, pr
        return None, None, None

    def _optimise_structure(self, index: int, T_w_cur, pid, uv, lev) -> None:
        """Refine the least recently refined points from all their keyframe observations and this frame."""
        o = self.o
        if o.structure_n_points <= 0 or len(pid) == 0:
            return
        last = np.array([self.map.points[int(p)].last_structure_frame for p in pid])
        sel = np.lexsort((pid, last))[: o.structure_n_points]
        T_cur_w = inv_T(T_w_cur)
        kf_T = {k: inv_T(kf.T_w_c) for k, kf in self.map.keyframes.items()}
        pts, rows_p, rows_T, rows_uv, rows_l, owners = [], [], [], [], [], []
        for i in sel:
            p = self.map.points[int(pid[i])]
            p.last_structure_frame = index
            obs = [(k, u, l) for k, (u, l) in p.obs.items() if k in kf_T]
            if not obs:
                continue
            j = len(pts)
            pts.append(p.pos)
            owners.append(p)
            for k, u, l in obs:
                rows_p.append(j)
                rows_T.append(kf_T[k])
                rows_uv.append(u)
                rows_l.append(l)
            rows_p.append(j)
            rows_T.append(T_cur_w)
            rows_uv.append(uv[i])
            rows_l.append(lev[i])
        if not pts:
            return
        new = optimize_points(np.array(pts), np.array(rows_p), np.stack(rows_T), np.array(rows_uv),
                              np.array(rows_l), self.camera, o.structure_max_iter)
        for p, q in zip(owners, new):
            p.pos = q

    # ---------------------------------------------------------------- mapping
    def _scene_depth(self, T_w_c, pid) -> tuple[float, float]:
        if len(pid) == 0:
            kf = self.map.last_keyframe
            return (kf.depth_median, kf.depth_min) if kf else (1.0, 0.5)
        z = transform(inv_T(T_w_c), self.map.positions(pid))[:, 2]
        z = z[z > 0]
        if len(z) == 0:
            return 1.0, 0.5
        return float(np.median(z)), float(np.min(z))

    def _need_keyframe(self, T_w_cur, pid, n_inl) -> bool:
        """SVO ``needNewKf``: far (relative to the scene depth) from every nearby keyframe, or few features."""
        o = self.o
        kf_last = self.map.last_keyframe
        if kf_last is None:
            return True
        if n_inl < o.kf_min_tracked and self.last is not None and self.last.index != kf_last.id:
            return True
        d_med, _ = self._scene_depth(T_w_cur, pid)
        T_cur_w = inv_T(T_w_cur)
        for kf in self.map.nearest_keyframes(T_w_cur[:3, 3], o.reproject_n_keyframes):
            rel = np.abs(transform(T_cur_w, kf.centre[None])[0]) / max(d_med, 1e-6)
            if rel[0] < o.kf_min_dist and rel[1] < o.kf_min_dist * 0.8 and rel[2] < o.kf_min_dist * 1.3:
                return False
        return True

    def _add_keyframe(self, index, T_w_c, pyr, depth, pid, uv, lev, direct: bool = False,
                      status: TrackStatus = TrackStatus.GOOD) -> Keyframe:
        """New keyframe: observations of the tracked points, seeds at new corners, backward filtering."""
        o = self.o
        depth = _resolve(depth)
        direct = direct and depth is not None
        d_med, d_min = self._scene_depth(T_w_c, pid)
        kf = Keyframe(index, T_w_c.copy(), pyr, depth, set(), d_med, d_min)
        # the previous frames' seeds see this frame too
        self._absorb(self.df.update(pyr, T_w_c, self.map.keyframes, rel=self._seed_rel(status)))
        self.map.add_keyframe(kf)
        self.df.remove_old(kf.seq)
        for p, u, l in zip(pid, uv, lev):
            self.map.add_observation(int(p), kf.id, u, int(l))
        if direct:
            self._add_depth_points(kf, pyr, depth, uv)
        else:
            self._add_seeds(kf, pyr, depth, uv, pid)
        # backward filtering: update the new seeds from the previous keyframes
        prev = [k for k in self.map.keyframes.values() if k.id != kf.id and k.pyr is not None]
        for k in prev[-o.n_backward_keyframes:][::-1] if o.n_backward_keyframes > 0 else []:
            self._absorb(self.df.update(k.pyr, k.T_w_c, self.map.keyframes, only_kf=kf.id))
        return kf

    def _seed_rel(self, status) -> float:
        """Extra relative convergence threshold while tracking is weak (0 = none, the default)."""
        if status is not None and status != TrackStatus.GOOD:
            return self.o.weak_seed_convergence_rel
        return 0.0

    def _depth_sigma(self, d, s):
        o = self.o
        if s is not None and o.seed_rule == "provider":
            return np.where(np.isfinite(s) & (s > 0), s, prior_sigma_from_range(d, o))
        return prior_sigma_from_range(d, o)

    def _add_depth_points(self, kf: Keyframe, pyr, depth, occupied_uv) -> list[int]:
        """Corners of free cells with valid depth become map points of ``kf`` at once."""
        o = self.o
        uv, _ = detect_corners(pyr, o, occupied=occupied_uv)
        if len(uv) == 0:
            return []
        d, s = sample_depth(depth, uv, o.depth_sample_radius)
        ok = np.isfinite(d) & (d > 0)
        uv, d = uv[ok], d[ok]
        s = None if s is None else s[ok]
        pts_w = transform(kf.T_w_c, self.camera.backproject(uv, d))
        pids = []
        for pw, u, dd, ss in zip(pts_w, uv, d, self._depth_sigma(d, s)):
            pt = self.map.new_point(pw, DepthPrior(kf.id, float(dd), float(ss)))
            self.map.add_observation(pt.id, kf.id, u, 0)
            pids.append(pt.id)
        return pids

    def _add_seeds(self, kf: Keyframe, pyr, depth, occupied_uv, occupied_pid=None) -> None:
        """Seeds at new corners of ``kf``: from the depth, or (no depth) SVO's default prior,
        optionally narrowed to the depth of the nearest tracked features (``none_seed_neighbours``)."""
        o = self.o
        uv_new, _ = detect_corners(pyr, o, occupied=occupied_uv)
        if len(uv_new) == 0:
            return
        if depth is not None:
            d, s = sample_depth(depth, uv_new, o.depth_sample_radius)
            if not o.seeds_without_depth:
                ok = np.isfinite(d)
                uv_new, d, s = uv_new[ok], d[ok], (None if s is None else s[ok])
            self.df.add_seeds(kf.id, kf.seq, uv_new, d, s, kf.depth_median, kf.depth_min, o.seed_rule)
            return
        d = None
        k = o.none_seed_neighbours
        if k > 0 and occupied_pid is not None and len(occupied_pid) >= k:
            keep = np.array([int(p) in self.map.points for p in occupied_pid], bool)
            if keep.sum() >= k:
                z_occ = transform(inv_T(kf.T_w_c), self.map.positions(np.asarray(occupied_pid)[keep]))[:, 2]
                uv_occ = np.asarray(occupied_uv)[keep]
                dist = np.linalg.norm(uv_new[:, None, :] - uv_occ[None], axis=2)
                nn = np.argsort(dist, axis=1)[:, :k]
                d = np.median(z_occ[nn], axis=1)
                near = np.take_along_axis(dist, nn, axis=1).max(axis=1) < 3 * o.grid_size
                d = np.where(near & (d > 0), d, np.nan)
        if d is None:
            self.df.add_seeds(kf.id, kf.seq, uv_new, None, None, kf.depth_median, kf.depth_min, "none")
        else:
            self.df.add_seeds(kf.id, kf.seq, uv_new, d, None, kf.depth_median, kf.depth_min, "cnn",
                              divisor=o.none_seed_divisor, is_prediction=False)

    def _absorb(self, conv) -> None:
        """Converged seeds become map points observed by their keyframe."""
        for kid, u, p_ref, pd, ps in zip(conv.kf_id, conv.uv, conv.p_ref, conv.prior_depth, conv.prior_sigma):
            kf = self.map.keyframes.get(int(kid))
            if kf is None:
                continue
            prior = DepthPrior(kf.id, float(pd), float(ps)) if np.isfinite(pd) and np.isfinite(ps) else None
            pt = self.map.new_point(transform(kf.T_w_c, p_ref[None])[0], prior)
            self.map.add_observation(pt.id, kf.id, u, 0)

    # ---------------------------------------------------------------- (re)initialisation
    def _retire_map(self) -> None:
        self._old_points.append(self.map.all_points())
        self._old_kf_poses.update(self.map.all_keyframe_poses())
        self.map = Map(self.o.kf_window)
        self.df.clear()
        self.tracking = False
        self.last = None

    def _map_from_depth(self, index, T_w_c, pyr, depth) -> int:
        """Metric map at this frame from the depth; returns the number of points (0 = failed)."""
        o = self.o
        depth = _resolve(depth)
        if depth is None:
            return 0
        uv, d, s = init_from_depth(pyr, depth, self.camera, o)
        if len(uv) < o.quality_min_good:
            return 0
        d_med, d_min = float(np.median(d)), float(np.min(d))
        kf = Keyframe(index, T_w_c.copy(), pyr, depth, set(), d_med, d_min)
        self.map.add_keyframe(kf)
        pids = self._add_depth_points(kf, pyr, depth, None)
        uv = np.array([self.map.points[p].obs[kf.id][0] for p in pids]).reshape(-1, 2)
        self._add_seeds(kf, pyr, depth, uv)
        self.last = _LastFrame(index, T_w_c.copy(), pyr, uv, np.array(pids, np.int64))
        self.tracking = True
        self.n_maps += 1
        self.n_last_inliers = len(uv)
        return len(uv)

    def _start_new_map(self, frame, pyr, depth, T_pred, tm) -> FrameResult:
        """Tracking and relocalisation failed. An unusable frame (too few corners: black,
        saturated) or, without depth, the first ``reloc_max_frames`` failures keep the map
        (the next frames relocalise against it); otherwise a new map starts here."""
        t = time.perf_counter()
        o = self.o
        usable = len(detect_features(pyr[0], o.grid_size, o.fast_threshold, border=o.feature_patch_size)[0]) >= o.quality_min_good
        if self._n_failed < o.reloc_max_frames and (not usable or depth is None):
            self._n_failed += 1
            tm["init"] = time.perf_counter() - t
            return FrameResult(frame.index, frame.timestamp, T_pred, TrackStatus.LOST, 0, False, tm)
        self._n_failed = 0
        self._retire_map()
        if depth is not None and self._map_from_depth(frame.index, T_pred, pyr, depth):
            tm["init"] = time.perf_counter() - t
            return FrameResult(frame.index, frame.timestamp, T_pred, TrackStatus.NEW_MAP, self.n_last_inliers, True, tm)
        # monocular: a new two-view initialisation starts here, the trajectory coasts meanwhile
        self._standby = False
        self._init_anchor = T_pred.copy()
        self._init_status = TrackStatus.NEW_MAP
        self._init_step = float(np.linalg.norm(self.velocity[:3, 3]))
        self.init.reset()
        if self.init.add_first(frame.index, pyr[0]):
            self._init_pyr = pyr
        tm["init"] = time.perf_counter() - t
        return FrameResult(frame.index, frame.timestamp, T_pred, TrackStatus.LOST, 0, False, tm)

    def _initialise(self, frame: Frame, pyr, depth, tm) -> FrameResult:
        t = time.perf_counter()
        first = self.n_maps == 0 and self.T_w_last is None
        T_here = np.eye(4) if first else self._predict()
        if depth is not None:
            if not first:
                self._retire_map()
            if self._map_from_depth(frame.index, T_here, pyr, depth):
                tm["init"] = time.perf_counter() - t
                st = TrackStatus.INIT if first else TrackStatus.NEW_MAP
                return FrameResult(frame.index, frame.timestamp, T_here, st, self.n_last_inliers, True, tm)
            tm["init"] = time.perf_counter() - t
            return FrameResult(frame.index, frame.timestamp, T_here,
                               TrackStatus.INITIALIZING if first else TrackStatus.LOST, 0, False, tm)
        # two-view initialisation (no depth)
        if not self.init.started:
            if first:
                self._init_anchor = np.eye(4)
                self._init_status = TrackStatus.INIT
                self._init_step = 0.0
            else:
                self._init_anchor = T_here.copy()
            if self.init.add_first(frame.index, pyr[0]):
                self._init_pyr = pyr
            tm["init"] = time.perf_counter() - t
            return FrameResult(frame.index, frame.timestamp, T_here, self._init_status if first else TrackStatus.LOST, 0, False, tm)
        res = self.init.add_frame(pyr[0])
        if res is None:
            if self.init.n_frames > self.o.init_max_frames or not self.init.started:
                self.init.reset()
                self._init_anchor = T_here.copy() if not first else self._init_anchor
                if self.init.add_first(frame.index, pyr[0]):
                    self._init_pyr = pyr
            tm["init"] = time.perf_counter() - t
            # Before the first map the pose of this frame is unknown (the anchor is the origin).
            st = TrackStatus.INITIALIZING if self.n_maps == 0 else TrackStatus.LOST
            return FrameResult(frame.index, frame.timestamp, T_here, st, 0, False, tm)
        baseline = None
        if self._init_step > 0:
            # keep the scale of the previous map: the baseline is the distance coasted meanwhile
            baseline = self._init_step * max(frame.index - self.init.first_index, 1)
        T_w1, n_inl = self._two_view_map(res, frame.index, pyr, self._init_anchor, baseline)
        tm["init"] = time.perf_counter() - t
        st = TrackStatus.INIT if self._init_status == TrackStatus.INIT and self.n_maps == 1 else TrackStatus.NEW_MAP
        return FrameResult(frame.index, frame.timestamp, T_w1, st, n_inl, True, tm)

    def _two_view_map(self, res, index, pyr, T_w0, baseline):
        """Build a map from a two-view initialisation anchored at ``T_w0``; ``baseline`` (or None)
        rescales it so the distance between its two keyframes is that many map units."""
        T_1_0 = res.T_1_0.copy()
        pts0 = res.points0.copy()
        if baseline is not None and baseline > 0:
            s = baseline / max(float(np.linalg.norm(T_1_0[:3, 3])), 1e-9)
            T_1_0[:3, 3] *= s
            pts0 *= s
        T_w1 = T_w0 @ inv_T(T_1_0)
        kf0 = Keyframe(self.init.first_index, T_w0.copy(), self._init_pyr, None, set(),
                       float(np.median(pts0[:, 2])), float(np.min(pts0[:, 2])))
        self.map.add_keyframe(kf0)
        pids = []
        for pw, u0 in zip(transform(T_w0, pts0), res.uv0):
            pt = self.map.new_point(pw)
            self.map.add_observation(pt.id, kf0.id, u0, 0)
            pids.append(pt.id)
        pids = np.array(pids, np.int64)
        pr = optimize_pose(inv_T(T_w1), self.map.positions(pids), res.uv1, np.zeros(len(pids), np.int64), self.camera,
                           self.o.robust_kernel, self.o.pose_max_iter, self.o.pose_outlier_px, self.o.pose_scale_rule,
                           self.o.pose_fix_scale_iter)
        d_med, d_min = self._scene_depth(T_w1, pids)
        kf1 = Keyframe(index, T_w1.copy(), pyr, None, set(), d_med, d_min)
        self.map.add_keyframe(kf1)
        for p, u1 in zip(pids, res.uv1):
            self.map.add_observation(int(p), kf1.id, u1, 0)
        self._add_seeds(kf0, self._init_pyr, None, res.uv0, pids)
        self._add_seeds(kf1, pyr, None, res.uv1, pids)
        self._init_pyr = None
        self.init.reset()
        self.last = _LastFrame(index, T_w1.copy(), pyr, res.uv1, pids)
        self.tracking = True
        self.n_maps += 1
        self.n_last_inliers = int(pr.inliers.sum())
        return T_w1, len(pids)

    # ---------------------------------------------------------------- back-end interface
    def ba_problem(self, window: int = 10, depth_priors: bool = True, retired: bool = True) -> BAProblem | None:
        """The local-BA window (:func:`dsnvo.backend.window.window_problem`) of the current map.

        The whole-map problem holds every active keyframe, every keyframe that left the
        active window (``retired``) as a *fixed* camera, and every active point with at
        least two keyframe observations (points are never fixed). The window is the newest
        ``window`` keyframes, their points with all observations, and the older keyframes
        seeing those points as fixed cameras (CNN-SVO / SVO ``localBA``: neighbour keyframes
        fixed, points free). The gauge is left to ``BAOptions.n_gauge_kfs`` (the oldest
        keyframes of the window problem, i.e. the fixed neighbours when there are any).
        ``retired=False`` leaves the retired keyframes out (full BA of the active map).
        Depth priors (``ba_prior_mode``): each point's predicted z-depth in its first keyframe
        with its sigma (provider sigma, else range-weighted d / 6); in "keyframe" mode the
        sigmas of one keyframe's priors are inflated by sqrt(their number), so together they
        are one scale prior of that keyframe.
        """
        from dsnvo.backend.window import window_problem

        kfs = list(self.map.keyframes.values())
        if len(kfs) < 2:
            return None
        kf_ids = [k.id for k in kfs]
        kf_poses = [k.T_w_c for k in kfs]
        kf_fixed = [False] * len(kfs)
        kidx = {k: i for i, k in enumerate(kf_ids)}
        if retired:
            for k, T in self.map.retired_kfs.items():
                kidx[k] = len(kf_ids)
                kf_ids.append(k)
                kf_poses.append(T)
                kf_fixed.append(True)
        point_ids, points = [], []
        obs_kf, obs_pt, obs_uv, obs_lev = [], [], [], []
        pri_pt, pri_kf, pri_d, pri_s = [], [], [], []
        use_priors = depth_priors and self.o.ba_prior_mode != "none"
        for pid in sorted(self.map.points):
            p = self.map.points[pid]
            seen = [k for k in p.obs if k in kidx]
            if len(seen) < 2:
                continue
            j = len(point_ids)
            point_ids.append(pid)
            points.append(p.pos)
            for k in seen:
                u, l = p.obs[k]
                obs_kf.append(kidx[k])
                obs_pt.append(j)
                obs_uv.append(u)
                obs_lev.append(l)
            if use_priors and p.prior is not None and p.prior.kf_id in kidx:
                pri_pt.append(j)
                pri_kf.append(kidx[p.prior.kf_id])
                pri_d.append(p.prior.depth)
                pri_s.append(p.prior.sigma)
        if not point_ids:
            return None
        pri_s = np.array(pri_s, float)
        if self.o.ba_prior_mode == "keyframe" and len(pri_s):
            # one keyframe's priors together weigh as one scale prior: network errors are
            # correlated across the image, and converged seeds already contain the prior
            k_of = np.array(pri_kf, np.int64)
            n_k = np.bincount(k_of, minlength=len(kf_ids))
            pri_s = pri_s * np.sqrt(n_k[k_of])
        order = np.argsort(np.array(kf_ids), kind="stable")  # keyframes oldest first
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order))
        full = BAProblem(
            camera=self.camera,
            kf_ids=np.array(kf_ids)[order],
            kf_poses=np.stack(kf_poses)[order],
            kf_fixed=np.array(kf_fixed, bool)[order],
            point_ids=np.array(point_ids),
            points=np.array(points),
            point_fixed=np.zeros(len(point_ids), bool),
            obs_kf=rank[np.array(obs_kf)],
            obs_point=np.array(obs_pt),
            obs_uv=np.array(obs_uv).reshape(-1, 2),
            obs_level=np.array(obs_lev),
            prior_point=np.array(pri_pt, np.int64),
            prior_kf=rank[np.array(pri_kf, np.int64)] if pri_kf else np.zeros(0, np.int64),
            prior_depth=np.array(pri_d),
            prior_sigma=pri_s,
        )
        n_win = min(max(int(window), 2), int((~full.kf_fixed).sum()))
        return window_problem(full, n_win).problem

    def apply_ba(self, problem: BAProblem, result: BAResult, snapshot_next_pid: int | None = None) -> None:
        """Write refined keyframe poses and points back; drop rejected observations / points;
        re-anchor the last frame so its pose relative to the newest keyframe is kept.

        ``snapshot_next_pid`` (asynchronous BA): the map's next point id when the problem was
        taken; points created since then follow the correction of their oldest keyframe."""
        ref = self.map.last_keyframe
        T_ref_old = None if ref is None else ref.T_w_c.copy()
        for i, kid in enumerate(problem.kf_ids):
            kf = self.map.keyframes.get(int(kid))
            if kf is not None and not problem.kf_fixed[i]:
                kf.T_w_c = np.array(result.kf_poses[i], dtype=float)
        # --- asynchronous BA (issue 13; pipeline backend.async_merge_frames > 0) -------------------
        # The problem may be a few frames old: keyframes made since (ids above the problem's newest)
        # and the points first seen by them are moved rigidly with the correction of the problem's
        # newest keyframe; the last frame follows below. Removed points / keyframes are skipped by
        # the .get() lookups. No-op when the problem is current (synchronous BA).
        i_new = int(np.argmax(problem.kf_ids))
        kf_new = self.map.keyframes.get(int(problem.kf_ids[i_new]))
        if kf_new is not None and snapshot_next_pid is not None:
            D = kf_new.T_w_c @ inv_T(problem.kf_poses[i_new])
            corr = {int(kid): np.array(result.kf_poses[i]) @ inv_T(problem.kf_poses[i])
                    for i, kid in enumerate(problem.kf_ids) if not problem.kf_fixed[i]}
            for k in self.map.keyframes.values():
                if k.id > int(problem.kf_ids[i_new]):
                    k.T_w_c = D @ k.T_w_c
                    corr[k.id] = D
            # points made since the snapshot (new keyframes' depth, converged seeds of window
            # keyframes) were placed with the old poses: move them with their oldest keyframe
            for p in self.map.points.values():
                if p.id >= snapshot_next_pid and p.obs and min(p.obs) in corr:
                    C = corr[min(p.obs)]
                    p.pos = C[:3, :3] @ p.pos + C[:3, 3]
        # ------------------------------------------------------------------------------------------
        for j, pid in enumerate(problem.point_ids):
            p = self.map.points.get(int(pid))
            if p is None:
                continue
            if not result.point_valid[j]:
                self.map.remove_point(int(pid))
            elif not problem.point_fixed[j]:
                p.pos = np.array(result.points[j], dtype=float)
        for m in np.flatnonzero(~np.asarray(result.obs_inlier, bool)):
            pid = int(problem.point_ids[problem.obs_point[m]])
            kid = int(problem.kf_ids[problem.obs_kf[m]])
            self.map.remove_observation(pid, kid)
        if ref is not None and T_ref_old is not None:
            D = ref.T_w_c @ inv_T(T_ref_old)
            if self.T_w_last is not None:
                self.T_w_last = D @ self.T_w_last
            if self.last is not None:
                self.last.T_w_c = D @ self.last.T_w_c
