"""The OpenCV baseline VO on real KITTI frames (the benchmark's reference point)."""

import cv2
import numpy as np

from dsnvo.core.types import TrackStatus, Trajectory
from dsnvo.data.kitti import KittiOdometry
from dsnvo.eval.metrics import ate
from dsnvo.frontend.classical import ClassicalVO


def test_classical_vo_tracks_kitti06_with_small_sim3_error(kitti_root):
    ds = KittiOdometry(kitti_root, "06")
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the run's fixed thread count (run.threads), whatever earlier tests left behind
    cv2.setRNGSeed(0)
    vo = ClassicalVO(ds.camera)
    res = [vo.process(f) for f in ds.iter_frames()]
    est = Trajectory(np.array([r.timestamp for r in res]), np.stack([r.T_w_c for r in res]),
                     status=np.array([int(r.status) for r in res]))
    gt = ds.gt_trajectory()
    cv2.setNumThreads(threads)
    tracked = np.mean([TrackStatus(s).tracked for s in est.status])
    assert tracked >= 49 / 51  # measured 51/51 at de806b1; bound: at most 2 frames lost
    a = ate(gt, est, "sim3")
    assert a["rmse"] <= 2 * 0.195, a["rmse"]  # measured 0.195 m (Sim3, 59.9 m path) at de806b1; bound 2x
    assert vo.map_points().shape[1] == 3 and len(vo.keyframe_poses()) >= 2
    assert vo.ba_problem() is None
