"""Plain data passed between stages: frames, depth maps, trajectories."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from .lie import SE3


class TrackStatus(enum.IntEnum):
    """Per-frame tracking status written with every trajectory."""

    INIT = 0  #: map initialised at this frame
    GOOD = 1  #: tracked with enough inliers
    WEAK = 2  #: tracked, but few inliers or a sharp drop
    RELOCALIZED = 3  #: lost, then recovered against a recent keyframe
    NEW_MAP = 4  #: lost, relocalisation failed, a new map was started here
    LOST = 5  #: no pose could be estimated; pose is a constant-velocity guess
    DROPPED = 6  #: frame could not be read (corrupt/missing file); pose predicted
    INITIALIZING = 7  #: monocular map not initialised yet (waiting for parallax); pose unknown
    RECOVERED = 8  #: waited for a two-view map (INITIALIZING / LOST); pose recovered from its tracks once it was made

    @property
    def tracked(self) -> bool:
        """True for statuses with an estimated pose (INIT, GOOD, WEAK, RELOCALIZED, RECOVERED)."""
        return self in (TrackStatus.INIT, TrackStatus.GOOD, TrackStatus.WEAK, TrackStatus.RELOCALIZED,
                        TrackStatus.RECOVERED)


@dataclass
class DepthMap:
    """Metric z-depth image.

    Attributes
    ----------
    depth : (H, W) float32, metres along the optical axis. A pixel is
        *invalid* when it is 0, negative, NaN or inf; :meth:`valid` gives the mask.
    sigma : optional (H, W) float32, one-sigma uncertainty of ``depth`` in
        metres (same validity rule). ``None`` when the provider has none.
    """

    depth: np.ndarray
    sigma: np.ndarray | None = None

    def __post_init__(self):
        self.depth = np.asarray(self.depth, dtype=np.float32)
        if self.depth.ndim != 2:
            raise ValueError(f"DepthMap.depth must be 2-D, got shape {self.depth.shape}")
        if self.sigma is not None:
            self.sigma = np.asarray(self.sigma, dtype=np.float32)
            if self.sigma.shape != self.depth.shape:
                raise ValueError("DepthMap.sigma must have the shape of depth")

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the depth image."""
        return self.depth.shape  # type: ignore[return-value]

    def valid(self) -> np.ndarray:
        """Boolean mask of finite, strictly positive depth."""
        d = self.depth
        return np.isfinite(d) & (d > 0)

    def sample(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Nearest-pixel depth (and sigma) at pixels (N, 2); invalid -> NaN."""
        uv = np.asarray(uv, dtype=float)
        h, w = self.depth.shape
        u = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
        v = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
        d = self.depth[v, u].astype(float)
        ok = np.isfinite(d) & (d > 0)
        d = np.where(ok, d, np.nan)
        s = None
        if self.sigma is not None:
            s = self.sigma[v, u].astype(float)
            s = np.where(ok & np.isfinite(s) & (s > 0), s, np.nan)
        return d, s


@dataclass
class Frame:
    """One camera frame.

    ``image`` is the left grey image (H, W) uint8; ``right`` the right grey
    image of a stereo pair or ``None``; ``color`` an optional (H, W, 3) uint8
    RGB image of the same camera; ``depth_gt`` ground-truth depth if the
    dataset has it; ``timestamp`` in seconds.
    """

    index: int
    timestamp: float
    image: np.ndarray
    right: np.ndarray | None = None
    color: np.ndarray | None = None
    depth_gt: DepthMap | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the image."""
        return self.image.shape[:2]  # type: ignore[return-value]


@dataclass
class Trajectory:
    """Timestamped camera poses ``T_w_c``.

    Attributes
    ----------
    timestamps : (N,) float64 seconds, non-decreasing.
    poses : (N, 4, 4) float64 homogeneous ``T_w_c`` matrices.
    keyframe : (N,) bool, frame was made a keyframe.
    status : (N,) int8 :class:`TrackStatus` values.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    keyframe: np.ndarray = field(default=None)  # type: ignore[assignment]
    status: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        poses = np.asarray(self.poses, dtype=np.float64)
        if poses.ndim == 2 and poses.shape[1] == 12:
            full = np.tile(np.eye(4), (len(poses), 1, 1))
            full[:, :3, :] = poses.reshape(-1, 3, 4)
            poses = full
        if poses.shape[1:] == (3, 4):
            full = np.tile(np.eye(4), (len(poses), 1, 1))
            full[:, :3, :] = poses
            poses = full
        if len(poses) == 0:
            poses = np.zeros((0, 4, 4))
        self.poses = poses
        n = len(self.poses)
        if len(self.timestamps) != n:
            raise ValueError(f"Trajectory: {len(self.timestamps)} timestamps for {n} poses")
        self.keyframe = np.zeros(n, bool) if self.keyframe is None else np.asarray(self.keyframe, bool)
        self.status = (
            np.full(n, int(TrackStatus.GOOD), np.int8) if self.status is None else np.asarray(self.status, np.int8)
        )

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres in the world frame."""
        return self.poses[:, :3, 3]

    def pose(self, i: int) -> SE3:
        """Pose ``T_w_c`` of entry ``i`` as an :class:`SE3`."""
        return SE3.from_matrix(self.poses[i])

    def subset(self, mask_or_idx) -> "Trajectory":
        """The entries selected by a boolean mask or an index array (timestamps, poses, keyframe flags, status).

        Parameters
        ----------
        mask_or_idx : array_like
            (N,) bool mask or integer indices into this trajectory.
        """
        idx = np.asarray(mask_or_idx)
        return Trajectory(self.timestamps[idx], self.poses[idx], self.keyframe[idx], self.status[idx])

    def tracked(self) -> np.ndarray:
        """(N,) bool mask of poses whose status is tracked (:attr:`TrackStatus.tracked`)."""
        return np.isin(self.status, [int(s) for s in TrackStatus if s.tracked])

    def keyframes(self) -> "Trajectory":
        """The keyframe entries only (``subset(keyframe)``)."""
        return self.subset(self.keyframe)

    def path_length(self) -> float:
        """Length of the path through the camera centres (sum of consecutive distances, world units); 0 below two poses."""
        p = self.positions
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0

    @classmethod
    def from_se3(cls, timestamps, poses: list[SE3], **kw) -> "Trajectory":
        """Trajectory from timestamps and a list of :class:`SE3` poses ``T_w_c``.

        Parameters
        ----------
        timestamps : array_like
            (N,) seconds.
        poses : list of SE3
            N camera-to-world poses (an empty list gives a (0, 4, 4) array).
        **kw
            ``keyframe`` / ``status`` arrays, passed to the constructor.
        """
        return cls(np.asarray(timestamps), np.stack([p.matrix() for p in poses]) if poses else np.zeros((0, 4, 4)), **kw)
