"""``frontend.first_map``: the first map from the depth at once, or (``two_view``, as CNN-SVO)
from SVO's two-view initialisation with the depth's scale (a network's wrong depths only start
seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.types import DepthMap, Frame, TrackStatus
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO


def _run(street, mode: str, depth_factor: float, n: int = 14):
    vo = SemiDirectVO(street.camera, FrontendOptions(grid_size=20, first_map=mode))
    res = [vo.process(Frame(i, 0.1 * i, street.images[i]), DepthMap(street.depths[i] * depth_factor)) for i in range(n)]
    return vo, res


@pytest.mark.parametrize("factor", [1.0, 1.3])
def test_two_view_first_map_takes_its_scale_from_the_depth(street, factor):
    """``two_view``: no pose until the two-view map, then every frame tracked, at the depth's
    scale: a depth 1.3x too far gives a trajectory 1.3x too long (measured x1.00 and x1.30)."""
    vo, res = _run(street, "two_view", factor)
    assert res[0].status is TrackStatus.INIT and not res[0].is_keyframe
    first = next(j for j, r in enumerate(res) if r.is_keyframe)
    assert first >= 2 and all(r.status is TrackStatus.INITIALIZING for r in res[1:first])
    assert vo.n_maps == 1 and all(r.status.tracked for r in res[first:])
    j1 = len(res) - 1
    est = np.linalg.norm(res[j1].T_w_c[:3, 3] - res[first].T_w_c[:3, 3])
    true = np.linalg.norm(street.poses[j1][:3, 3] - street.poses[first][:3, 3])
    assert abs(est / true / factor - 1.0) < 0.05, est / true
    # "depth": the map at frame 0, no frame without a pose
    vo_d, res_d = _run(street, "depth", factor, n=3)
    assert res_d[0].status is TrackStatus.INIT and res_d[0].is_keyframe and res_d[1].status.tracked


def test_two_view_first_map_that_never_succeeds_hands_over_to_the_depth(street):
    """A camera standing still: no two-view initialisation can succeed; after
    ``init_max_frames`` the first map comes from the depth."""
    vo = SemiDirectVO(street.camera, FrontendOptions(grid_size=20, first_map="two_view", init_max_frames=4))
    res = [vo.process(Frame(j, 0.1 * j, street.images[0]), DepthMap(street.depths[0])) for j in range(8)]
    assert vo.n_maps == 1
    made = [j for j, r in enumerate(res) if r.is_keyframe]
    assert made and 4 <= made[0] <= 6
    assert all(r.status is TrackStatus.INITIALIZING for r in res[1:made[0]])


def test_first_map_option_is_checked():
    from dsnvo.core.errors import ConfigError

    with pytest.raises(ConfigError, match="first_map"):
        FrontendOptions(first_map="stereo")


def test_confident_depth_keeps_low_sigma_points_and_tops_up():
    from dsnvo.frontend.mapping import confident_depth

    d = np.array([5.0, 10.0, 20.0, 40.0, 60.0])
    s = np.array([0.5, 3.0, 2.0, np.nan, 30.0])  # rel 0.1, 0.3, 0.1, no sigma, 0.5
    assert confident_depth(d, s, 0.2, 0).tolist() == [True, False, True, False, False]
    # topped up to 3 with the most confident other (rel 0.3); a missing sigma ranks last
    assert confident_depth(d, s, 0.2, 3).tolist() == [True, True, True, False, False]
    assert confident_depth(d, None, 0.2, 0).all() and confident_depth(d, s, 0.0, 0).all()


def test_two_view_map_recovers_the_poses_of_the_frames_before_it(street):
    """The map-making frame carries the poses of the INITIALIZING frames before it, from their KLT
    tracks of the new map's points: at the map's scale (that of the map frame) within 3 % of the
    true distance from frame 0, and within 0.2 deg in rotation (the two-view map frame itself: 0.14 deg); ``init_recover_poses = false``
    gives none."""
    from dsnvo.core.lie import inverse_matrix

    vo, res = _run(street, "two_view", 1.0)
    first = next(j for j, r in enumerate(res) if r.is_keyframe)
    got = {i: T for i, T, _ in res[first].recovered}
    assert sorted(got) == list(range(1, first))

    def rel(T0, T):
        return inverse_matrix(T0) @ T

    s = (np.linalg.norm(rel(res[0].T_w_c, res[first].T_w_c)[:3, 3])
         / np.linalg.norm(rel(street.poses[0], street.poses[first])[:3, 3]))
    for i, T in got.items():
        G, E = rel(street.poses[0], street.poses[i]), rel(res[0].T_w_c, T)
        dist = np.linalg.norm(G[:3, 3])
        err = np.linalg.norm(E[:3, 3] / s - G[:3, 3])
        D = inverse_matrix(G) @ E
        ang = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)))
        assert err < 0.03 * dist and ang < 0.2, (i, err, dist, ang)
    vo_off = SemiDirectVO(street.camera, FrontendOptions(grid_size=20, first_map="two_view", init_recover_poses=False))
    out = [vo_off.process(Frame(i, 0.1 * i, street.images[i]), DepthMap(street.depths[i])) for i in range(first + 1)]
    assert vo_off.recoverable_from is None and all(not r.recovered for r in out)
    assert vo.recoverable_from is None  # a map is tracked


def test_two_view_scale_from_the_nearer_triangulated_points_resists_far_compression(street):
    """``init_depth_scale``: a depth right up to 12 m and compressed beyond (``12 (d / 12)^0.6``:
    x0.76 at 24 m, x0.5 at 70 m, as a network at range) biases the first map's baseline short when the points are chosen by
    their predicted depth (measured x0.88: far points predicted near enter), much less when they
    are the nearer half of the triangulated points at both views (x0.97; the nearer half reaches
    13 m here); with exact depth both are exact."""
    from dsnvo.core.lie import transform_points
    from dsnvo.frontend.two_view import TwoViewResult

    from .test_standby_depth import _two_view

    res, true_baseline = _two_view(street, 10, 14)
    P1 = transform_points(res.T_1_0, res.points0)  # the points in the second camera (unit baseline)
    uv1 = street.camera.project(P1)
    h, w = street.depths[14].shape
    keep = (P1[:, 2] > 0) & (uv1[:, 0] >= 0) & (uv1[:, 0] < w - 1) & (uv1[:, 1] >= 0) & (uv1[:, 1] < h - 1)
    res = TwoViewResult(res.T_1_0, res.uv0[keep], uv1[keep], res.points0[keep])

    def compressed(d):
        return DepthMap(np.where(d > 12.0, 12.0 * (np.maximum(d, 1e-6) / 12.0) ** 0.6, d).astype(np.float32))

    ratio = {}
    for mode in ("near_predicted", "near_triangulated"):
        ini = SemiDirectVO(street.camera, FrontendOptions(init_depth_scale=mode, depth_sample_radius=0)).initialiser
        ini._depth0 = DepthMap(street.depths[10])
        exact = ini.depth_baseline(res, DepthMap(street.depths[14])) / true_baseline
        assert abs(exact - 1.0) < 0.01, (mode, exact)
        ini._depth0 = compressed(street.depths[10])
        ratio[mode] = ini.depth_baseline(res, compressed(street.depths[14])) / true_baseline
    assert ratio["near_predicted"] < 0.92, ratio
    assert abs(ratio["near_triangulated"] - 1.0) < 0.04, ratio


def test_init_depth_scale_option_is_checked():
    from dsnvo.core.errors import ConfigError

    with pytest.raises(ConfigError, match="init_depth_scale"):
        FrontendOptions(init_depth_scale="median")
