"""Trajectory files: KITTI (12 numbers, row-major 3x4 ``T_w_c`` per line) and TUM.

TUM lines are ``timestamp tx ty tz qx qy qz qw`` (Hamilton quaternion, scalar
last, camera-to-world). Numbers are written with ``%.17g`` (round-trip exact
float64), so ``read(write(x)) == x``. Writers are atomic (temp file +
``os.replace``); :class:`TrajectoryAppender` flushes and fsyncs every line so a
crash leaves a valid, shorter file.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from dsnvo.core.fileio import atomic_write_bytes, atomic_write_text  # noqa: F401 (re-exported)
from dsnvo.core.errors import ConfigError, file_error
from dsnvo.core.lie import SE3
from dsnvo.core.types import Trajectory

__all__ = [
    "read_kitti_poses",
    "write_kitti_poses",
    "read_tum",
    "write_tum",
    "read_trajectory",
    "write_trajectory",
    "TrajectoryAppender",
    "atomic_write_text",
    "atomic_write_bytes",
    "rotation_to_quaternion",
    "quaternion_to_rotation",
]

_FMT = "%.17g"


# ----------------------------------------------------------------------------- quaternions
def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion ``(qx, qy, qz, qw)`` with ``qw >= 0`` (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        S = np.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / S, (R[0, 2] - R[2, 0]) / S, (R[1, 0] - R[0, 1]) / S, 0.25 * S]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        S = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * S, (R[0, 1] + R[1, 0]) / S, (R[0, 2] + R[2, 0]) / S, (R[2, 1] - R[1, 2]) / S]
    elif R[1, 1] > R[2, 2]:
        S = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / S, 0.25 * S, (R[1, 2] + R[2, 1]) / S, (R[0, 2] - R[2, 0]) / S]
    else:
        S = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / S, (R[1, 2] + R[2, 1]) / S, 0.25 * S, (R[1, 0] - R[0, 1]) / S]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion ``(qx, qy, qz, qw)`` (normalised here) -> 3x3 rotation."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ----------------------------------------------------------------------------- parsing
def _rows(path: Path, n: int, what: str) -> list[np.ndarray]:
    if not path.exists():
        raise file_error(path, "trajectory file does not exist")
    rows = []
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != n:
                hint = f" ({what})" if what else ""
                raise file_error(path, f"must have {n} entries per row{hint}, got {len(parts)}", lineno)
            try:
                vals = np.array([float(p) for p in parts])
            except ValueError:
                raise file_error(path, f"not a number in {s[:60]!r}", lineno) from None
            if not np.all(np.isfinite(vals)):
                raise file_error(path, "non-finite value", lineno)
            rows.append(vals)
    return rows


def read_kitti_poses(path, timestamps=None) -> Trajectory:
    """KITTI pose file -> :class:`Trajectory` (timestamps default to 0.1 s steps).

    Raises :class:`DataError` naming the file and line for a row without 12 numbers.
    With ``timestamps`` of a different length the overlap is kept (with a warning).
    """
    path = Path(path)
    rows = _rows(path, 12, "")
    poses = np.array(rows).reshape(-1, 3, 4) if rows else np.zeros((0, 3, 4))
    if timestamps is None:
        ts = np.arange(len(poses)) * 0.1
    else:
        ts = np.asarray(timestamps, float).reshape(-1)
        if len(ts) != len(poses):
            n = min(len(ts), len(poses))
            warnings.warn(f"{path}: {len(poses)} poses but {len(ts)} timestamps; keeping the first {n}", stacklevel=2)
            ts, poses = ts[:n], poses[:n]
    return Trajectory(ts, poses)


def write_kitti_poses(path, traj: Trajectory) -> None:
    """Write ``traj`` as KITTI poses (12 numbers per line, ``%.17g``), atomically."""
    M = np.asarray(traj.poses)[:, :3, :].reshape(-1, 12)
    atomic_write_text(path, "".join(" ".join(_FMT % v for v in r) + "\n" for r in M))


def _tum_line(t: float, T: np.ndarray) -> str:
    q = rotation_to_quaternion(T[:3, :3])
    vals = [t, *T[:3, 3], *q]
    return " ".join(_FMT % v for v in vals) + "\n"


def read_tum(path) -> Trajectory:
    """TUM file (``t tx ty tz qx qy qz qw`` per line) -> :class:`Trajectory`."""
    path = Path(path)
    rows = _rows(path, 8, "t tx ty tz qx qy qz qw")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    ts = np.zeros(len(rows))
    for k, r in enumerate(rows):
        if np.linalg.norm(r[4:]) < 1e-12:
            raise file_error(path, "zero quaternion", k + 1)
        ts[k] = r[0]
        poses[k, :3, :3] = quaternion_to_rotation(r[4:])
        poses[k, :3, 3] = r[1:4]
    return Trajectory(ts, poses)


def write_tum(path, traj: Trajectory) -> None:
    """Write ``traj`` in TUM format, atomically."""
    atomic_write_text(path, "".join(_tum_line(t, T) for t, T in zip(traj.timestamps, traj.poses)))


def read_trajectory(path, fmt: str = "kitti", timestamps=None) -> Trajectory:
    """Read a trajectory in ``fmt`` = "kitti" | "tum"."""
    if fmt == "kitti":
        return read_kitti_poses(path, timestamps)
    if fmt == "tum":
        return read_tum(path)
    raise ConfigError(f"trajectory format must be kitti or tum, got {fmt!r}")


def write_trajectory(path, traj: Trajectory, fmt: str = "kitti") -> None:
    """Write ``traj`` in ``fmt`` = "kitti" (12 numbers per line, no timestamps) or "tum", atomically.

    Raises
    ------
    ConfigError
        For another format name.
    """
    if fmt == "kitti":
        return write_kitti_poses(path, traj)
    if fmt == "tum":
        return write_tum(path, traj)
    raise ConfigError(f"trajectory format must be kitti or tum, got {fmt!r}")


class TrajectoryAppender:
    """Append poses one line at a time (flush each, fsync unless told otherwise), e.g. while tracking.

    ``append(timestamp, T_w_c)`` with ``T_w_c`` an :class:`SE3` or 4x4/3x4
    matrix. The file is truncated on open, unless ``append=True`` (continuing
    a resumed run). Use as a context manager.
    """

    def __init__(self, path, fmt: str = "kitti", append: bool = False):
        if fmt not in ("kitti", "tum"):
            raise ConfigError(f"trajectory format must be kitti or tum, got {fmt!r}")
        self.path = Path(path)
        self.fmt = fmt
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a" if append else "w", encoding="utf-8")
        self.count = 0

    def append(self, timestamp: float, T_w_c, sync: bool = True) -> None:
        """Append one pose and flush it, so a killed process keeps every written line; with
        ``sync`` also fsync, so a machine crash does too.

        Parameters
        ----------
        timestamp : float
            Seconds (written in the TUM format only).
        T_w_c : SE3 or array_like
            Camera-to-world pose, an :class:`SE3` or a (4, 4) / (3, 4) matrix.
        sync : bool
            ``os.fsync`` after the write (~1 ms).
        """
        M = T_w_c.matrix() if isinstance(T_w_c, SE3) else np.asarray(T_w_c, float)
        if M.shape == (3, 4):
            M = np.vstack([M, [0, 0, 0, 1]])
        if self.fmt == "kitti":
            line = " ".join(_FMT % v for v in M[:3, :].reshape(-1)) + "\n"
        else:
            line = _tum_line(float(timestamp), M)
        self._f.write(line)
        self._f.flush()
        if sync:
            os.fsync(self._f.fileno())
        self.count += 1

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._f.closed:
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
