"""Standby two-view maps with a depth source: the tracked motion sets their scale unless the
predicted depth disagrees by more than ``standby_max_scale_ratio``; then the depth's scale wins
where the two-view structure agrees with the depth in shape, else the swap is off (None)."""

from __future__ import annotations

import numpy as np

from dsnvo.core.types import DepthMap
from dsnvo.frontend.two_view import TwoViewResult
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO


def _two_view(street, i0: int, i1: int):
    """A two-view result of frames i0, i1 from ground truth, at unit baseline as the initialiser's."""
    T_1_0 = np.linalg.inv(street.poses[i1]) @ street.poses[i0]
    h, w = street.depths[i0].shape
    rng = np.random.default_rng(0)
    uv0 = np.column_stack([rng.uniform(20, w - 20, 400), rng.uniform(20, h - 20, 400)])
    z = street.depths[i0][uv0[:, 1].astype(int), uv0[:, 0].astype(int)].astype(float)
    uv0, z = uv0[z > 0], z[z > 0]
    unit = float(np.linalg.norm(T_1_0[:3, 3]))
    T = T_1_0.copy()
    T[:3, 3] /= unit
    return TwoViewResult(T, uv0, uv0, street.camera.backproject(uv0, z) / unit), unit


def _moved(anchor, T, factor):
    """``T`` with its translation from ``anchor`` scaled by ``factor`` (a scale-drifted track)."""
    out = T.copy()
    out[:3, 3] = anchor[:3, 3] + factor * (T[:3, 3] - anchor[:3, 3])
    return out


def test_standby_scale_from_depth_only_when_tracking_drifted(street):
    res, true_baseline = _two_view(street, 10, 14)
    ini = SemiDirectVO(street.camera, FrontendOptions(standby_with_depth="always")).initialiser
    ini.anchor = street.poses[10].copy()
    ini._depth0 = DepthMap(street.depths[10])
    T_cur = street.poses[14]
    # tracking measured the motion right: its baseline is kept, exactly
    assert ini.standby_baseline(res, T_cur) == np.linalg.norm((np.linalg.inv(ini.anchor) @ T_cur)[:3, 3])
    # tracking shrank the motion to 44 % (the failure seen on KITTI 07 at seed 2): the depth's scale
    # is taken; with exact depth it is the true baseline (measured ratio 1.000; bound 1 %)
    b = ini.standby_baseline(res, _moved(ini.anchor, T_cur, 0.44))
    assert abs(b / true_baseline - 1.0) < 0.01, (b, true_baseline)
    # a disagreement below the ratio (x1.2 < 1.5) keeps the tracked baseline
    b = ini.standby_baseline(res, _moved(ini.anchor, T_cur, 1.2))
    assert abs(b / (1.2 * true_baseline) - 1.0) < 1e-9
    # a depth that disagrees with the two-view structure in shape, unbiased (each pixel x e^u,
    # u uniform in +-1.2: log-ratio MAD ~0.6 > 0.35, as the synthetic highway's poor two-view
    # solutions, 0.7-0.9): no swap
    ini.o.standby_depth_max_range = 0.0  # every point (no selection by the noisy depth)
    u = np.random.default_rng(1).uniform(-1.2, 1.2, street.depths[10].shape)
    ini._depth0 = DepthMap(street.depths[10] * np.exp(u))
    assert ini.standby_baseline(res, _moved(ini.anchor, T_cur, 0.44)) is None
    # without depth (monocular) the tracked baseline is always used
    ini._depth0 = None
    b = ini.standby_baseline(res, _moved(ini.anchor, T_cur, 0.44))
    assert abs(b / (0.44 * true_baseline) - 1.0) < 1e-9
