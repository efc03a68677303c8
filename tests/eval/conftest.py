"""Fixtures for the eval tests: real KITTI 00 trajectories (read with numpy only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dsnvo.core.types import Trajectory


@pytest.fixture(scope="session")
def traj_dir(shared_data) -> Path:
    d = shared_data / "trajectories"
    if not (d / "KITTI_00_ORB.txt").is_file() or not (d / "kitti_gt" / "00.txt").is_file():
        pytest.skip(f"real KITTI 00 trajectories not found under {d} (set DSNVO_SHARED_DATA)")
    return d


def load_kitti_np(path) -> Trajectory:
    """KITTI 3x4 pose file -> Trajectory with frame index * 0.1 s timestamps (numpy only)."""
    a = np.loadtxt(path, dtype=np.float64).reshape(-1, 12)
    return Trajectory(np.arange(len(a)) * 0.1, a)


@pytest.fixture(scope="session")
def kitti00(traj_dir):
    """(gt, orb_estimate, gt_path, est_path) of KITTI 00."""
    gp, ep = traj_dir / "kitti_gt" / "00.txt", traj_dir / "KITTI_00_ORB.txt"
    return load_kitti_np(gp), load_kitti_np(ep), gp, ep
