"""KITTI Odometry reader: ``ROOT/sequences/NN/{image_0..3, calib.txt, times.txt}``, ``ROOT/poses/NN.txt``.

Only what is on disk is assumed: frame count = rows of ``times.txt``; the camera
comes from ``calib.txt`` (P0, or P2 for colour; baseline from P1 / P3) and the
image size from the first image. Synthetic sequences written by
:mod:`dsnvo.data.synthetic` add ``depth_0/NNNNNN.png`` (KITTI Depth format), loaded
into ``Frame.depth_gt``.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DataError, file_error
from dsnvo.core.types import Frame, Trajectory

from .kitti_depth import read_depth_png
from .trajio import read_kitti_poses

__all__ = ["read_calib", "read_times", "read_camera_images", "FrameSequence", "KittiOdometry", "DroppedFrame",
           "FrameReadError", "KITTI_CAMERA_HEIGHT"]


#: height of the KITTI rig's cameras above the road, metres
KITTI_CAMERA_HEIGHT = 1.65


class FrameReadError(DataError):
    """A frame's image file is missing or unreadable; ``path`` names it."""

    def __init__(self, path, message: str):
        super().__init__(f"{path}: {message}")
        self.path = Path(path)
        self.reason = message


@dataclass(frozen=True)
class DroppedFrame:
    """A frame that could not be read, yielded by :meth:`KittiOdometry.iter_frames` in its place.

    index : frame number; timestamp : seconds (from times.txt); path : the file
    that failed; reason : one-line explanation.
    """

    index: int
    timestamp: float
    path: Path
    reason: str


def read_calib(path) -> dict[str, np.ndarray]:
    """Parse a KITTI ``calib.txt``: ``KEY: numbers`` per line.

    ``P0``..``P3`` and ``Tr`` become 3x4 float64 arrays (12 numbers required),
    other keys flat arrays. ``P0`` is required. Errors name file and line, e.g.
    ``calib.txt:2: P1 must have 12 numbers, got 11``.
    """
    path = Path(path)
    if not path.exists():
        raise file_error(path, "calibration file does not exist")
    out: dict[str, np.ndarray] = {}
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s:
                continue
            if ":" not in s:
                raise file_error(path, f"expected 'KEY: numbers', got {s[:40]!r}", lineno)
            key, rest = s.split(":", 1)
            key = key.strip()
            try:
                vals = np.array([float(x) for x in rest.split()], dtype=np.float64)
            except ValueError:
                raise file_error(path, f"{key} has a value that is not a number", lineno) from None
            if key in ("P0", "P1", "P2", "P3", "Tr"):
                if vals.size != 12:
                    raise file_error(path, f"{key} must have 12 numbers, got {vals.size}", lineno)
                if not np.all(np.isfinite(vals)):
                    raise file_error(path, f"{key} has a non-finite value", lineno)
                out[key] = vals.reshape(3, 4)
            else:
                out[key] = vals
    if "P0" not in out:
        raise file_error(path, "no P0 line (KITTI calib.txt needs P0..P3)")
    return out


def read_times(path) -> np.ndarray:
    """Parse ``times.txt`` (one timestamp in seconds per line) -> (N,) float64.

    Empty file -> :class:`DataError`; non-increasing (duplicate or backwards)
    timestamps -> ``warnings.warn`` naming the file, values kept.
    """
    path = Path(path)
    if not path.exists():
        raise file_error(path, "timestamps file does not exist")
    vals = []
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s:
                continue
            parts = s.split()
            if len(parts) != 1:
                raise file_error(path, f"expected one timestamp per line, got {len(parts)} values", lineno)
            try:
                v = float(parts[0])
            except ValueError:
                raise file_error(path, f"timestamp is not a number: {parts[0][:40]!r}", lineno) from None
            if not np.isfinite(v):
                raise file_error(path, "timestamp is not finite", lineno)
            vals.append(v)
    if not vals:
        raise file_error(path, "no timestamps (empty file)")
    t = np.array(vals, dtype=np.float64)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        warnings.warn(
            f"{path}: {bad.size} non-increasing timestamp(s), first at line {bad[0] + 2}; values kept",
            stacklevel=2,
        )
    return t


