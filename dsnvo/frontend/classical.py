"""Classical feature-based monocular VO built from OpenCV: the baseline.

This is the VO a user would otherwise write in an afternoon, and what the
benchmark compares dsnvo against: FAST corners tracked with
pyramidal Lucas-Kanade, a two-view essential-matrix initialisation
(``cv2.findEssentialMat`` + ``cv2.recoverPose``), then PnP with RANSAC
(``cv2.solvePnPRansac``) against triangulated points, and new points
triangulated (``cv2.triangulatePoints``) between keyframes. It uses no depth
prior, so its scale is arbitrary (evaluate it with Sim(3) alignment).

It implements the :class:`dsnvo.frontend.base.FrontEnd` protocol like
:class:`dsnvo.frontend.vo.SemiDirectVO` (``run.frontend = "classical"``,
:func:`dsnvo.frontend.factory.make_frontend`), and has no bundle adjustment
(``ba_problem`` returns ``None``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.types import DepthMap, Frame, TrackStatus

from .base import FrameResult


@dataclass
class ClassicalOptions:
    """Options of the OpenCV baseline (pixels at full resolution).

    max_corners : features kept per frame.
    fast_threshold : FAST intensity threshold.
    min_distance : minimum distance between detected corners, px.
    lk_window : Lucas-Kanade window side, px; lk_levels : its pyramid levels.
    init_min_disparity : median flow (px) needed before two-view initialisation.
    ransac_px : RANSAC reprojection threshold, px.
    min_pnp_inliers : fewer PnP inliers mark the frame lost.
    keyframe_min_tracked : a keyframe (triangulation + re-detection) is made
        when fewer tracked features than this have a 3-D point.
    keyframe_every : ... or every this many frames.
    min_parallax_deg : triangulated points need at least this ray angle.
    max_speed_ratio : a PnP pose that moved more than this many times the
        previous frame's displacement is rejected (frame marked lost).
    reinit_after_lost : after this many lost frames in a row a new map is
        started by two-view initialisation (scale carried over from the last speed).
    """

    max_corners: int = 800
    fast_threshold: int = 20
    min_distance: int = 10
    lk_window: int = 21
    lk_levels: int = 3
    init_min_disparity: float = 15.0
    ransac_px: float = 1.0
    min_pnp_inliers: int = 12
    keyframe_min_tracked: int = 150
    keyframe_every: int = 5
    min_parallax_deg: float = 0.5
    max_speed_ratio: float = 3.0
    reinit_after_lost: int = 3


class ClassicalVO:
    """FAST + KLT + essential matrix + PnP monocular VO (no depth prior), a :class:`~dsnvo.frontend.base.FrontEnd`.

    Parameters
    ----------
    camera : the pinhole camera of the frames.
    options : :class:`ClassicalOptions` (defaults when None).
    seed : the caller's run seed, kept as ``self.seed``. OpenCV's RANSAC
        (``findEssentialMat``, ``solvePnPRansac``) has a fixed internal sampler
        here, so the baseline's result does not depend on it.
    """

    lazy_depth = False

    def __init__(self, camera: PinholeCamera, options: ClassicalOptions | None = None, seed: int = 0):
        self.camera = camera
        self.opt = options or ClassicalOptions()
        self.seed = int(seed)
        self.K = camera.K
        self.prev_img: np.ndarray | None = None
        self.pts = np.zeros((0, 2), np.float32)  # tracked pixels in the previous frame
        self.pid = np.zeros(0, np.int64)  # point id per track (-1: no 3-D point)
        self.anchor_uv = np.zeros((0, 2))  # pixel at the track's first keyframe
        self.anchor_kf = np.zeros(0, np.int64)  # keyframe index (into self.kf_pose) of that pixel
        self.points: list[np.ndarray] = []  # world points by id
        self.kf_pose: list[np.ndarray] = []  # T_w_c of keyframes
        self.kf_index: list[int] = []  # frame index of keyframes
        self.initialized = False
        self.T_w_c = np.eye(4)
        self.velocity = np.eye(4)  # T_prev_cur of the last frame
        self.velocity_hold = np.eye(4)  # velocity frozen while re-initialising
        self.frames_since_kf = 0
        self.lost_count = 0
        self.good_speed = 0.0  # displacement of the last well-tracked frame
        self.reinit_speed = 0.0  # metres/frame carried over a re-initialisation (0: first map)
        self.init_anchor_frame = 0

    # ----------------------------------------------------------------- helpers
    def _detect(self, img: np.ndarray, mask_pts: np.ndarray) -> np.ndarray:
        fast = cv2.FastFeatureDetector_create(self.opt.fast_threshold, True)
        mask = np.full(img.shape, 255, np.uint8)
        for u, v in mask_pts.astype(int):
            cv2.circle(mask, (int(u), int(v)), self.opt.min_distance, 0, -1)
        kps = fast.detect(img, mask)
        kps = sorted(kps, key=lambda k: -k.response)
        # Grid bucketing: at most one corner per min_distance cell, strongest first.
        taken: set[tuple[int, int]] = set()
        out = []
        cell = max(self.opt.min_distance, 1)
        budget = self.opt.max_corners - len(mask_pts)
        for k in kps:
            key = (int(k.pt[0] // cell), int(k.pt[1] // cell))
            if key in taken:
                continue
            taken.add(key)
            out.append(k.pt)
            if len(out) >= budget:
                break
        return np.array(out, np.float32).reshape(-1, 2)

    def _add_tracks(self, img: np.ndarray) -> None:
        new = self._detect(img, self.pts)
        n = len(new)
        self.pts = np.vstack([self.pts, new]).astype(np.float32)
        self.pid = np.concatenate([self.pid, -np.ones(n, np.int64)])
        self.anchor_uv = np.vstack([self.anchor_uv, new.astype(float)])
        self.anchor_kf = np.concatenate([self.anchor_kf, np.full(n, len(self.kf_pose) - 1, np.int64)])

    def _keep(self, m: np.ndarray) -> None:
        self.pts, self.pid = self.pts[m], self.pid[m]
        self.anchor_uv, self.anchor_kf = self.anchor_uv[m], self.anchor_kf[m]

    def _track(self, img: np.ndarray) -> None:
        if len(self.pts) == 0:
            return
        lk = dict(winSize=(self.opt.lk_window, self.opt.lk_window), maxLevel=self.opt.lk_levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(self.prev_img, img, self.pts, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(img, self.prev_img, nxt, None, **lk)
        fb = np.linalg.norm(back - self.pts, axis=1)
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < 1.0) & self.camera.in_image(nxt, 2)
        self.pts = nxt
        self._keep(ok)

    def _new_keyframe(self, frame_index: int) -> None:
        self.kf_pose.append(self.T_w_c.copy())
        self.kf_index.append(frame_index)

    def _triangulate(self, T_w_c: np.ndarray) -> None:
        """Triangulate tracks without a point between their anchor keyframe and now."""
        cand = np.flatnonzero(self.pid < 0)
        if len(cand) == 0:
            return
        T_c_w = np.linalg.inv(T_w_c)
        P2 = self.K @ T_c_w[:3]
        for kf in np.unique(self.anchor_kf[cand]):
            sel = cand[self.anchor_kf[cand] == kf]
            T_a_w = np.linalg.inv(self.kf_pose[kf])
            P1 = self.K @ T_a_w[:3]
            X = cv2.triangulatePoints(P1, P2, self.anchor_uv[sel].T, self.pts[sel].astype(float).T)
            with np.errstate(divide="ignore", invalid="ignore"):
                X = (X[:3] / X[3]).T
            za = (X @ T_a_w[:3, :3].T + T_a_w[:3, 3])[:, 2]
            zc = (X @ T_c_w[:3, :3].T + T_c_w[:3, 3])[:, 2]
            ca, cc = self.kf_pose[kf][:3, 3], T_w_c[:3, 3]
            ra, rc = X - ca, X - cc
            cosang = np.sum(ra * rc, 1) / (np.linalg.norm(ra, axis=1) * np.linalg.norm(rc, axis=1) + 1e-12)
            proj = self.camera.project(X @ T_c_w[:3, :3].T + T_c_w[:3, 3])
            err = np.linalg.norm(proj - self.pts[sel], axis=1)
            good = np.isfinite(X).all(1) & (za > 0) & (zc > 0) & (cosang < np.cos(np.radians(self.opt.min_parallax_deg))) & (err < 2.0)
            for i, X_i in zip(sel[good], X[good]):
                self.pid[i] = len(self.points)
                self.points.append(X_i)

    def _result(self, frame_index, ts, status, n, is_kf, timings):
        return FrameResult(index=frame_index, timestamp=ts, T_w_c=self.T_w_c.copy(), status=status,
                           n_tracked=int(n), is_keyframe=is_kf, timings=timings)

    # ----------------------------------------------------------------- API
    def process(self, frame: Frame, depth: DepthMap | None = None):
        """Track one frame (``depth`` is ignored: this baseline has no depth prior)."""
        t0 = time.perf_counter()
        img = frame.image
        T_prev = self.T_w_c.copy()
        if self.prev_img is None:
            self._new_keyframe(frame.index)
            self._add_tracks(img)
            self.prev_img = img
            return self._result(frame.index, frame.timestamp, TrackStatus.INIT, len(self.pts), True,
                                {"classical": time.perf_counter() - t0})
        self._track(img)
        status, is_kf = TrackStatus.GOOD, False
        if not self.initialized:
            status = self._try_initialize(frame.index, img)
            is_kf = status == TrackStatus.INIT
        else:
            status = self._track_pnp()
            self.lost_count = self.lost_count + 1 if status == TrackStatus.LOST else 0
            if self.lost_count >= self.opt.reinit_after_lost:
                # Start a new map here; the next two-view initialisation keeps the last speed as scale.
                self.reinit_speed = self.good_speed
                self._reset_map(frame.index, img)
                status = TrackStatus.NEW_MAP
                self.velocity_hold = self.velocity.copy()
                self.prev_img = img
                return self._result(frame.index, frame.timestamp, status, 0, True,
                                    {"classical": time.perf_counter() - t0})
            self.frames_since_kf += 1
            n3d = int((self.pid >= 0).sum())
            if n3d < self.opt.keyframe_min_tracked or self.frames_since_kf >= self.opt.keyframe_every:
                self._triangulate(self.T_w_c)
                self._new_keyframe(frame.index)
                self._keep(np.ones(len(self.pts), bool))
                self._add_tracks(img)
                self.frames_since_kf = 0
                is_kf = True
        self.velocity = np.linalg.inv(T_prev) @ self.T_w_c
        if status in (TrackStatus.GOOD, TrackStatus.WEAK) and self.initialized:
            self.good_speed = float(np.linalg.norm(self.velocity[:3, 3]))
        self.prev_img = img
        return self._result(frame.index, frame.timestamp, status, int((self.pid >= 0).sum()), is_kf,
                            {"classical": time.perf_counter() - t0})

    def _reset_map(self, frame_index: int, img: np.ndarray) -> None:
        """Forget the map; the two-view initialisation restarts from this frame's pose."""
        self.initialized = False
        self.points = []
        self._keep(np.zeros(len(self.pts), bool))
        self.init_anchor_frame = frame_index
        self.init_anchor_pose = self.T_w_c.copy()
        self._new_keyframe(frame_index)
        self.init_kf = len(self.kf_pose) - 1
        self._add_tracks(img)

    def _try_initialize(self, frame_index: int, img: np.ndarray) -> TrackStatus:
        init_kf = getattr(self, "init_kf", 0)
        if self.reinit_speed > 0:
            # While re-initialising, the pose follows the last velocity.
            self.T_w_c = self.T_w_c @ self.velocity_hold
        sel = self.anchor_kf == init_kf
        if sel.sum() < 50:
            # Too few tracks survive: restart the initialisation from this frame.
            self._reset_map(frame_index, img)
            return TrackStatus.LOST if self.reinit_speed > 0 else TrackStatus.INITIALIZING
        a, b = self.anchor_uv[sel], self.pts[sel].astype(float)
        waiting = TrackStatus.LOST if self.reinit_speed > 0 else TrackStatus.INITIALIZING
        if np.median(np.linalg.norm(a - b, axis=1)) < self.opt.init_min_disparity:
            return waiting
        E, inl = cv2.findEssentialMat(a, b, self.K, cv2.RANSAC, 0.999, self.opt.ransac_px)
        if E is None or E.shape != (3, 3):
            return waiting
        _, R, t, inl2 = cv2.recoverPose(E, a, b, self.K, mask=inl.copy())
        if int((inl2 > 0).sum()) < 30:
            return waiting
        T_c_w = np.eye(4)
        scale = 1.0
        if self.reinit_speed > 0:  # keep the previous map's scale: last speed x frames elapsed
            scale = self.reinit_speed * max(frame_index - self.init_anchor_frame, 1)
        T_c_w[:3, :3], T_c_w[:3, 3] = R, scale * t.ravel()
        self.T_w_c = self.kf_pose[init_kf] @ np.linalg.inv(T_c_w)
        self._triangulate(self.T_w_c)
        if (self.pid >= 0).sum() < 30:
            return waiting
        self.initialized = True
        self._new_keyframe(frame_index)
        self._add_tracks(img)
        return TrackStatus.INIT

    def _track_pnp(self) -> TrackStatus:
        has = self.pid >= 0
        if has.sum() < self.opt.min_pnp_inliers:
            self.T_w_c = self.T_w_c @ self.velocity
            return TrackStatus.LOST
        X = np.array([self.points[i] for i in self.pid[has]])
        uv = self.pts[has].astype(float)
        T_c_w_guess = np.linalg.inv(self.T_w_c @ self.velocity)
        rvec, _ = cv2.Rodrigues(T_c_w_guess[:3, :3])
        # The guess is the constant-velocity rotation with a zero translation. Until 2026-12-18 the
        # translation was passed as a (3,) array, which OpenCV's binding replaced by a new,
        # uninitialised (3, 1) output: zeros in a fresh process (every benchmark figure of this
        # baseline), garbage after other numpy work in the same process (an order-dependent test).
        # The full constant-velocity guess made the baseline worse (06: 2.15 instead of 0.18 m
        # Sim(3) ATE, 07: 8.6 instead of 0.71 m): RANSAC's hypotheses all start at the prediction.
        tvec = np.zeros((3, 1))
        ok, rvec, tvec, inl = cv2.solvePnPRansac(X, uv, self.K, None, rvec, tvec, useExtrinsicGuess=True,
                                                 iterationsCount=100, reprojectionError=2 * self.opt.ransac_px,
                                                 confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or inl is None or len(inl) < self.opt.min_pnp_inliers:
            self.T_w_c = self.T_w_c @ self.velocity
            return TrackStatus.LOST
        T_c_w = np.eye(4)
        T_c_w[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_c_w[:3, 3] = tvec.ravel()
        T_new = np.linalg.inv(T_c_w)
        # Motion sanity check: a jump far beyond the recent speed is a bad PnP solution.
        step = np.linalg.norm((np.linalg.inv(self.T_w_c) @ T_new)[:3, 3])
        speed = np.linalg.norm(self.velocity[:3, 3])
        if not np.isfinite(T_new).all() or (speed > 0 and step > self.opt.max_speed_ratio * speed):
            self.T_w_c = self.T_w_c @ self.velocity
            return TrackStatus.LOST
        self.T_w_c = T_new
        # Drop the 3-D association of PnP outliers (the track itself continues).
        idx = np.flatnonzero(has)
        outl = np.ones(len(idx), bool)
        outl[inl.ravel()] = False
        self.pid[idx[outl]] = -1
        self.anchor_uv[idx[outl]] = self.pts[idx[outl]]
        self.anchor_kf[idx[outl]] = len(self.kf_pose) - 1
        return TrackStatus.GOOD if len(inl) >= 3 * self.opt.min_pnp_inliers else TrackStatus.WEAK

    def process_dropped(self, index: int, timestamp: float):
        """A frame that could not be read: constant-velocity pose, status DROPPED."""
        self.T_w_c = self.T_w_c @ self.velocity
        return self._result(index, timestamp, TrackStatus.DROPPED, 0, False, {})

    def ba_problem(self, window: int = 10, depth_priors: bool = True, retired: bool = True):
        """None: the baseline has no bundle adjustment."""
        return None

    def apply_ba(self, problem, result, snapshot_next_pid: int | None = None) -> None:  # pragma: no cover - no BA
        """Nothing to do: the baseline has no bundle adjustment."""
        return None

    def keyframe_poses(self) -> dict[int, np.ndarray]:
        """Frame index -> (4, 4) ``T_w_c`` of every keyframe."""
        return {i: p.copy() for i, p in zip(self.kf_index, self.kf_pose)}

    def map_points(self) -> np.ndarray:
        """(N, 3) triangulated points (world)."""
        return np.array(self.points).reshape(-1, 3)
