"""``mono_standby_mode = points``: the monocular standby's tracks join the map, triangulated with the
poses the map tracked, instead of a two-view map replacing it (a rescale at every swap)."""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.errors import ConfigError
from dsnvo.core.types import Frame
from dsnvo.frontend.two_view import TwoViewResult
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO


def _tracks(street, i0: int, i1: int, noise_px: float = 0.3):
    """Ground-truth correspondences of frames i0, i1 (pixels with noise) and their world points."""
    cam = street.camera
    h, w = street.depths[i0].shape
    rng = np.random.default_rng(0)
    uv0 = np.column_stack([rng.uniform(20, w - 20, 600), rng.uniform(20, h - 20, 600)])
    z = street.depths[i0][uv0[:, 1].astype(int), uv0[:, 0].astype(int)].astype(float)
    uv0, z = uv0[(z > 0) & (z < 60)], z[(z > 0) & (z < 60)]
    Xw = cam.backproject(uv0, z) @ street.poses[i0][:3, :3].T + street.poses[i0][:3, 3]
    Xc1 = (Xw - street.poses[i1][:3, 3]) @ street.poses[i1][:3, :3]
    front = Xc1[:, 2] > 0.5
    uv1 = cam.project(Xc1[front])
    keep = cam.in_image(uv1, border=10)
    uv0, uv1, Xw = uv0[front][keep], uv1[keep], Xw[front][keep]
    uv0 = uv0 + rng.normal(0, noise_px, uv0.shape)
    uv1 = uv1 + rng.normal(0, noise_px, uv1.shape)
    return TwoViewResult(np.eye(4), uv0, uv1, np.zeros_like(Xw)), Xw, uv1


def test_standby_points_are_triangulated_with_the_tracked_poses(street):
    """With the true poses the points come out where they are (median error 1 % of their depth,
    bound 2 %), at the current frame's pixels; rays closer than ``standby_min_parallax`` are
    dropped (a 30 deg threshold keeps none)."""
    res, Xw, uv1 = _tracks(street, 10, 16)
    ini = SemiDirectVO(street.camera, FrontendOptions()).initialiser
    ini.anchor = street.poses[10].copy()
    X, uv = ini.standby_points(res, street.poses[16])
    assert len(X) > 0.5 * len(Xw)
    # the kept points are a subset, in order: match them back by pixel
    j = np.array([np.flatnonzero(np.all(uv1 == u, axis=1))[0] for u in uv])
    depth = np.linalg.norm(Xw[j] - street.poses[16][:3, 3], axis=1)
    rel = np.linalg.norm(X - Xw[j], axis=1) / depth
    assert np.median(rel) < 0.02, np.median(rel)
    ini.o.standby_min_parallax = 30.0
    assert len(ini.standby_points(res, street.poses[16])[0]) == 0


def _mono_run(street, mode: str, n: int = 90):
    o = FrontendOptions(grid_size=20, mono_standby_mode=mode, mono_standby_below=10_000)
    vo = SemiDirectVO(street.camera, o)
    res = [vo.process(Frame(i, 0.1 * i, street.images[i]), None) for i in range(n)]
    return vo, res


def test_points_keep_the_map_and_its_scale_where_swaps_replace_it(street):
    """The standby runs at every frame (``mono_standby_below`` above any count): with "points" the
    first map is never replaced and the scale holds (est/true distance from the first map frame:
    within 5 % over the run); with "swap" the map is replaced again and again."""
    vo, res = _mono_run(street, "points")
    assert vo.n_maps == 1
    first = next(j for j, r in enumerate(res) if r.is_keyframe)
    assert all(r.status.tracked for r in res[first:])
    ratios = []
    for j in range(first + 20, len(res), 10):
        est = np.linalg.norm(res[j].T_w_c[:3, 3] - res[first].T_w_c[:3, 3])
        true = np.linalg.norm(street.poses[j][:3, 3] - street.poses[first][:3, 3])
        ratios.append(est / true)
    ratios = np.array(ratios)
    assert np.all(np.abs(ratios / ratios[0] - 1) < 0.05), ratios / ratios[0]
    vo_s, _ = _mono_run(street, "swap")
    assert vo_s.n_maps > 3


