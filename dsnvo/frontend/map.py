"""Keyframes, map points and their observations, with a bounded active window.

Only the ``kf_window`` most recent keyframes are *active*: they keep their
image pyramid and are used for reprojection, depth filtering and BA. When a
keyframe leaves the window its pyramid is freed; points no active keyframe
observes are retired (their position is kept for :meth:`Map.all_points`, but
they are no longer projected), so the work per frame does not grow with the
length of the run.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np


@dataclass
class DepthPrior:
    """Predicted z-depth of a point in its first keyframe (metres, one-sigma metres)."""

    kf_id: int
    depth: float
    sigma: float


class MapPoint:
    """A 3-D point (world frame, metres) and its keyframe observations.

    obs : dict keyframe id -> (uv (2,) level-0 pixel, level of the measurement).
    n_found / n_failed : successful / failed feature alignments when projected.
    prior : the provider's depth of the point in its first keyframe (None without one).
    view_priors : dict keyframe id -> :class:`DepthPrior`, the provider's depth at the point's
        pixel in later keyframes that observe it (``ba_prior_views = "all"``).
    """

    __slots__ = ("id", "pos", "obs", "n_found", "n_failed", "prior", "view_priors", "last_structure_frame")

    def __init__(self, pid: int, pos: np.ndarray, prior: DepthPrior | None = None):
        self.id = pid
        self.pos = np.asarray(pos, dtype=float).reshape(3)
        self.obs: dict[int, tuple[np.ndarray, int]] = {}
        self.n_found = 0
        self.n_failed = 0
        self.prior = prior
        self.view_priors: dict[int, DepthPrior] = {}
        self.last_structure_frame = -1

    def depth_priors(self):
        """Every depth prior of the point: the first keyframe's, then the later views' (oldest first)."""
        first = [] if self.prior is None else [self.prior]
        return first + [self.view_priors[k] for k in sorted(self.view_priors)]

    def __setstate__(self, state):
        # a snapshot's point without view priors loads with none
        _, slots = state if isinstance(state, tuple) else (None, state)
        self.view_priors = {}
        for k, v in slots.items():
            setattr(self, k, v)


@dataclass
class Keyframe:
    """A keyframe: pose, pyramid (float32, level 0 first) and its point ids.

    T_w_c : (4, 4) camera-to-world.
    depth_median / depth_min : scene depth statistics (metres, or map units
    without depth) used by keyframe selection and seed initialisation.
    seq : keyframe sequence number (0, 1, 2, ...).

    The provider's depth is consumed when the keyframe is made (its seeds and depth
    priors) and not kept. Pickled (resume snapshots), a pyramid built from an 8-bit
    image (:func:`~.pyramid.build_pyramid`) is stored as that image and rebuilt on load:
    the same floats, a fifth of the bytes.
    """

    id: int
    T_w_c: np.ndarray
    pyr: list | None
    point_ids: set = field(default_factory=set)
    depth_median: float = 1.0
    depth_min: float = 0.5
    seq: int = 0

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in the world frame."""
        return self.T_w_c[:3, 3]

    def __getstate__(self):
        state = dict(self.__dict__)
        state["pyr"] = pack_pyramid(self.pyr)
        return state

    def __setstate__(self, state):
        state["pyr"] = unpack_pyramid(state["pyr"])
        self.__dict__.update(state)


def pack_pyramid(pyr):
    """``("u8", level-0 uint8 image, n_levels)`` when ``pyr`` is exactly
    ``build_pyramid`` of an 8-bit image, else ``pyr`` itself."""
    from .pyramid import build_pyramid

    if not pyr or isinstance(pyr, tuple):
        return pyr
    im = pyr[0]
    if im.dtype != np.float32 or im.min() < 0 or im.max() > 255 or not np.array_equal(im, np.rint(im)):
        return pyr
    u8 = im.astype(np.uint8)
    rebuilt = build_pyramid(u8, len(pyr))
    if not all(np.array_equal(a, b) for a, b in zip(rebuilt, pyr)):
        return pyr
    return ("u8", u8, len(pyr))


def unpack_pyramid(packed):
    """Inverse of :func:`pack_pyramid`."""
    from .pyramid import build_pyramid

    if isinstance(packed, tuple) and len(packed) == 3 and packed[0] == "u8":
        return build_pyramid(packed[1], packed[2])
    return packed