def _read_image(path: Path, color: bool) -> np.ndarray:
    if not path.exists():
        raise FrameReadError(path, "image file is missing")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FrameReadError(path, "image file is corrupt or not a PNG")
    return img


def read_camera_images(left: Path, right: Path | None, color: bool, size_hw: tuple[int, int], what: str):
    """``(grey, right grey or None, RGB or None)`` of one frame's left (and right) image files.

    :class:`FrameReadError` (a dropped frame) for a missing, corrupt or wrongly sized left image; a
    right image whose size differs from the left is a broken dataset for every stereo consumer, so
    that one is a :class:`DataError` that stops the run. ``what`` names the image size's owner.
    """
    rgb = None
    if color:
        bgr = _read_image(left, True)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    else:
        grey = _read_image(left, False)
    if grey.shape != tuple(size_hw):
        raise FrameReadError(left, f"image size {grey.shape[1]}x{grey.shape[0]} differs from the {what}'s "
                                   f"{size_hw[1]}x{size_hw[0]}")
    r = None
    if right is not None:
        rb = _read_image(right, color)
        r = cv2.cvtColor(rb, cv2.COLOR_BGR2GRAY) if color else rb
        if r.shape != grey.shape:
            raise file_error(right, f"right image size {r.shape[1]}x{r.shape[0]} differs from left image {left} "
                                    f"size {grey.shape[1]}x{grey.shape[0]} (stereo needs equal sizes)")
    return grey, r, rgb


class FrameSequence:
    """What every sequence reader shares: iteration over its frames, a frame that cannot be read
    yielded as a :class:`DroppedFrame`. A reader gives ``num_frames``, ``timestamps`` and ``frame(i)``."""

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame | DroppedFrame]:
        """Lazily yield frames ``start..stop-1`` in order; unreadable ones as :class:`DroppedFrame`."""
        stop = self.num_frames if stop is None else min(int(stop), self.num_frames)
        for i in range(max(0, int(start)), stop):
            try:
                yield self.frame(i)
            except FrameReadError as e:
                yield DroppedFrame(i, float(self.timestamps[i]), e.path, e.reason)

    def __iter__(self):
        return self.iter_frames()

    def __len__(self) -> int:
        return self.num_frames


