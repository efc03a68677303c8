import numpy as np
import pytest

from dsnvo.core import DepthMap, SE3, TrackStatus, Trajectory
from dsnvo.core.errors import DataError, DsnvoError, file_error


def test_depthmap_validity_rule_covers_zero_nan_inf_negative():
    d = np.array([[1.0, 0.0, np.nan], [np.inf, -2.0, 5.0]])
    dm = DepthMap(d)
    assert dm.valid().tolist() == [[True, False, False], [False, False, True]]
    depth, sigma = dm.sample(np.array([[0, 0], [1, 0], [2, 1]]))
    assert depth[0] == 1.0 and np.isnan(depth[1]) and depth[2] == 5.0
    assert sigma is None


def test_depthmap_rejects_bad_shapes():
    with pytest.raises(ValueError):
        DepthMap(np.zeros(5))
    with pytest.raises(ValueError):
        DepthMap(np.ones((2, 2)), sigma=np.ones((3, 2)))


def test_trajectory_accepts_kitti_rows_and_reports_positions():
    rows = np.tile(np.eye(4)[:3].reshape(-1), (3, 1))
    rows[:, 11] = [0.0, 1.0, 3.0]
    t = Trajectory(np.arange(3) * 0.1, rows)
    assert t.poses.shape == (3, 4, 4)
    assert t.path_length() == pytest.approx(3.0)
    assert t.status.tolist() == [TrackStatus.GOOD] * 3
    kf = Trajectory(t.timestamps, t.poses, keyframe=[True, False, True]).keyframes()
    assert len(kf) == 2
    with pytest.raises(ValueError):
        Trajectory(np.arange(2), rows)


def test_trajectory_from_se3_and_status_flags():
    t = Trajectory.from_se3([0.0, 0.1], [SE3(), SE3(t=[0, 0, 1])])
    assert t.pose(1).t[2] == 1.0
    assert TrackStatus.GOOD.tracked and not TrackStatus.LOST.tracked


def test_file_error_names_file_and_line():
    e = file_error("calib.txt", "must have 12 numbers", line=3)
    assert isinstance(e, DsnvoError) and isinstance(e, DataError)
    assert str(e) == "calib.txt:3: must have 12 numbers"
    assert e.exit_code == 3


def test_tracked_mask_follows_the_status_flag():
    st = [TrackStatus.INIT, TrackStatus.LOST, TrackStatus.GOOD, TrackStatus.INITIALIZING, TrackStatus.DROPPED,
          TrackStatus.RELOCALIZED]
    t = Trajectory(np.arange(6) * 0.1, np.tile(np.eye(4), (6, 1, 1)), status=[int(s) for s in st])
    assert t.tracked().tolist() == [s.tracked for s in st] == [True, False, True, False, False, True]