class Map:
    """The map of one tracking run (a new map is started after a loss)."""

    def __init__(self, window: int):
        self.window = int(window)
        self.keyframes: OrderedDict[int, Keyframe] = OrderedDict()  # active keyframes, oldest first
        self.points: dict[int, MapPoint] = {}  # active points
        self.retired_points: dict[int, np.ndarray] = {}
        #: id -> output T_w_c of keyframes out of the window: where BA left them, moved along by a
        #: later scale correction (:func:`.map_scale.rescale_map`) so that the trajectory stays whole
        self.retired_kfs: dict[int, np.ndarray] = {}
        #: id -> T_w_c of a retired keyframe in the map's current scale, where a scale correction
        #: moved the map after it retired; BA's fixed cameras use it
        self.retired_ba: dict[int, np.ndarray] = {}
        #: keyframe id -> the product of the scale corrections applied to the keyframe after its own
        #: frame was output (the offsets of the frames around it in the output are older than them)
        self.kf_rescaled: dict[int, float] = {}
        #: keyframe id -> (point ids (N,), z-depth (N,), sigma (N,)): BA depth priors that put the
        #: keyframe's road points on the road plane at the camera height (``height_prior_sigma`` > 0)
        self.road_priors: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._next_pid = 0
        self._kf_seq = 0

    def __setstate__(self, state):
        state.setdefault("road_priors", {})  # a snapshot's map without road priors loads with none
        state.setdefault("kf_rescaled", {})
        self.__dict__.update(state)

    # keyframes ----------------------------------------------------------------
    def add_keyframe(self, kf: Keyframe) -> None:
        """Add an active keyframe (numbered in ``seq`` order); the oldest ones beyond the window retire."""
        kf.seq = self._kf_seq
        self._kf_seq += 1
        self.keyframes[kf.id] = kf
        while len(self.keyframes) > self.window:
            self._retire_oldest()

    def _retire_oldest(self) -> None:
        kid, kf = self.keyframes.popitem(last=False)
        self.retired_kfs[kid] = kf.T_w_c.copy()
        self.road_priors.pop(kid, None)
        kf.pyr = None
        for pid in list(kf.point_ids):
            p = self.points.get(pid)
            if p is None:
                continue
            if not any(k in self.keyframes for k in p.obs):
                self.retired_points[pid] = p.pos.copy()
                del self.points[pid]

    @property
    def last_keyframe(self) -> Keyframe | None:
        """The newest active keyframe, or None."""
        return next(reversed(self.keyframes.values())) if self.keyframes else None

    def nearest_keyframes(self, centre: np.ndarray, n: int) -> list[Keyframe]:
        """The ``n`` active keyframes whose centres are closest to ``centre`` (3,), nearest first."""
        kfs = list(self.keyframes.values())
        d = [float(np.linalg.norm(k.centre - centre)) for k in kfs]
        order = np.argsort(d, kind="stable")
        return [kfs[i] for i in order[:n]]

    # points -------------------------------------------------------------------
    def new_point(self, pos: np.ndarray, prior: DepthPrior | None = None) -> MapPoint:
        """A new active point at world position ``pos`` (3,) with an optional depth prior."""
        p = MapPoint(self._next_pid, pos, prior)
        self._next_pid += 1
        self.points[p.id] = p
        return p

    def add_observation(self, pid: int, kf_id: int, uv: np.ndarray, level: int = 0) -> None:
        """Record that keyframe ``kf_id`` observes point ``pid`` at level-0 pixel ``uv`` (2,) measured at ``level``."""
        p = self.points.get(pid)
        kf = self.keyframes.get(kf_id)
        if p is None or kf is None:
            return
        p.obs[kf_id] = (np.asarray(uv, dtype=float).copy(), int(level))
        kf.point_ids.add(pid)

    def remove_observation(self, pid: int, kf_id: int) -> None:
        """Forget one observation; a point no active keyframe observes any more is removed."""
        p = self.points.get(pid)
        if p is None:
            return
        p.obs.pop(kf_id, None)
        p.view_priors.pop(kf_id, None)
        kf = self.keyframes.get(kf_id)
        if kf is not None:
            kf.point_ids.discard(pid)
        if not any(k in self.keyframes for k in p.obs):
            self.remove_point(pid)

    def remove_point(self, pid: int) -> None:
        """Remove an active point and its keyframes' references to it."""
        p = self.points.pop(pid, None)
        if p is None:
            return
        for k in p.obs:
            kf = self.keyframes.get(k)
            if kf is not None:
                kf.point_ids.discard(pid)

    def positions(self, pids: np.ndarray) -> np.ndarray:
        """(N, 3) world positions of active point ids (N,)."""
        if len(pids) == 0:
            return np.zeros((0, 3))
        return np.array([self.points[int(i)].pos for i in pids])

    def all_points(self) -> np.ndarray:
        """(N, 3) every point of this map, active and retired."""
        pts = [p.pos for p in self.points.values()] + list(self.retired_points.values())
        return np.array(pts) if pts else np.zeros((0, 3))

    def all_keyframe_poses(self) -> dict[int, np.ndarray]:
        """Keyframe id -> (4, 4) ``T_w_c`` of every keyframe of this map, active and retired."""
        out = {k: v.copy() for k, v in self.retired_kfs.items()}
        out.update({k: kf.T_w_c.copy() for k, kf in self.keyframes.items()})
        return out
