"""The streaming Python API: dsnvo inside a user's own loop (a ROS node, a notebook, another dataset).

::

    import dsnvo
    from dsnvo.core.camera import PinholeCamera

    cam = PinholeCamera(718.856, 718.856, 607.19, 185.22, 1241, 376)
    with dsnvo.VO(cam, depth="dsn") as vo:
        for image, t in my_frames():               # (H, W) grey or (H, W, 3) RGB uint8
            r = vo.track(image, t)                 # r.T_w_c (4x4 camera-to-world), r.status, r.n_tracked
        poses = vo.trajectory()                    # (N, 4, 4): every frame's latest pose
        kfs, pts = vo.keyframes(), vo.map_points()

It is the front end and keyframe BA of ``dsnvo run`` (same options, same defaults, the
same result frame by frame), without the dataset reader, the output files or the
evaluation. Two things can change a pose after ``track`` returned it, as in a run's
``trajectory.kitti.txt``: the frames tracked while a two-view first map was pending get
their pose when it is made, and the frames tracked before the camera-height scale settles
(``frontend.camera_height``) get the settled scale. ``TrackResult.updated`` lists those
frames with their new pose; :meth:`VO.trajectory` always has the latest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DataError
from dsnvo.core.types import Frame, TrackStatus

__all__ = ["VO", "TrackResult"]


@dataclass
class TrackResult:
    """One tracked frame.

    index : frame number (0, 1, ...). timestamp : seconds. T_w_c : (4, 4) camera-to-world pose.
    status : ``TrackStatus`` name (TRACKING, WEAK, INITIALIZING, LOST, ...). n_tracked : features
    tracked. is_keyframe : this frame became a keyframe. updated : frame index -> (4, 4) new pose of
    earlier frames whose pose changed with this one (module docstring).
    """

    index: int
    timestamp: float
    T_w_c: np.ndarray
    status: str
    n_tracked: int
    is_keyframe: bool
    updated: dict = field(default_factory=dict)


class _Rig:
    """What the pipeline's option resolution asks of a dataset reader: the rig height."""

    def __init__(self, camera_height: float):
        self.camera_height = camera_height


class VO:
    """Monocular VO with a learned depth prior, one frame at a time (module docstring).

    Parameters
    ----------
    camera : PinholeCamera
        The camera (its ``baseline`` for ``depth="stereo"``, which needs ``right`` images).
    depth : str
        Depth provider spec, as ``dsnvo run --depth`` (``dsn``, ``onnx:FILE``, ``stereo``, ``none``, ...).
    config : PipelineOptions, optional
        Front end, back end and depth options (default: ``dsnvo run``'s defaults); ``depth``
        replaces its ``depth.provider``.
    camera_height : float
        Height of the camera above the road, metres, for the map's camera-height scale when
        ``frontend.camera_height`` is -1 (its default): the KITTI rig's 1.65 m by default; 0: none.
    seed : int, optional
        Random seed of the two-view RANSAC (default: ``config.run.seed``).
    """

    def __init__(self, camera: PinholeCamera, depth: str = "dsn", config=None, *, camera_height: float = 1.65,
                 seed: int | None = None):
        import cv2

        from dsnvo.frontend import make_frontend
        from dsnvo.pipeline.config import PipelineOptions
        from dsnvo.pipeline.run import frontend_options
        from dsnvo.pipeline.sources import make_depth_provider, set_threads, validate_provider_spec

        if not isinstance(camera, PinholeCamera):
            raise ConfigError(f"camera must be a dsnvo.core.camera.PinholeCamera, got {type(camera).__name__}")
        cfg = dataclasses.replace(config or PipelineOptions())
        cfg.depth = dataclasses.replace(cfg.depth, provider=depth)
        validate_provider_spec(depth)
        if seed is not None:
            cfg.run = dataclasses.replace(cfg.run, seed=int(seed))
        set_threads(cfg.run.threads)
        cv2.setRNGSeed(int(cfg.run.seed))
        np.random.seed(cfg.run.seed % 2**32)
        self.cfg = cfg
        self.camera = camera
        self.provider = make_depth_provider(cfg, camera)
        self._vo = make_frontend(cfg.run.frontend, camera, frontend_options(cfg, _Rig(camera_height)),
                                 seed=int(cfg.run.seed))
        if cfg.run.frontend == "semidirect":
            from dsnvo.frontend.warmup import warm_up

            warm_up()
        self._poses: list[np.ndarray] = []
        self._n = 0
        self._closed = False

    def track(self, image: np.ndarray, timestamp: float | None = None, right: np.ndarray | None = None) -> TrackResult:
        """Track one frame: ``image`` (H, W) grey or (H, W, 3) RGB uint8 of the camera; ``right`` the
        right camera's image (``depth="stereo"``); ``timestamp`` seconds (default: the frame number)."""
        from dsnvo.pipeline.ba import ba_step
        from dsnvo.pipeline.run import process_frame

        if self._closed:
            raise ConfigError("VO.track after close()")
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
            raise DataError(f"frame {self._n}: image must be (H, W) or (H, W, 3) uint8, got {img.shape} {img.dtype}")
        color = img if img.ndim == 3 else None
        grey = img if img.ndim == 2 else _grey(img)
        r = None if right is None else np.asarray(right)
        if r is not None and r.ndim == 3:
            r = _grey(r)
        frame = Frame(self._n, float(self._n if timestamp is None else timestamp), grey, r, color)
        res, _ = process_frame(self._vo, frame, self.provider, self.camera, self.cfg.depth)
        if res.is_keyframe and self.cfg.backend.enabled:
            ba_step(self._vo, self.cfg.backend)
        self._poses.append(res.T_w_c.copy())
        updated = {int(i): T.copy() for i, T, _ in list(res.recovered or []) + list(getattr(res, "rescaled", None) or [])}
        for i, T in updated.items():
            self._poses[i] = T
        self._n += 1
        return TrackResult(res.index, res.timestamp, res.T_w_c.copy(), TrackStatus(res.status).name, int(res.n_tracked),
                           bool(res.is_keyframe), updated)

    def trajectory(self) -> np.ndarray:
        """(N, 4, 4) the latest pose of every frame tracked so far."""
        return np.array(self._poses).reshape(-1, 4, 4)

    def keyframes(self) -> dict[int, np.ndarray]:
        """Frame index -> (4, 4) ``T_w_c`` of every keyframe so far (after BA)."""
        return self._vo.keyframe_poses()

    def map_points(self) -> np.ndarray:
        """(N, 3) the map points (world frame) of every map so far."""
        return self._vo.map_points()

    @property
    def scale(self) -> float:
        """The camera-height scale correction applied so far (1: none, or the scale is off)."""
        return float(getattr(self._vo, "scale_correction", 1.0))

    def close(self) -> None:
        """Release the depth provider's resources; later ``track`` calls raise."""
        close = getattr(self.provider, "close", None)
        if callable(close):
            close()
        self._closed = True

    def __enter__(self) -> "VO":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _grey(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
