"""Shared fixtures of the front-end tests: one synthetic street rendered once per test run.

The sequence is rendered by :mod:`dsnvo.data.synthetic` (ray-cast street with
ground-truth poses and z-depth) at 640x192 with KITTI intrinsics scaled to that
size; renders are kept in memory for the whole test run.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dsnvo.core.camera import PinholeCamera

N_FRAMES = 200


@dataclass
class Sequence:
    camera: PinholeCamera
    images: list  # (H, W) uint8
    depths: list  # (H, W) float32 metres, 0 = sky
    poses: np.ndarray  # (N, 4, 4) T_w_c ground truth
    timestamps: np.ndarray


@pytest.fixture(scope="session")
def street() -> Sequence:
    from dsnvo.data.synthetic import StreetWorld, SynthOptions, camera_path, synth_camera

    cfg = SynthOptions(path="straight", n_frames=N_FRAMES, width=640, height=192, seed=0)
    poses = camera_path(cfg)
    world = StreetWorld(cfg, poses)
    cam = synth_camera(cfg)
    imgs, deps = [], []
    for T in poses:
        g, d = world.render(T, cam)
        imgs.append(g)
        deps.append(d)
    return Sequence(cam, imgs, deps, np.stack([T.matrix() for T in poses]), np.arange(N_FRAMES) * 0.1)


def shared_data() -> Path:
    env = os.environ.get("DSNVO_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"
