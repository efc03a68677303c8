"""A car that stops: the front end holds still through a standstill and drives on afterwards.

KITTI has them (ground truth: 07 frames 659-715, 05 2325-2398, 00 540-559); the camera
sees the same scene for seconds with sensor noise only, so there is no parallax for the
depth filter, and a keyframe made from the noise would be a bad one. The synthetic street
stops at frame 59 for 30 frames (the image of frame 59 with fresh Gaussian noise, 2 grey
levels, each time), then goes on. Measured: the pose moves 1.6 % (gt depth) / 2.8 % (none)
of one frame's step over the 30 frames and turns 0.036 / 0.024 deg, with 1 / 0 keyframes.
The same check on real frames (07 frames 0-60, frame 60 forty times with noise, then 61-159;
`dsnvo run --seq 07` on that tree, at `f26afda`): every frame tracked, ATE 0.211 m (`dsn`), 0.336 m (`none`).
"""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.lie import so3_log
from dsnvo.core.types import DepthMap, Frame, Trajectory
from dsnvo.eval.metrics import ate
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO

STOP_AT, STOP_FRAMES, N_AFTER = 59, 30, 60


def _stopping_sequence(street):
    rng = np.random.default_rng(0)
    idx = list(range(STOP_AT + 1)) + [STOP_AT] * STOP_FRAMES + list(range(STOP_AT + 1, STOP_AT + 1 + N_AFTER))
    images = []
    for k, i in enumerate(idx):
        img = street.images[i]
        if STOP_AT < k <= STOP_AT + STOP_FRAMES:
            img = np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8)
        images.append(img)
    return idx, images


@pytest.mark.parametrize("with_depth", [True, False])
def test_standstill_holds_still_and_drives_on(street, with_depth):
    idx, images = _stopping_sequence(street)
    vo = SemiDirectVO(street.camera, FrontendOptions(grid_size=20))
    res = [vo.process(Frame(k, 0.1 * k, images[k]), DepthMap(street.depths[i]) if with_depth else None)
           for k, i in enumerate(idx)]
    assert all(r.status.tracked for r in res[20:])
    stop = res[STOP_AT:STOP_AT + STOP_FRAMES + 1]
    T0 = stop[0].T_w_c
    step = np.linalg.norm(res[STOP_AT].T_w_c[:3, 3] - res[STOP_AT - 10].T_w_c[:3, 3]) / 10  # the map's m/frame
    drift = max(np.linalg.norm(r.T_w_c[:3, 3] - T0[:3, 3]) for r in stop)
    turn = max(np.linalg.norm(so3_log(T0[:3, :3].T @ r.T_w_c[:3, :3])) for r in stop)
    n_kf = sum(r.is_keyframe for r in stop[1:])
    print(f"depth {with_depth}: standstill drift {drift / step:.3f} frame steps, {np.degrees(turn):.3f} deg, "
          f"{n_kf} keyframes")
    assert drift < 0.05 * step  # < 5 % of one frame's motion over 30 frames
    assert np.degrees(turn) < 0.1
    assert n_kf <= 1
    gt = Trajectory(0.1 * np.arange(len(idx)), street.poses[idx])
    est = Trajectory(0.1 * np.arange(len(idx)), np.stack([r.T_w_c for r in res]))
    err = ate(gt, est, align="se3" if with_depth else "sim3")
    assert err["rmse"] <= 0.015 * gt.path_length()
