"""Core value types (numpy only): Lie groups, camera, frames, depth, trajectories."""

from .bundle import BAProblem, BAResult
from .camera import PinholeCamera
from .errors import (
    BackendError,
    CheckpointError,
    ConfigError,
    DataError,
    DepthError,
    DsnvoError,
    EvalError,
    TrackingError,
    file_error,
)
from .lie import SE3, Sim3, hat, so3_exp, so3_log
from .types import DepthMap, Frame, TrackStatus, Trajectory

__all__ = [
    "BAProblem", "BAResult", "PinholeCamera", "SE3", "Sim3", "hat", "so3_exp", "so3_log",
    "DepthMap", "Frame", "TrackStatus", "Trajectory", "DsnvoError", "ConfigError", "DataError",
    "DepthError", "CheckpointError", "EvalError", "TrackingError", "BackendError", "file_error",
]