def test_standby_mode_is_checked():
    with pytest.raises(ConfigError, match="mono_standby_mode"):
        FrontendOptions(mono_standby_mode="merge")


def test_prefetched_klt_gives_the_tracks_of_the_inline_call(street, monkeypatch):
    """The KLT started in the worker thread while a frame is tracked (``prefetch``) is the same
    computation as the inline one: tracks equal bit for bit, also when a prefetch for another
    frame is pending (it is dropped); and a whole monocular run with the standby on at every frame
    gives the same poses with and without it."""
    from dsnvo.frontend.two_view import TwoViewInitialiser

    def attempt(prefetch_index=None):
        tv = TwoViewInitialiser(street.camera, FrontendOptions(grid_size=20))
        assert tv.add_first(0, street.images[0])
        out = []
        for i in range(1, 8):
            if prefetch_index is not None:
                tv.prefetch(street.images[i], prefetch_index(i))
            tv.add_frame(street.images[i], i, solve=False)
            out.append(tv.uv_cur.copy())
        return out

    inline = attempt()
    assert all(np.array_equal(a, b) for a, b in zip(inline, attempt(lambda i: i)))
    assert all(np.array_equal(a, b) for a, b in zip(inline, attempt(lambda i: i + 1)))  # stale: recomputed
    with_prefetch = [r.T_w_c for r in _mono_run(street, "points", n=40)[1]]
    calls = []
    monkeypatch.setattr(TwoViewInitialiser, "prefetch", lambda self, image, index: calls.append(index))
    without = [r.T_w_c for r in _mono_run(street, "points", n=40)[1]]
    assert len(calls) > 20  # the standby ran on most frames
    assert all(np.array_equal(a, b) for a, b in zip(with_prefetch, without))


def test_two_view_essential_matrix_with_local_optimisation_recovers_the_motion(street):
    """``init_ransac_method = "usac_accurate"`` (the pipeline's choice for network depth): the
    two-view solution of the street's first frames has the ground-truth rotation within 0.12 deg
    and translation direction within 0.4 deg for every RANSAC seed. OpenCV's classic RANSAC (the
    model of the best minimal sample; a front end built without the pipeline resolves "learned" to
    it) is off by up to 0.3 deg / 2 deg on the same tracks; an unknown method is an error."""
    from dsnvo.frontend.two_view import TwoViewInitialiser

    def errors(method, seed):
        tv = TwoViewInitialiser(street.camera, FrontendOptions(grid_size=20, init_ransac_method=method), seed=seed)
        assert tv.add_first(0, street.images[0])
        for i in range(1, 20):
            res = tv.add_frame(street.images[i], i)
            if res is not None:
                break
        G = np.linalg.inv(street.poses[i]) @ street.poses[0]  # true T_1_0
        dR = res.T_1_0[:3, :3].T @ G[:3, :3]
        rot = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        t, tg = res.T_1_0[:3, 3], G[:3, 3]
        return rot, np.degrees(np.arccos(np.clip(t @ tg / np.linalg.norm(t) / np.linalg.norm(tg), -1, 1)))

    assert FrontendOptions().init_ransac_method == "learned"
    usac = np.array([errors("usac_accurate", s) for s in range(4)])
    classic = np.array([errors("ransac", s) for s in range(4)])
    assert np.array_equal(classic, np.array([errors("learned", s) for s in range(4)]))
    assert (usac[:, 0] < 0.12).all() and (usac[:, 1] < 0.4).all(), usac
    assert classic[:, 1].max() > 0.4 and classic[:, 0].mean() > usac[:, 0].mean(), classic
    with pytest.raises(ConfigError, match="init_ransac_method"):
        FrontendOptions(init_ransac_method="lmeds")