class KittiOdometry(FrameSequence):
    """One KITTI Odometry sequence, read lazily.

    Parameters
    ----------
    root : dataset root holding ``sequences/`` and (optionally) ``poses/``.
    seq : sequence name ("06", or an int formatted ``%02d``, or a synthetic name like "sim00").
    color : read ``image_2`` (camera from P2) instead of grey ``image_0`` (P0);
        ``Frame.image`` is then the grey conversion and ``Frame.color`` RGB.
    stereo : also read the right image (``image_1`` / ``image_3``); ``None`` =
        when the folder exists. The camera's ``baseline`` (from P1 / P3) is set
        only when stereo is on.
    """

    def __init__(self, root, seq, *, color: bool = False, stereo: bool | None = None):
        self.root = Path(root)
        self.seq = f"{seq:02d}" if isinstance(seq, int) else str(seq)
        self.seq_dir = self.root / "sequences" / self.seq
        self.color = bool(color)
        if not self.seq_dir.is_dir():
            raise DataError(
                f"no KITTI sequence at {self.seq_dir}; put KITTI Odometry data there "
                f"(ROOT/sequences/NN/image_0, calib.txt, times.txt from cvlibs.net) or render a synthetic "
                f"preset with `dsnvo data synth --seq sim00 --out {self.root}` (presets sim00..sim06)"
            )
        left_name, right_name = ("image_2", "image_3") if self.color else ("image_0", "image_1")
        self.left_dir = self.seq_dir / left_name
        self.right_dir = self.seq_dir / right_name
        self.depth_dir = self.seq_dir / "depth_0"
        if not self.left_dir.is_dir():
            raise file_error(self.left_dir, "image folder is missing")
        first = sorted(self.left_dir.glob("*.png"))
        if not first:
            raise file_error(self.left_dir, "image folder has no PNG images")
        right_present = self.right_dir.is_dir() and any(self.right_dir.glob("*.png"))
        if stereo is None:
            stereo = right_present
        elif stereo and not right_present:
            raise file_error(self.right_dir, "stereo requested but the right image folder is missing or empty")
        self.has_right = bool(stereo)
        self.has_depth = self.depth_dir.is_dir()
        self.calib_path = self.seq_dir / "calib.txt"
        self.calib = read_calib(self.calib_path)
        self.timestamps = read_times(self.seq_dir / "times.txt")
        kl, kr = ("P2", "P3") if self.color else ("P0", "P1")
        if kl not in self.calib:
            raise file_error(self.calib_path, f"no {kl} line (needed for {left_name})")
        if self.has_right and kr not in self.calib:
            raise file_error(self.calib_path, f"no {kr} line (needed for stereo {right_name})")
        img = cv2.imread(str(first[0]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise file_error(first[0], "not a readable image (needed for the image size)")
        h, w = img.shape[:2]
        self.camera = PinholeCamera.from_kitti(self.calib[kl], w, h, self.calib[kr] if self.has_right else None)

    # ----------------------------------------------------------------------------------
    @property
    def camera_height(self) -> float:
        """Height of the cameras above the road, metres: the one a synthetic sequence's
        ``config.json`` records, else the KITTI rig's (:data:`KITTI_CAMERA_HEIGHT`)."""
        cfg = self.seq_dir / "config.json"
        if cfg.is_file():
            try:
                h = float(json.loads(cfg.read_text()).get("camera_height", KITTI_CAMERA_HEIGHT))
            except (ValueError, TypeError, AttributeError):
                return KITTI_CAMERA_HEIGHT
            return h if h > 0 else KITTI_CAMERA_HEIGHT
        return KITTI_CAMERA_HEIGHT

    @property
    def colour_dir(self) -> Path:
        """The left colour camera's folder (``image_2``), whether or not it exists."""
        return self.seq_dir / "image_2"

    @property
    def num_frames(self) -> int:
        """Number of frames = rows of times.txt."""
        return len(self.timestamps)

    def __repr__(self) -> str:
        return f"KittiOdometry({self.seq_dir}, frames={self.num_frames}, stereo={self.has_right}, color={self.color})"

    def image_path(self, i: int, right: bool = False) -> Path:
        """Path of frame ``i``'s PNG in the left (or, with ``right``, the right) image folder."""
        return (self.right_dir if right else self.left_dir) / f"{i:06d}.png"

    def gt_trajectory(self) -> Trajectory | None:
        """Ground truth ``ROOT/poses/<seq>.txt`` with times.txt stamps, or None when absent.

        When the pose and timestamp counts differ the overlap is kept, with a warning.
        """
        path = self.root / "poses" / f"{self.seq}.txt"
        if not path.exists():
            return None
        return read_kitti_poses(path, self.timestamps)

    def frame(self, i: int) -> Frame:
        """Frame ``i`` (0 <= i < num_frames); :class:`FrameReadError` (a DataError) names a bad file."""
        if not 0 <= i < self.num_frames:
            raise IndexError(f"frame {i} out of range 0..{self.num_frames - 1} for {self.seq_dir}")
        lp = self.image_path(i)
        grey, right, color = read_camera_images(lp, self.image_path(i, right=True) if self.has_right else None,
                                                self.color, (self.camera.height, self.camera.width), "sequence")
        depth = None
        if self.has_depth:
            dp = self.depth_dir / f"{i:06d}.png"
            try:
                depth = read_depth_png(dp)
            except DataError as e:
                raise FrameReadError(dp, str(e).split(": ", 1)[-1]) from None
            if depth.shape != grey.shape:
                raise FrameReadError(dp, f"depth size {depth.shape} differs from image {lp} size {grey.shape}")
        return Frame(i, float(self.timestamps[i]), grey, right=right, color=color, depth_gt=depth)

