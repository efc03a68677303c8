"""Map initialisation.

* With depth, as CNN-SVO (Loo et al. 2019; its monodepth initialisation): the first
  keyframe's FAST corners are back-projected with the predicted depth, so the map is
  metric from frame 0 (:func:`init_from_depth`; ``first_map = "depth"``). dsnvo's own
  default for network depth instead makes the first map with SVO's two-view
  initialisation below and takes its scale from the depth (``first_map = "two_view"``).
* Without depth: SVO's two-view initialisation (Forster et al. 2014,
  ``initialization.cpp``): corners of the first frame are tracked with pyramidal
  KLT until their median disparity exceeds a threshold, then the relative pose
  comes from the essential matrix (or a homography when the scene is planar or
  the motion a rotation) by RANSAC through OpenCV, the inliers are triangulated
  and the map is scaled to a median depth of 1 (arbitrary scale). The seed the
  caller passes (``TwoViewInitialiser(..., seed=)``, the pipeline's ``run.seed``)
  orders the correspondences given to RANSAC: reproducible per seed.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import transform_points
from dsnvo.core.types import DepthMap

from .features import detect_corners, detect_features, grid_size_for

if TYPE_CHECKING:  # initialisation reads the feature and seed fields of other stages too
    from .options import FrontendOptions

STANDBY_WITH_DEPTH = ("learned", "always", "never")
STANDBY_MODES = ("auto", "points", "swap")
FIRST_MAP = ("depth", "two_view", "learned")
INIT_DEPTH_SCALE = ("near_triangulated", "near_predicted")
#: ``init_ransac_method`` -> OpenCV estimator flag of ``cv2.findEssentialMat`` ("learned" unresolved: RANSAC)
RANSAC_METHODS = {"ransac": cv2.RANSAC, "usac_accurate": cv2.USAC_ACCURATE, "learned": cv2.RANSAC}


@dataclass
class InitOptions:
    """Map initialisation without depth (two-view) and the standby initialisation.

    mono_standby_init : start a two-view initialisation (KLT tracks of new corners) as soon as
        fewer than ``mono_standby_below`` features are tracked; when it succeeds while tracking
        is still that weak, before the map is lost, its tracks join the map or its map
        replaces it (``mono_standby_mode``).
    mono_standby_below : see ``mono_standby_init``.
    mono_standby_mode : what a successful standby does. "points": the map is kept; the standby's
        KLT tracks are triangulated with the poses the map tracked for their two frames and
        join it at a new keyframe, so neither its scale nor its heading is re-estimated; while
        too few pass (``standby_min_points``, ``standby_min_parallax``) the attempt goes on,
        and the map is swapped only once fewer than ``mono_standby_swap_below`` features are
        tracked. "swap": the map is replaced by the two-view map, scaled to the old map's
        measured motion. In a turn the KLT
        disparity is mostly rotation, so that map was built on a few tenths of a degree of
        parallax, and each swap changed the scale by 5-25 % (KITTI 07). "auto" (default):
        "points" with the keyframe BA on, "swap" without, resolved by the pipeline (a front
        end built without it treats "auto" as "swap"): the triangulated points have one
        keyframe observation, and without BA nothing but structure refinement corrects them.
        The standby's tracks are not filtered by a two-view RANSAC in "points" (the poses are
        known; the triangulation's reprojection test rejects wrong tracks). Measured with
        ``--depth none``, median Sim(3) ATE over seeds 0-4 (docs/design.md),
        BA on, swap -> points: 07 0.479 -> 0.296 m, 06 0.107 -> 0.059 m, synthetic (seed 0)
        sim00 0.559 -> 0.263, sim01 3.72 -> 0.43, sim02 2.77 -> 0.72 m; but 07 runs at 24
        instead of 37 frames/s (the standby's KLT on most frames, more keyframes). BA off, 07:
        0.560 m with swap, lost (2 of 5 seeds under 95 % tracked) with points.
    mono_standby_swap_below : see ``mono_standby_mode``.
    standby_min_parallax : degrees; "points" keeps the triangulations whose two rays are at
        least this far apart.
    standby_min_points : "points" adds the triangulations once at least this many pass.
    standby_with_depth : "never" (default): the standby runs without depth only;
        "always": also with a depth source (the new map's shape from two-view geometry,
        its scale from the tracked motion, checked against the depth below, its
        keyframes' seeds from the depth); "learned": the pipeline turns it on for
        network depth (providers dsn, torchscript, folder) and off for metric sensors
        (stereo, gt). Measured with the shipped DSN, BA on, median Sim(3) ATE over seeds
        0-4 (docs/design.md): it repairs the fragile first map on
        KITTI 06 (0.459 -> 0.080 m; ``none`` 0.103 m) but is worse on 07 (0.381 ->
        0.425 m) and on a 4,000-frame synthetic drive (17.4 -> 84.7 m: the two-view
        rotation of each swap adds heading error), hence off by default. With the "points"
        standby (``mono_standby_mode``; ``benchmarks/real_clips.py`` at 027b058, off ->
        always): 06 0.066 -> 0.089 m, 07 0.441 -> 0.336 m; synthetic, seed 0: sim04 1.218 ->
        4.584 m, sim05 0.844 -> 1.479 m; still off.
    standby_max_scale_ratio : with depth, when the standby map's scale from the
        tracked motion and the depth's scale (median ratio of predicted to
        triangulated depth) differ by more than this factor, the depth's scale is
        taken if the two-view structure agrees with the depth in shape (below),
        else the swap is off (0 = always the tracked motion).
    standby_max_depth_mad : the largest median absolute deviation of log(predicted /
        triangulated depth) for which the depth's scale is taken (see above).
    standby_depth_max_range : metres; the depth's scale uses points predicted
        nearer than this, where learned depth is most reliable (0 = all).
    first_map : how the first map is made when there is a depth source. "depth": at the first
        frame, its corners at their predicted depth (metric at once, every frame has a pose).
        "depth" is CNN-SVO's initialisation. "two_view" is dsnvo's own: SVO's KLT two-view
        initialisation (``initialization.cpp``; the network depth only starts the seeds), with
        the map's scale from the depth
        (``init_depth_scale``); the frames before it
        have no pose (INITIALIZING), and an attempt that gives up (``init_max_frames``) hands
        over to a map from the depth. A network's wrong depths (a factor 2-3 on one corner in
        ten) then start seeds instead of entering the map unfiltered. "learned" (default):
        "two_view" for network depth (dsn, torchscript, folder), "depth" for metric sensors
        (stereo, gt), resolved by the pipeline (a front end built without it treats "learned"
        as "depth"). Measured with the shipped DSN, BA on, median Sim(3) ATE over seeds 0-4:
        KITTI 06 0.459 -> 0.062 m (``none`` 0.103), 07 0.381 -> 0.437 m (``none`` 0.477);
        synthetic sim04 1.49 -> 1.21 m, sim05 3.13 -> 0.84 m (seed 0). Maps made after a loss
        always start from the depth (no frame lost).
    init_depth_scale : which points set the scale of a two-view first map from the depth (the
        median ratio of predicted to triangulated depth over them). "near_predicted"
        (default): the points predicted nearer than ``standby_depth_max_range`` at the first
        view (all points when fewer than 20 are). "near_triangulated": the nearer half of the
        triangulated points, at both views (the depth of the first and of the second frame).
        A network compresses far depth (40-80 m: x0.4 on KITTI 06's frame 0, x0.47 beyond
        80 m on sim05), so choosing the points by their predicted depth lets far points in
        and biases the scale short; the triangulated depth is known only up to scale, but its
        order is right. First-map baseline over the true one, shipped DSN, seed 0
        (near_predicted -> near_triangulated): KITTI 06 0.906 -> 1.136 (the network is x1.2
        at 10-20 m on frame 0, x1.03 over frames 0-50), 07 0.887 -> 1.002; sim05 0.851 ->
        0.985, sim00 0.818 -> 0.972, sim02 0.976 -> 1.037 (640x192, 20 px grid). In the VO
        (BA on): sim05 2.06 -> 0.51 m, sim00 0.98 -> 0.20 m (seed 0); KITTI 06 0.024 -> 0.045 m
        with Sim(3) scale 1.090 -> 0.872, 07 0.243 -> 0.226 m with scale 0.981 -> 0.869
        (median of seeds 0-4): on the real clips the short bias had been hiding the network's
        own long bias near the camera, so the default stays.
    init_min_disparity : two-view initialisation (no depth) waits for this median
        feature disparity (px, level 0).
    init_min_inliers : minimum RANSAC inliers of the two-view initialisation.
    init_ransac_thresh : RANSAC threshold of the essential matrix (px).
    init_ransac_method : robust estimator of the essential matrix: "ransac" (OpenCV's classic
        RANSAC: the model of the best minimal sample, no refinement), "usac_accurate" (OpenCV's
        USAC with local optimisation; ``cv2.USAC_ACCURATE``), or "learned" (default):
        "usac_accurate" for network depth (dsn, torchscript, folder), "ransac" without depth or
        with a metric sensor, resolved by the pipeline (a front end built without it treats
        "learned" as "ransac"). USAC's two-view motion is several times closer to the truth
        (street fixture, 4 seeds: rotation <= 0.08 against 0.19-0.30 deg, direction <= 0.21
        against 0.5-2.0 deg; the presets' first frames likewise). With the shipped DSN (median
        Sim(3) ATE over seeds 0-9, BA on) KITTI 06 0.045 -> 0.031 m (worst seed 0.443 -> 0.043 m),
        07 0.258 -> 0.247 m (0.468 -> 0.372 m); 3 of 4 synthetic presets better over 3 seeds
        (but 4 of 5 worse at seed 0 alone, and the 4 km synthetic drive 7.60 -> 10.71 m).
        Without depth 06 improves too (0.052 -> 0.021 m) but 07 ``none`` had two failed runs
        (2.2 and 13.5 m) in 10 seeds where RANSAC had none: hence "ransac" there
        (docs/design.md).
    init_max_frames : give up a two-view attempt after this many frames and
        restart it from the current frame.
    init_recover_poses : once a two-view map is made (the first map, or a new one after a
        loss), the frames tracked by KLT since the attempt's first frame, which had no pose
        (INITIALIZING, or LOST coasting), get theirs: a robust motion-only optimisation of
        each on its tracks of the new map's points (status RECOVERED); the pipeline holds
        those frames' output lines back until then (at most ``init_max_frames``). False:
        they keep their placeholder pose (the first frame's, or the constant-velocity guess).
    """

    mono_standby_init: bool = True
    mono_standby_below: int = 100
    mono_standby_mode: str = "auto"
    mono_standby_swap_below: int = 40
    standby_min_parallax: float = 0.5
    standby_min_points: int = 20
    standby_with_depth: str = "never"
    standby_max_scale_ratio: float = 1.5
    standby_depth_max_range: float = 20.0
    standby_max_depth_mad: float = 0.35
    first_map: str = "learned"
    init_depth_scale: str = "near_predicted"
    init_min_disparity: float = 20.0
    init_min_inliers: int = 50
    init_ransac_thresh: float = 1.0
    init_ransac_method: str = "learned"
    init_max_frames: int = 30
    init_recover_poses: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an unknown ``standby_with_depth`` or ``first_map``."""
        if self.first_map not in FIRST_MAP:
            raise ConfigError(f"frontend.first_map must be one of {FIRST_MAP}, got {self.first_map!r}")
        if self.mono_standby_mode not in STANDBY_MODES:
            raise ConfigError(f"frontend.mono_standby_mode must be one of {STANDBY_MODES}, got {self.mono_standby_mode!r}")
        if self.init_ransac_method not in RANSAC_METHODS:
            raise ConfigError(f"frontend.init_ransac_method must be one of {tuple(RANSAC_METHODS)}, "
                              f"got {self.init_ransac_method!r}")
        if self.init_depth_scale not in INIT_DEPTH_SCALE:
            raise ConfigError(f"frontend.init_depth_scale must be one of {INIT_DEPTH_SCALE}, "
                              f"got {self.init_depth_scale!r}")
        if self.standby_with_depth not in STANDBY_WITH_DEPTH:
            raise ConfigError(f"frontend.standby_with_depth must be one of {STANDBY_WITH_DEPTH}, "
                              f"got {self.standby_with_depth!r}")


def sample_depth(depth: DepthMap, uv: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Depth (N,) and sigma (N,) or None at level-0 pixels (N, 2): the minimum valid depth in a
    ``(2 radius + 1)^2`` window (the nearer surface of an occluding contour), NaN where none."""
    if radius <= 0 or len(uv) == 0:
        return depth.sample(uv)
    d = np.where(depth.valid(), depth.depth, np.inf).astype(np.float32)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    dmin = cv2.erode(d, k, borderType=cv2.BORDER_REPLICATE)
    h, w = d.shape
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    z = dmin[v, u].astype(float)
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    s = None
    if depth.sigma is not None:
        _, s = depth.sample(uv)
        s = np.where(np.isfinite(z), s, np.nan)
    return z, s


def triangulate(camera: PinholeCamera, T0_c_w: np.ndarray, T1_c_w: np.ndarray, uv0: np.ndarray, uv1: np.ndarray,
                max_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Points seen at level-0 pixels ``uv0`` / ``uv1`` (N, 2) by two cameras with world-to-camera
    poses ``T0_c_w`` / ``T1_c_w`` (4, 4) (DLT, ``cv2.triangulatePoints``): ``(X (N, 3) world,
    ok (N,))``, ``ok`` where the point is finite, in front of both cameras and reprojects within
    ``max_px`` in both (0 where not finite)."""
    K = camera.K
    Xh = cv2.triangulatePoints(K @ T0_c_w[:3], K @ T1_c_w[:3], uv0.T.astype(float), uv1.T.astype(float))
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (Xh[:3] / Xh[3]).T
    ok = np.all(np.isfinite(X), axis=1)
    X = np.where(ok[:, None], X, 0.0)
    for T, uv in ((T0_c_w, uv0), (T1_c_w, uv1)):
        p = transform_points(T, X)
        ok &= p[:, 2] > 0
        ok &= np.linalg.norm(camera.project(np.where(ok[:, None], p, 1.0)) - uv, axis=1) < max_px
    return X, ok


def init_from_depth(image, depth: DepthMap, camera: PinholeCamera, options: "FrontendOptions"):
    """Corners (``image``: level-0 image or pyramid) with valid depth: returns (uv (N, 2) level 0, z-depth (N,), sigma (N,) or None)."""
    uv, _ = detect_corners(image, options)
    if len(uv) == 0:
        return uv, np.zeros(0), None
    d, s = sample_depth(depth, uv, options.depth_sample_radius)
    ok = np.isfinite(d) & (d > 0)
    return uv[ok], d[ok], (None if s is None else s[ok])


_KLT_POOL: ThreadPoolExecutor | None = None


def _klt_pool() -> ThreadPoolExecutor:
    """The one worker thread of :meth:`TwoViewInitialiser.prefetch` (made on first use)."""
    global _KLT_POOL
    if _KLT_POOL is None:
        _KLT_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dsnvo-klt")
    return _KLT_POOL


def _klt(prev_img: np.ndarray, img: np.ndarray, uv: np.ndarray):
    """Pyramidal KLT of level-0 pixels ``uv`` (N, 2) from ``prev_img`` into ``img`` (8-bit):
    ``cv2.calcOpticalFlowPyrLK``'s (points, status, error)."""
    return cv2.calcOpticalFlowPyrLK(
        prev_img, img, uv.astype(np.float32).reshape(-1, 1, 2), None, winSize=(21, 21), maxLevel=3,
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    )


@dataclass
class TwoViewResult:
    """Outcome of a successful two-view initialisation.

    T_1_0 : (4, 4) pose of the first frame in the second camera's frame (map units).
    uv0, uv1 : (N, 2) level-0 pixels of the inlier corners in both frames.
    points0 : (N, 3) triangulated points in the first camera frame, scaled to median depth 1.
    between : ``(frame index, (N, 2) level-0 pixels)`` of the same corners in every frame
        tracked between the two (oldest first), for the poses of those frames
        (:meth:`~.first_map.MapInitialiser.recover_between`).
    """

    T_1_0: np.ndarray
    uv0: np.ndarray
    uv1: np.ndarray
    points0: np.ndarray
    between: list = field(default_factory=list)


class TwoViewInitialiser:
    """Tracks the first frame's corners until the baseline suffices, then triangulates.

    Parameters
    ----------
    camera : the pinhole camera of the images.
    options : the front end's options (feature, seed and :class:`InitOptions` fields).
    seed : seed of the RANSAC order of the correspondences (0 = detection order);
        the caller's run seed, never an option.
    """

    def __init__(self, camera: PinholeCamera, options: "FrontendOptions", seed: int = 0):
        self.camera = camera
        self.o = options
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Forget the pending attempt (no first frame)."""
        self.first_index: int | None = None
        self.uv0 = np.zeros((0, 2))
        self.uv_cur = np.zeros((0, 2))
        self.prev_img: np.ndarray | None = None
        self.n_frames = 0
        self.history: list[tuple[int, np.ndarray]] = []  # (index, uv) of the frames tracked so far
        self._pending = None  # (index, 8-bit image, tracks it started from, Future) of prefetch()

    def __getstate__(self):  # a resume snapshot holds no pending KLT (add_frame recomputes it)
        return {**self.__dict__, "_pending": None}

    def prefetch(self, image: np.ndarray, index: int) -> None:
        """Start the KLT of the pending attempt's tracks into frame ``index`` (``image``: its
        level-0 image) in a worker thread, so that it runs while the frame is tracked against
        the map; :meth:`add_frame` of the same frame takes the result (identical to computing it
        there: the same OpenCV call on the same inputs), any other call drops it. No-op without
        a pending attempt."""
        if not self.started:
            return
        pending = getattr(self, "_pending", None)
        if pending is not None and pending[0] == int(index) and pending[2] is self.uv_cur:
            return  # already running (started from the read-ahead at the previous frame)
        img = np.ascontiguousarray(image, dtype=np.uint8)
        self._pending = (int(index), img, self.uv_cur, _klt_pool().submit(_klt, self.prev_img, img, self.uv_cur))

    @property
    def started(self) -> bool:
        """True while an attempt is pending (a first frame was accepted)."""
        return self.first_index is not None

    def add_first(self, index: int, image: np.ndarray) -> bool:
        """Start from this frame; False when it has too few corners."""
        grid = grid_size_for(self.o, image.shape[1], image.shape[0])
        uv, _ = detect_features(image, max(grid // 2, 10), self.o.fast_threshold, border=self.o.feature_patch_size)
        if len(uv) < self.o.init_min_inliers:
            self.reset()
            return False
        self.first_index = index
        self.uv0 = uv
        self.uv_cur = uv.copy()
        self.prev_img = np.ascontiguousarray(image, dtype=np.uint8)
        self.n_frames = 0
        self.history = []
        return True

    def add_frame(self, image: np.ndarray, index: int | None = None, solve: bool = True) -> TwoViewResult | None:
        """Track into a new frame (``index``: its frame index, default the first frame's + the
        frames tracked); the result once initialisation succeeds, else None. ``solve=False``:
        once the disparity suffices, the tracks alone (``uv0``, ``uv1``; identity pose, no points)
        for a caller that knows the poses; :meth:`solve` gives the two-view solution."""
        self.n_frames += 1
        index = self.first_index + self.n_frames if index is None else int(index)
        pending, self._pending = getattr(self, "_pending", None), None  # (snapshots before it: none)
        if pending is not None and pending[0] == index and pending[2] is self.uv_cur:
            img = pending[1]
            p1, st, _ = pending[3].result()
        else:
            img = np.ascontiguousarray(image, dtype=np.uint8)
            p1, st, _ = _klt(self.prev_img, img, self.uv_cur)
        if p1 is None:
            self.reset()
            return None
        p1 = p1.reshape(-1, 2).astype(float)
        ok = (st.reshape(-1) == 1) & self.camera.in_image(p1, border=self.o.feature_patch_size)
        self.uv0, self.uv_cur, self.prev_img = self.uv0[ok], p1[ok], img
        self.history = [(i, uv[ok]) for i, uv in self.history] + [(index, self.uv_cur.copy())]
        if len(self.uv0) < self.o.init_min_inliers:
            self.reset()
            return None
        disparity = float(np.median(np.linalg.norm(self.uv_cur - self.uv0, axis=1)))
        if disparity < self.o.init_min_disparity:
            return None
        if not solve:
            return TwoViewResult(np.eye(4), self.uv0.copy(), self.uv_cur.copy(), np.zeros((len(self.uv0), 3)))
        return self.solve()

    def solve(self) -> TwoViewResult | None:
        """The two-view solution of the current tracks (essential matrix by RANSAC, triangulation), or None."""
        K = self.camera.K
        # OpenCV 5's RANSAC ignores cv2.setRNGSeed (its sampler has a fixed internal state), so
        # the run seed enters as a seeded permutation of the correspondences, which changes the
        # minimal samples drawn (seed 0 keeps the detection order, i.e. the pre-issue-12 result).
        n = len(self.uv0)
        seed = self.seed
        perm = np.arange(n) if seed == 0 else np.random.default_rng([seed, 0x5EED]).permutation(n)
        u0, u1 = self.uv0[perm], self.uv_cur[perm]
        E, mask = cv2.findEssentialMat(u0, u1, K, method=RANSAC_METHODS[self.o.init_ransac_method], prob=0.999,
                                       threshold=self.o.init_ransac_thresh)
        if E is None or E.shape != (3, 3):
            return None
        n_in, R, t, mask2 = cv2.recoverPose(E, u0, u1, K, mask=mask.copy())
        inl = np.zeros(n, bool)
        inl[perm] = mask2.reshape(-1).astype(bool)
        if inl.sum() < self.o.init_min_inliers:
            return None
        T_1_0 = np.eye(4)
        T_1_0[:3, :3] = R
        T_1_0[:3, 3] = t.reshape(3)
        X, good = triangulate(self.camera, np.eye(4), T_1_0, self.uv0[inl], self.uv_cur[inl])  # first camera = world
        if good.sum() < self.o.init_min_inliers:
            return None
        X, uv0, uv1 = X[good], self.uv0[inl][good], self.uv_cur[inl][good]
        scale = 1.0 / float(np.median(X[:, 2]))
        T_1_0[:3, 3] *= scale
        between = [(i, uv[inl][good]) for i, uv in self.history[:-1]]  # the last is uv1
        return TwoViewResult(T_1_0, uv0, uv1, X * scale, between)
