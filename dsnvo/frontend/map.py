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

from dsnvo.core.types import DepthMap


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
    """

    __slots__ = ("id", "pos", "obs", "n_found", "n_failed", "prior", "last_structure_frame")

    def __init__(self, pid: int, pos: np.ndarray, prior: DepthPrior | None = None):
        self.id = pid
        self.pos = np.asarray(pos, dtype=float).reshape(3)
        self.obs: dict[int, tuple[np.ndarray, int]] = {}
        self.n_found = 0
        self.n_failed = 0
        self.prior = prior
        self.last_structure_frame = -1


@dataclass
class Keyframe:
    """A keyframe: pose, pyramid (float32, level 0 first), depth map and its point ids.

    T_w_c : (4, 4) camera-to-world. depth : the provider's depth at this frame or None.
    depth_median / depth_min : scene depth statistics (metres, or map units
    without depth) used by keyframe selection and seed initialisation.
    seq : keyframe sequence number (0, 1, 2, ...).
    """

    id: int
    T_w_c: np.ndarray
    pyr: list | None
    depth: DepthMap | None = None
    point_ids: set = field(default_factory=set)
    depth_median: float = 1.0
    depth_min: float = 0.5
    seq: int = 0

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in the world frame."""
        return self.T_w_c[:3, 3]


class Map:
    """The map of one tracking session (a new map is started after a loss)."""

    def __init__(self, window: int):
        self.window = int(window)
        self.keyframes: OrderedDict[int, Keyframe] = OrderedDict()  # active keyframes, oldest first
        self.points: dict[int, MapPoint] = {}  # active points
        self.retired_points: dict[int, np.ndarray] = {}
        self.retired_kfs: dict[int, np.ndarray] = {}  # id -> T_w_c of keyframes out of the window
        self._next_pid = 0
        self._kf_seq = 0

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
