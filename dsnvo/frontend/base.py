"""What every front end offers the pipeline: :class:`FrontEnd` and :class:`FrameResult`.

Two front ends implement :class:`FrontEnd`: the semi-direct CNN-SVO
(:class:`dsnvo.frontend.vo.SemiDirectVO`, ``run.frontend = "semidirect"``) and
the OpenCV baseline (:class:`dsnvo.frontend.classical.ClassicalVO`,
``"classical"``, no depth prior, no bundle adjustment). The pipeline builds
one with :func:`dsnvo.frontend.factory.make_frontend` and only calls the protocol's methods.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Union, runtime_checkable

import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DataError
from dsnvo.core.types import DepthMap, Frame, TrackStatus

#: ``run.frontend`` values understood by :func:`make_frontend`.
FRONTENDS = ("semidirect", "classical")

#: What ``process`` accepts as depth: a map, None (no depth source) or a zero-argument callable.
DepthInput = Union[DepthMap, None, Callable[[], Union[DepthMap, None]]]


@dataclass
class FrameResult:
    """Output of one frame.

    index : frame index. timestamp : seconds.
    T_w_c : (4, 4) camera-to-world pose (metres with depth, map units without).
    status : the frame's :class:`~dsnvo.core.types.TrackStatus`.
    n_tracked : inlier features after pose optimisation.
    is_keyframe : the frame became a keyframe.
    timings : seconds per stage that ran: ``pyramid``, ``align`` (sparse image
        alignment), ``reproject+pose`` (reprojection, feature alignment, pose
        optimisation), ``reloc``, ``standby`` (monocular standby initialisation),
        ``structure``, ``mapping`` (keyframe, seeds, depth filter), ``init``
        (``classical`` for the baseline).
    recovered : ``(index, T_w_c, inliers)`` of earlier frames of this map's two-view
        initialisation whose pose was unknown when they were returned (INITIALIZING or LOST)
        and is recovered now that the map exists (``frontend.init_recover_poses``); their
        status becomes RECOVERED.
    rescaled : ``(index, T_w_c, scale)`` of earlier frames whose pose the camera-height scale
        replaced when it settled (:attr:`SemiDirectVO.scale_pending`: they were held back);
        their status is kept.
    """

    index: int
    timestamp: float
    T_w_c: np.ndarray
    status: TrackStatus
    n_tracked: int
    is_keyframe: bool
    timings: dict[str, float] = field(default_factory=dict)
    recovered: list = field(default_factory=list)
    rescaled: list = field(default_factory=list)


class LazyDepth:
    """The depth of one frame, computed on first use (``process`` may be given a callable).

    The front end asks for the depth only where it consumes it: a new keyframe's
    seeds (and their BA depth priors), a new map, the initialisation. Whether a
    depth source exists at all (``depth is None`` or not) decides the mode
    (monocular standby initialisation, new maps from depth) without computing it.

    Parameters
    ----------
    src : a :class:`DepthMap`, or a zero-argument callable returning ``DepthMap | None``.
    shape : (H, W) the map must have. index : frame index, for the error message.
    scale : factor applied to the depth and its sigma (the map's camera-height correction).
    factor : optional callable, depth (H, W) -> per-pixel factor applied after ``scale`` to the depth
        and its sigma (the online range correction, :mod:`.depth_correction`).
    """

    __slots__ = ("_src", "_value", "_done", "_shape", "_index", "_scale", "_factor")

    def __init__(self, src, shape, index, scale: float = 1.0, factor=None):
        self._src, self._shape, self._index, self._scale = src, shape, index, float(scale)
        self._factor = factor
        self._done = False
        self._value = None

    @property
    def is_callable(self) -> bool:
        """True when the depth is computed on first use."""
        return callable(self._src)

    def get(self) -> DepthMap | None:
        """The depth (computed once); raises :class:`DataError` when its shape is not the image's."""
        if not self._done:
            self._value = self._src() if callable(self._src) else self._src
            self._done = True
            if self._value is not None and self._value.shape != self._shape:
                raise DataError(f"frame {self._index}: depth shape {self._value.shape} does not match the image {self._shape}")
            if self._value is not None and (self._scale != 1.0 or self._factor is not None):
                d = self._value
                f = self._scale if self._factor is None else self._scale * self._factor(d.depth * self._scale)
                self._value = DepthMap((d.depth * f).astype(d.depth.dtype),
                                       None if d.sigma is None else (d.sigma * f).astype(d.sigma.dtype))
        return self._value


def resolve_depth(depth) -> DepthMap | None:
    """The value of a :class:`LazyDepth` (computed now), or ``depth`` itself."""
    return depth.get() if isinstance(depth, LazyDepth) else depth


@runtime_checkable
class FrontEnd(Protocol):
    """A monocular front end: frames in, poses and a map out.

    Attributes
    ----------
    camera : the :class:`PinholeCamera` of the frames.
    lazy_depth : True when ``process`` accepts a callable depth and calls it only
        where the depth is consumed; False when it must be given the value.
    """

    camera: PinholeCamera
    lazy_depth: bool

    def process(self, frame: Frame, depth: DepthInput) -> FrameResult:
        """Track one frame (in order); never raises on a hard frame, only on malformed input."""
        ...

    def process_dropped(self, index: int, timestamp: float) -> FrameResult:
        """A frame that could not be read: a predicted pose, status DROPPED."""
        ...

    def keyframe_poses(self) -> dict[int, np.ndarray]:
        """Frame index -> (4, 4) ``T_w_c`` of every keyframe of the run."""
        ...

    def map_points(self) -> np.ndarray:
        """(N, 3) map points (world) of the run."""
        ...

    def ba_problem(self, window: int = 10, depth_priors: bool = True, retired: bool = True) -> BAProblem | None:
        """The local bundle-adjustment window of the current map, or None (no BA)."""
        ...

    def apply_ba(self, problem: BAProblem, result: BAResult, snapshot_next_pid: int | None = None) -> None:
        """Write a bundle-adjustment result back into the map."""
        ...
