"""Shared fixtures of the depth tests: real-data location and tiny in-memory synthetic frames."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")


def shared_data() -> Path:
    env = os.environ.get("DSNVO_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"


@pytest.fixture(scope="session")
def data_root() -> Path:
    return shared_data()


@pytest.fixture(scope="session")
def kitti06(data_root):
    """(frames, camera) of the first 3 frames of the real KITTI 06 stereo clip, read with OpenCV."""
    import cv2

    from dsnvo.core.camera import PinholeCamera
    from dsnvo.core.types import Frame

    seq = data_root / "kitti" / "sequences" / "06"
    if not (seq / "image_1" / "000000.png").exists():
        pytest.skip(f"real KITTI 06 clip not found under {seq}")
    calib = {}
    for line in (seq / "calib.txt").read_text().splitlines():
        k, _, v = line.partition(":")
        calib[k.strip()] = np.array(v.split(), float)
    frames = []
    for i in range(3):
        left = cv2.imread(str(seq / "image_0" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(seq / "image_1" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
        frames.append(Frame(i, 0.1 * i, left, right))
    h, w = frames[0].image.shape
    cam = PinholeCamera.from_kitti(calib["P0"], w, h, calib["P1"])
    return frames, cam


@pytest.fixture(scope="session")
def synth_frames():
    """Four rendered synthetic stereo frames (256x96) with ground-truth depth, and the camera."""
    from dsnvo.core.types import DepthMap, Frame
    from dsnvo.data.synthetic import _resolve, render_frames, synth_camera

    _, cfg = _resolve("sim00", n_frames=4, size=(256, 96), seed=11)
    frames = [Frame(i, 0.1 * i, left, right, None, DepthMap(depth)) for i, _, left, right, depth in render_frames(cfg)]
    return frames, synth_camera(cfg)
