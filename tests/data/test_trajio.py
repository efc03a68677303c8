"""Trajectory I/O: KITTI and TUM round trips, malformed rows, crash-safe appending."""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.errors import DataError
from dsnvo.core.lie import SE3
from dsnvo.core.types import Trajectory
from dsnvo.data.trajio import (
    TrajectoryAppender,
    atomic_write_text,
    read_kitti_poses,
    read_trajectory,
    read_tum,
    write_kitti_poses,
    write_tum,
)


def random_traj(n=20, seed=0):
    rng = np.random.default_rng(seed)
    poses = [SE3.exp(np.concatenate([rng.normal(0, 30, 3), rng.normal(0, 1.5, 3)])) for _ in range(n)]
    return Trajectory.from_se3(np.sort(rng.uniform(0, 100, n)), poses)


def test_kitti_round_trip_exact(tmp_path):
    tr = random_traj()
    write_kitti_poses(tmp_path / "p.txt", tr)
    back = read_kitti_poses(tmp_path / "p.txt", tr.timestamps)
    np.testing.assert_array_equal(back.poses, tr.poses)
    assert read_trajectory(tmp_path / "p.txt", "kitti").timestamps[1] == pytest.approx(0.1)


def test_tum_round_trip(tmp_path):
    tr = random_traj(seed=1)
    write_tum(tmp_path / "p.tum", tr)
    back = read_tum(tmp_path / "p.tum")
    np.testing.assert_array_equal(back.timestamps, tr.timestamps)
    np.testing.assert_allclose(back.poses, tr.poses, atol=1e-12)
    # independent check of the quaternion convention (Hamilton, scalar last) on a known rotation
    T = SE3.exp([0, 0, 0, 0, 0, np.pi / 2])  # 90 deg about z
    write_tum(tmp_path / "z.tum", Trajectory.from_se3([0.0], [T]))
    vals = np.array((tmp_path / "z.tum").read_text().split(), float)
    np.testing.assert_allclose(vals[4:], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)


def test_real_kitti_gt(shared_data):
    p = shared_data / "trajectories" / "kitti_gt" / "00.txt"
    if not p.exists():
        pytest.skip(f"no KITTI ground truth at {p}")
    tr = read_kitti_poses(p)
    first = np.array(p.read_text().splitlines()[100].split(), float).reshape(3, 4)
    assert len(tr) == 4541
    np.testing.assert_array_equal(tr.poses[100, :3], first)
    assert 3500 < tr.path_length() < 3900  # KITTI 00 is ~3.7 km


def test_bad_rows(tmp_path):
    tr = random_traj(5)
    write_kitti_poses(tmp_path / "poses.txt", tr)
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    lines[3] = lines[3].rsplit(" ", 1)[0]
    (tmp_path / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"poses\.txt:4: must have 12 entries per row, got 11"):
        read_kitti_poses(tmp_path / "poses.txt")
    (tmp_path / "t.tum").write_text("0 1 2 3 0 0 0 1\n0.1 1 2 x 0 0 0 1\n")
    with pytest.raises(DataError, match=r"t\.tum:2"):
        read_tum(tmp_path / "t.tum")
    (tmp_path / "t.tum").write_text("0 1 2 3 0 0 1\n")
    with pytest.raises(DataError, match=r"t\.tum:1: must have 8 entries per row"):
        read_tum(tmp_path / "t.tum")
    with pytest.raises(DataError, match="missing.txt"):
        read_kitti_poses(tmp_path / "missing.txt")


@pytest.mark.parametrize("fmt", ["kitti", "tum"])
def test_appender_leaves_valid_file_at_every_step(tmp_path, fmt):
    tr = random_traj(6, seed=2)
    path = tmp_path / f"est.{fmt}"
    app = TrajectoryAppender(path, fmt)
    for k in range(len(tr)):
        app.append(tr.timestamps[k], tr.pose(k))
        # read while still open (as after a crash): every line so far is complete
        back = read_trajectory(path, fmt)
        assert len(back) == k + 1
        np.testing.assert_allclose(back.poses[-1], tr.poses[k], atol=1e-12)
    app.close()
    if fmt == "tum":
        np.testing.assert_array_equal(read_tum(path).timestamps, tr.timestamps)


def test_atomic_write_replaces(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "one\n")
    atomic_write_text(p, "two\n")
    assert p.read_text() == "two\n"
    assert [x.name for x in tmp_path.iterdir()] == ["a.txt"]
