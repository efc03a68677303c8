"""KITTI Depth format: uint16 PNG, value = metres x 256, 0 = no measurement."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DataError, file_error
from dsnvo.core.types import DepthMap

__all__ = ["read_depth_png", "write_depth_png", "KittiDepthSamples", "DEPTH_SCALE", "MAX_DEPTH"]

DEPTH_SCALE = 256.0  #: PNG units per metre
MAX_DEPTH = 65535 / DEPTH_SCALE  #: largest storable depth, metres (255.996)


def read_depth_png(path, scale: float = DEPTH_SCALE) -> DepthMap:
    """uint16 KITTI depth PNG -> :class:`DepthMap` (metres, 0 = invalid).

    Raises :class:`DataError` naming the file when it is missing, unreadable,
    not single-channel or not 16-bit.
    """
    path = Path(path)
    if not path.exists():
        raise file_error(path, "depth PNG does not exist")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise file_error(path, "not a readable PNG")
    if raw.ndim != 2:
        raise file_error(path, f"depth PNG must be single-channel, got shape {raw.shape}")
    if raw.dtype != np.uint16:
        raise file_error(path, f"depth PNG must be uint16 (metres x {scale:g}), got {raw.dtype}")
    return DepthMap(raw.astype(np.float32) / float(scale))


def write_depth_png(path, depth) -> None:
    """Write (H, W) metres (or a DepthMap) as a uint16 KITTI depth PNG.

    Invalid (<= 0, NaN, inf) and depths beyond :data:`MAX_DEPTH` are stored as 0.
    """
    d = depth.depth if isinstance(depth, DepthMap) else np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be 2-D, got shape {d.shape}")
    d = np.asarray(d, np.float64)
    ok = np.isfinite(d) & (d > 0) & (d * DEPTH_SCALE <= 65535)
    raw = np.where(ok, np.rint(np.where(ok, d, 0) * DEPTH_SCALE), 0).astype(np.uint16)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), raw):
        raise file_error(path, "could not write depth PNG")


class KittiDepthSamples:
    """KITTI-Depth style folder: ``rgb/NAME.png``, ``depth/NAME.png``, ``test_annotations.json``.

    ``test_annotations.json`` holds ``{"files": [{"cam_in": [fx, fy, cx, cy],
    "rgb": ".../NAME.png", "depth": ".../NAME.png", "depth_scale": 256.0}, ...]}``;
    paths are resolved by file name inside ``rgb/`` and ``depth/``. Iteration is
    sorted by name and yields ``(name, rgb (H,W,3) uint8 RGB, DepthMap, PinholeCamera)``.
    """

    def __init__(self, root):
        self.root = Path(root)
        ann = self.root / "test_annotations.json"
        if not ann.exists():
            raise file_error(ann, "missing annotations file (KITTI Depth samples need test_annotations.json)")
        try:
            data = json.loads(ann.read_text())
            files = data["files"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise file_error(ann, f"malformed annotations ({e})") from None
        self.items = []
        for k, it in enumerate(files):
            try:
                cam_in = [float(x) for x in it["cam_in"]]
                rgb = self.root / "rgb" / Path(it["rgb"]).name
                dep = self.root / "depth" / Path(it["depth"]).name
                scale = float(it.get("depth_scale", DEPTH_SCALE))
            except (KeyError, TypeError, ValueError) as e:
                raise file_error(ann, f"entry {k}: malformed ({e})") from None
            if len(cam_in) != 4:
                raise file_error(ann, f"entry {k}: cam_in must have 4 numbers [fx, fy, cx, cy], got {len(cam_in)}")
            self.items.append((rgb.stem, rgb, dep, cam_in, scale))
        self.items.sort(key=lambda x: x[0])

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        name, rgb_p, dep_p, (fx, fy, cx, cy), scale = self.items[i]
        bgr = cv2.imread(str(rgb_p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise file_error(rgb_p, "missing or unreadable RGB image")
        depth = read_depth_png(dep_p, scale)
        if depth.shape != bgr.shape[:2]:
            raise DataError(f"{dep_p}: depth size {depth.shape} differs from {rgb_p} size {bgr.shape[:2]}")
        h, w = depth.shape
        return name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, PinholeCamera(fx, fy, cx, cy, w, h)

    def __iter__(self) -> Iterator:
        for i in range(len(self)):
            yield self[i]
