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


def _poison_small_buffers() -> None:
    """Fill numpy's cache of small data buffers with NaN: an array later made with
    ``np.empty`` (or an OpenCV output the binding allocates) of those sizes starts as NaN."""
    for n in range(1, 130):
        bufs = [np.full(n, np.nan) for _ in range(8)]
        del bufs


def test_classical_vo_does_not_read_uninitialised_memory(kitti_root, monkeypatch):
    """The same frames give the same poses whatever memory earlier numpy work left behind: the
    PnP guess was once a (3,) translation that OpenCV's binding replaced by an uninitialised array
    (45 of 51 frames tracked on 06 after an unrelated test, 51 of 51 alone)."""
    ds = KittiOdometry(kitti_root, "06")
    frames = list(ds.iter_frames())[:20]
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        clean = [ClassicalVO(ds.camera)]
        ref = [clean[0].process(f).T_w_c for f in frames]
        pnp = cv2.solvePnPRansac

        def poisoned_pnp(*a, **k):
            _poison_small_buffers()
            return pnp(*a, **k)

        monkeypatch.setattr(cv2, "solvePnPRansac", poisoned_pnp)
        vo = ClassicalVO(ds.camera)
        got = [vo.process(f).T_w_c for f in frames]
    finally:
        cv2.setNumThreads(threads)
    assert np.array_equal(np.stack(ref), np.stack(got))
