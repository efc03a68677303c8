"""KITTI raw recordings: ``ROOT/<date>/<date>_drive_NNNN_sync/{image_00..03, oxts, velodyne_points}``.

The layout every depth-network project has on disk (Eigen split, KITTI Depth):

```
ROOT/2011_09_26/calib_cam_to_cam.txt      P_rect_0N, R_rect_00 (rectified cameras)
ROOT/2011_09_26/calib_velo_to_cam.txt     R, T: velodyne -> unrectified camera 0
ROOT/2011_09_26/calib_imu_to_velo.txt     R, T: IMU -> velodyne
ROOT/2011_09_26/2011_09_26_drive_0009_sync/image_0N/data/0000000000.png, image_0N/timestamps.txt
ROOT/2011_09_26/2011_09_26_drive_0009_sync/oxts/data/0000000000.txt     30 GPS/IMU values per frame
ROOT/2011_09_26/2011_09_26_drive_0009_sync/velodyne_points/data/0000000000.bin   float32 x y z reflectance
```

:class:`KittiRaw` reads one drive with the interface of
:class:`~dsnvo.data.kitti.KittiOdometry` (``camera``, ``iter_frames``,
``gt_trajectory`` ...), so a run, its evaluation and its report do not care which
layout the frames came from:

- images: grey ``image_00`` / ``image_01`` by default, colour ``image_02`` / ``image_03``
  for networks trained on colour; intrinsics from ``P_rect_0N``, the baseline from the
  right camera's ``P_rect``;
- timestamps: the left camera's ``timestamps.txt`` (date-time lines), as seconds since
  the drive's first frame;
- ground truth: the GPS/IMU poses of the KITTI devkit's ``convertOxtsToPose`` (Mercator
  projection with the first frame's latitude as scale, ``R = Rz(yaw) Ry(pitch) Rx(roll)``,
  relative to the first frame), moved into rectified camera 0 through
  ``calib_imu_to_velo``, ``calib_velo_to_cam`` and ``R_rect_00``: ``T_w_c(i) =
  T_cam_imu T_imu0_imui T_cam_imu^-1``, the same convention as Odometry's ``poses/NN.txt``;
- LiDAR: each scan projected into the read camera as a sparse depth map (nearest point per
  pixel, 0 = no return), :meth:`KittiRaw.lidar_depth`; ``Frame.depth_gt`` when ``lidar=True``.

Partial drives are read as found: a frame count is the smaller of the timestamps and the
images on disk, a missing oxts or velodyne folder only removes the ground truth or the
LiDAR, a missing right camera only stereo; each such gap is a warning (a run's notes).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import cv2
import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DataError, file_error
from dsnvo.core.types import DepthMap, Frame, Trajectory

from .kitti import KITTI_CAMERA_HEIGHT, FrameReadError, FrameSequence, read_camera_images

__all__ = ["KittiRaw", "resolve_raw_drive", "is_raw_drive", "read_raw_calib", "read_raw_timestamps",
           "oxts_poses", "project_lidar", "KITTI_CAMERA_HEIGHT", "EARTH_RADIUS"]

EARTH_RADIUS = 6378137.0  #: metres, the devkit's ``er``

_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(\d{4})(_sync|_extract)?$")
_SHORT = re.compile(r"^(\d{4}_\d{2}_\d{2})/(\d{1,4})$")


def read_raw_calib(path) -> dict[str, np.ndarray]:
    """A raw calibration file (``KEY: numbers``; ``calib_time`` and other text lines skipped)
    -> flat float64 arrays. Errors name the file and line."""
    path = Path(path)
    if not path.exists():
        raise file_error(path, "calibration file does not exist")
    out: dict[str, np.ndarray] = {}
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s or ":" not in s:
                continue
            key, rest = s.split(":", 1)
            if key.strip() == "calib_time":
                continue
            try:
                out[key.strip()] = np.array([float(x) for x in rest.split()], dtype=np.float64)
            except ValueError:
                raise file_error(path, f"{key.strip()} has a value that is not a number", lineno) from None
    return out


def _need(calib: dict, key: str, n: int, path: Path) -> np.ndarray:
    v = calib.get(key)
    if v is None:
        raise file_error(path, f"no {key} line")
    if v.size != n or not np.all(np.isfinite(v)):
        raise file_error(path, f"{key} must have {n} finite numbers, got {v.size}")
    return v


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, float).reshape(3, 3)
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def read_raw_timestamps(path) -> np.ndarray:
    """``timestamps.txt`` of a raw drive (``2011-09-26 13:08:24.973999360`` per line) -> (N,)
    seconds since the first line (nanosecond resolution kept). Errors name file and line."""
    path = Path(path)
    if not path.exists():
        raise file_error(path, "timestamps file does not exist")
    vals = []
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            s = line.strip()
            if not s:
                continue
            try:
                vals.append(np.datetime64(s.replace(" ", "T"), "ns"))
            except ValueError:
                raise file_error(path, f"not a date-time: {s[:40]!r}", lineno) from None
    if not vals:
        raise file_error(path, "no timestamps (empty file)")
    t = np.array(vals)
    return (t - t[0]).astype(np.int64).astype(np.float64) * 1e-9


def oxts_poses(packets: np.ndarray) -> np.ndarray:
    """GPS/IMU packets (N, >= 6: lat, lon, alt, roll, pitch, yaw) -> (N, 4, 4) IMU poses
    relative to the first, as the devkit's ``convertOxtsToPose``: Mercator with
    ``scale = cos(lat_0)``, ``t = (scale er lon pi/180, scale er log tan((90 + lat) pi/360), alt)``,
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``, then ``T_0^-1 T_i``."""
    p = np.asarray(packets, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 6 or len(p) == 0:
        raise DataError(f"oxts packets must be (N, >= 6), got shape {p.shape}")
    lat, lon, alt, roll, pitch, yaw = (p[:, k] for k in range(6))
    scale = np.cos(np.radians(lat[0]))
    tx = scale * lon * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    out = np.tile(np.eye(4), (len(p), 1, 1))
    for i in range(len(p)):
        cr, sr, cp, sp, cy, sy = np.cos(roll[i]), np.sin(roll[i]), np.cos(pitch[i]), np.sin(pitch[i]), np.cos(yaw[i]), np.sin(yaw[i])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        out[i] = _rigid(Rz @ Ry @ Rx, (tx[i], ty[i], alt[i]))
    return np.linalg.inv(out[0]) @ out


def project_lidar(points: np.ndarray, T_cam_velo: np.ndarray, P: np.ndarray, width: int, height: int,
                  min_depth: float = 0.1) -> np.ndarray:
    """LiDAR points (N, >= 3, velodyne frame) -> (height, width) float32 depth map of the camera
    with projection ``P`` (3x4, rectified) after ``T_cam_velo`` (4x4, into rectified camera 0):
    the nearest return per pixel (pixel centres at integer coordinates), 0 where none."""
    X = np.asarray(points, dtype=np.float64)[:, :3]
    Xc = X @ T_cam_velo[:3, :3].T + T_cam_velo[:3, 3]
    keep = Xc[:, 2] > min_depth
    Xc = Xc[keep]
    proj = Xc @ P[:, :3].T + P[:, 3]
    z = proj[:, 2]
    u = np.rint(proj[:, 0] / z).astype(np.int64)
    v = np.rint(proj[:, 1] / z).astype(np.int64)
    ok = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (z > min_depth)
    u, v, z = u[ok], v[ok], z[ok]
    depth = np.zeros((height, width), np.float32)
    order = np.argsort(-z, kind="stable")  # far first: the nearest return is written last and wins
    depth[v[order], u[order]] = z[order]
    return depth


def is_raw_drive(path) -> bool:
    """True when ``path`` is a raw drive folder (``<date>_drive_NNNN_sync`` with an ``image_0N`` inside)."""
    p = Path(path)
    return bool(_DRIVE.match(p.name)) and p.is_dir() and any((p / f"image_0{k}").is_dir() for k in range(4))


def resolve_raw_drive(root, seq: str) -> Path | None:
    """The drive folder of ``seq`` under ``root``, or None when it is not a raw drive there.

    ``seq`` is a drive name (``2011_09_26_drive_0009_sync``; ``_sync`` may be left out) or the
    short form ``2011_09_26/0009``; ``root`` holds date folders or is the date folder itself.
    """
    root = Path(root)
    m = _DRIVE.match(seq)
    s = _SHORT.match(seq)
    if m:
        date, num = m.group(1), m.group(2)
        names = [seq] if m.group(3) else [f"{seq}_sync", f"{seq}_extract", seq]
    elif s:
        date, num = s.group(1), f"{int(s.group(2)):04d}"
        names = [f"{date}_drive_{num}_sync", f"{date}_drive_{num}_extract"]
    else:
        return None
    for base in (root / date, root):
        for name in names:
            if is_raw_drive(base / name):
                return base / name
    return None


class KittiRaw(FrameSequence):
    """One KITTI raw drive, read lazily (the interface of :class:`~dsnvo.data.kitti.KittiOdometry`).

    Parameters
    ----------
    drive_dir : the ``<date>_drive_NNNN_sync`` folder; its parent holds the day's calibration.
    color : read ``image_02`` (``P_rect_02``) instead of grey ``image_00`` (``P_rect_00``).
    stereo : also read the right camera (``image_01`` / ``image_03``); None = when present.
    lidar : put the projected LiDAR into ``Frame.depth_gt`` (for the ``gt`` / ``lidar`` providers).
    """

    camera_height = KITTI_CAMERA_HEIGHT

    def __init__(self, drive_dir, *, color: bool = False, stereo: bool | None = None, lidar: bool = False):
        self.seq_dir = Path(drive_dir)
        self.seq = self.seq_dir.name
        self.day_dir = self.seq_dir.parent
        self.root = self.day_dir.parent
        self.color = bool(color)
        self.notes: list[str] = []
        if not self.seq_dir.is_dir():
            raise DataError(f"no KITTI raw drive at {self.seq_dir}")
        left, right = ("image_02", "image_03") if self.color else ("image_00", "image_01")
        self.left_dir, self.right_dir = self.seq_dir / left / "data", self.seq_dir / right / "data"
        if not self.left_dir.is_dir():
            have = [f"image_0{k}" for k in range(4) if (self.seq_dir / f"image_0{k}" / "data").is_dir()]
            raise file_error(self.left_dir, f"camera folder is missing (this drive has: {', '.join(have) or 'no camera'})")
        self._files = {int(p.stem): p for p in self.left_dir.glob("*.png") if p.stem.isdigit()}
        if not self._files:
            raise file_error(self.left_dir, "camera folder has no PNG images")
        right_present = self.right_dir.is_dir() and any(self.right_dir.glob("*.png"))
        if stereo is None:
            stereo = right_present
        elif stereo and not right_present:
            raise file_error(self.right_dir, "stereo requested but the right camera folder is missing or empty")
        self.has_right = bool(stereo)

        self.calib_path = self.day_dir / "calib_cam_to_cam.txt"
        cc = read_raw_calib(self.calib_path)
        kl, kr = ("P_rect_02", "P_rect_03") if self.color else ("P_rect_00", "P_rect_01")
        self.P_left = _need(cc, kl, 12, self.calib_path).reshape(3, 4)
        self.P_right = _need(cc, kr, 12, self.calib_path).reshape(3, 4) if self.has_right else None
        R_rect = np.eye(4)
        R_rect[:3, :3] = _need(cc, "R_rect_00", 9, self.calib_path).reshape(3, 3)
        self.R_rect_00 = R_rect

        self.timestamps = self._read_times(self.seq_dir / left / "timestamps.txt")
        last = max(self._files)
        n_disk = len(self._files)
        n = min(len(self.timestamps), last + 1)
        if last + 1 > len(self.timestamps):
            self._warn(f"{self.left_dir}: images up to {last:010d}.png but {len(self.timestamps)} timestamps; "
                       f"frames beyond the timestamps are not read")
        missing = n - sum(1 for i in self._files if i < n)
        if missing:
            self._warn(f"{self.left_dir}: {missing} of {n} frames have no image on disk (dropped frames); "
                       f"{n_disk} images found")
        self._n = n

        img = cv2.imread(str(self._files[min(self._files)]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise file_error(self._files[min(self._files)], "not a readable image (needed for the image size)")
        h, w = img.shape[:2]
        self.camera = PinholeCamera.from_kitti(self.P_left, w, h, self.P_right)

        # camera 0 (rectified) <- velodyne <- IMU
        self.T_cam_velo = self.T_cam_imu = None
        vpath = self.day_dir / "calib_velo_to_cam.txt"
        ipath = self.day_dir / "calib_imu_to_velo.txt"
        if vpath.exists():
            cv = read_raw_calib(vpath)
            self.T_cam_velo = R_rect @ _rigid(_need(cv, "R", 9, vpath), _need(cv, "T", 3, vpath))
            if ipath.exists():
                ci = read_raw_calib(ipath)
                self.T_cam_imu = self.T_cam_velo @ _rigid(_need(ci, "R", 9, ipath), _need(ci, "T", 3, ipath))
            else:
                self._warn(f"{ipath}: missing; no ground truth from GPS/IMU")
        else:
            self._warn(f"{vpath}: missing; no LiDAR depth and no ground truth from GPS/IMU")
        self.oxts_dir = self.seq_dir / "oxts" / "data"
        self.velo_dir = self.seq_dir / "velodyne_points" / "data"
        if not self.oxts_dir.is_dir():
            self._warn(f"{self.oxts_dir}: missing; no ground-truth trajectory")
        self.has_lidar = self.T_cam_velo is not None and self.velo_dir.is_dir() and any(self.velo_dir.glob("*.bin"))
        if not self.has_lidar and self.T_cam_velo is not None:
            self._warn(f"{self.velo_dir}: missing or empty; no LiDAR depth")
        if lidar and not self.has_lidar:
            raise file_error(self.velo_dir, "LiDAR depth requested but the drive has no velodyne scans "
                                            "(or no calib_velo_to_cam.txt)")
        self.lidar = bool(lidar)

    def _warn(self, msg: str) -> None:
        self.notes.append(msg)
        warnings.warn(msg, stacklevel=3)

    def _read_times(self, path: Path) -> np.ndarray:
        if path.exists():
            return read_raw_timestamps(path)
        alt = self.seq_dir / "oxts" / "timestamps.txt"
        if alt.exists():
            self._warn(f"{path}: missing; timestamps from {alt}")
            return read_raw_timestamps(alt)
        n = max(self._files) + 1
        self._warn(f"{path}: missing; timestamps assumed at KITTI's 10 Hz")
        return np.arange(n, dtype=np.float64) * 0.1

    # ----------------------------------------------------------------------------------
    @property
    def colour_dir(self) -> Path:
        """The left colour camera's image folder (``image_02/data``), whether or not it exists."""
        return self.seq_dir / "image_02" / "data"

    @property
    def num_frames(self) -> int:
        """Frames read: the smaller of the timestamps and the last image on disk (+1)."""
        return self._n

    def __repr__(self) -> str:
        return (f"KittiRaw({self.seq_dir}, frames={self._n}, stereo={self.has_right}, color={self.color}, "
                f"lidar={self.has_lidar})")

    def image_path(self, i: int, right: bool = False) -> Path:
        """Path of frame ``i``'s PNG in the left (or right) camera folder."""
        return (self.right_dir if right else self.left_dir) / f"{i:010d}.png"

    def lidar_path(self, i: int) -> Path:
        """Path of frame ``i``'s velodyne scan."""
        return self.velo_dir / f"{i:010d}.bin"

    def read_velodyne(self, i: int) -> np.ndarray | None:
        """(N, 4) float32 scan of frame ``i`` (x y z reflectance, velodyne frame), None when absent."""
        p = self.lidar_path(i)
        if not p.exists():
            return None
        raw = np.fromfile(p, dtype=np.float32)
        if raw.size % 4:
            raise FrameReadError(p, f"velodyne scan size {raw.size} floats is not a multiple of 4")
        return raw.reshape(-1, 4)

    def lidar_depth(self, i: int) -> np.ndarray | None:
        """(H, W) float32 sparse depth of frame ``i`` in the read camera (0 = no return), None without a scan."""
        if self.T_cam_velo is None:
            return None
        pts = self.read_velodyne(i)
        if pts is None:
            return None
        return project_lidar(pts, self.T_cam_velo, self.P_left, self.camera.width, self.camera.height)

    def oxts_packets(self) -> np.ndarray | None:
        """(N, 30) GPS/IMU packets of frames 0..N-1 (stops at the first missing file), None without any."""
        rows = []
        for i in range(self._n):
            p = self.oxts_dir / f"{i:010d}.txt"
            if not p.exists():
                if i == 0:
                    return None
                self._warn(f"{p}: missing; the ground truth stops at frame {i - 1}")
                break
            vals = p.read_text(encoding="utf-8", errors="replace").split()
            try:
                row = np.array([float(x) for x in vals], dtype=np.float64)
            except ValueError:
                raise file_error(p, "oxts packet has a value that is not a number") from None
            if row.size < 6:
                raise file_error(p, f"oxts packet needs at least 6 values (lat lon alt roll pitch yaw), got {row.size}")
            rows.append(row[:30] if row.size >= 30 else np.pad(row, (0, 30 - row.size), constant_values=np.nan))
        return np.array(rows)

    def gt_trajectory(self) -> Trajectory | None:
        """Camera-0 poses from GPS/IMU (relative to the first frame), with the drive's timestamps;
        None without oxts data or calibration."""
        if self.T_cam_imu is None or not self.oxts_dir.is_dir():
            return None
        pk = self.oxts_packets()
        if pk is None:
            return None
        T_imu = oxts_poses(pk)
        A = self.T_cam_imu
        poses = A @ T_imu @ np.linalg.inv(A)
        return Trajectory(self.timestamps[: len(poses)], poses)

    def frame(self, i: int) -> Frame:
        """Frame ``i``; :class:`~dsnvo.data.kitti.FrameReadError` names a bad or missing file."""
        if not 0 <= i < self._n:
            raise IndexError(f"frame {i} out of range 0..{self._n - 1} for {self.seq_dir}")
        grey, right, color = read_camera_images(self.image_path(i), self.image_path(i, right=True) if self.has_right
                                                else None, self.color, (self.camera.height, self.camera.width), "drive")
        depth = None
        if self.lidar:
            d = self.lidar_depth(i)
            if d is not None:
                depth = DepthMap(d)
        return Frame(i, float(self.timestamps[i]), grey, right=right, color=color, depth_gt=depth)

