"""CNN-SVO behaviours of the front end: warp geometry, seed convergence, corners."""

from __future__ import annotations

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.lie import SE3
from dsnvo.frontend.matcher import _HALF, affine_warp


def _plane_homography_warp(cam, T_cur_ref, uv, z0):
    """Finite-difference affine (same +-_HALF stencil) of the exact homography induced by the
    fronto-parallel plane z = z0 of the reference camera."""
    K = cam.K() if callable(getattr(cam, "K", None)) else np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    R, t = T_cur_ref[:3, :3], T_cur_ref[:3, 3]
    n = np.array([0.0, 0.0, 1.0])
    H = K @ (R + np.outer(t, n) / z0) @ np.linalg.inv(K)

    def h(p):
        q = H @ np.array([p[0], p[1], 1.0])
        return q[:2] / q[2]

    c0 = h(uv)
    return np.stack([(h(uv + [_HALF, 0.0]) - c0) / _HALF, (h(uv + [0.0, _HALF]) - c0) / _HALF], axis=1)


def test_affine_warp_exact_for_point_off_its_observation_ray():
    """A map point moved off the ray of its reference observation (as structure refinement or BA
    do) must not change the warp: it is centred on the observed pixel at the point's range."""
    cam = PinholeCamera(700.0, 700.0, 600.0, 180.0, 1200, 370)
    T_cur_ref = SE3.exp(np.array([0.1, -0.05, -1.5, 0.02, -0.04, 0.01])).matrix()
    uv = np.array([[900.0, 250.0]])
    z_true = 12.0
    p_on = cam.backproject(uv, np.array([z_true]))
    # displace the point by ~3 px in the reference image, keeping its range
    off = cam.backproject(uv + np.array([3.0, -2.0]), np.array([z_true]))
    p_off = off / np.linalg.norm(off) * np.linalg.norm(p_on)
    A_on = affine_warp(cam, T_cur_ref, uv, p_on)
    A_off = affine_warp(cam, T_cur_ref, uv, p_off)
    A_true = _plane_homography_warp(cam, T_cur_ref, uv[0], z_true)
    assert np.abs(A_on[0] - A_true).max() < 1e-9
    assert np.abs(A_off[0] - A_true).max() < 1e-9  # the warp stays exact
    # the old centre (the displaced 3-D point itself, offsets from the observed pixel) is off
    # by ~A*e/half-patch: 3.6 px over 5 px, i.e. far beyond the 1e-9 above
    z = p_off[:, 2]
    c0 = cam.project((T_cur_ref[:3, :3] @ p_off.T).T + T_cur_ref[:3, 3])
    cu = cam.project((T_cur_ref[:3, :3] @ cam.backproject(uv + [_HALF, 0.0], z).T).T + T_cur_ref[:3, 3])
    assert np.abs((cu - c0)[0] / _HALF - A_true[:, 0]).max() > 0.3


def test_seed_convergence_follows_cnn_svo_rule(street):
    """Seeds started from the (ground-truth) depth of a synthetic street keyframe, updated by the
    next frames: they converge by CNN-SVO's rule sigma < z_range / 50 with z_range = 1 / (0.5 d_min)
    (not SVO's 200 with 1 / d_min), the converged points are right, and SVO's rule converges far fewer."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.depth_filter import DepthFilter
    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.initializer import sample_depth
    from dsnvo.core.lie import inverse_matrix as inv_T
    from dsnvo.frontend.map import Keyframe
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid

    cam = street.camera
    pyr0 = build_pyramid(street.images[0], 5)
    counts = {}
    for rule in ("cnn", "svo"):
        o = FrontendOptions(grid_size=20, seed_convergence_rule=rule)
        df = DepthFilter(cam, o)
        kf = Keyframe(0, street.poses[0], pyr0, set(), 10.0, 4.0)
        uv, _ = detect_corners(pyr0, o)
        d, _ = sample_depth(DepthMap(street.depths[0]), uv, 0)
        ok = np.isfinite(d) & (d > 0)
        uv, d = uv[ok], d[ok]
        d_min = 4.0
        df.add_seeds(0, 0, uv, d, None, 10.0, d_min, "cnn")
        if rule == "cnn":
            assert np.allclose(df.z_range, np.maximum(2.0 / d_min, 1.5 * df.mu))
            assert np.all(df.conv_div == 50.0) and np.all(df.conv_rel == 0.0)
        else:
            assert np.all(df.conv_div == 200.0)
        n0, conv_pts, conv_kf = len(df), [], []
        for i in (2, 4, 6):
            out = df.update(build_pyramid(street.images[i], 5), street.poses[i], {0: kf})
            conv_pts.append(out.p_ref)
            # every seed still in the filter fails its own rule
            s = np.sqrt(df.sigma2)
            assert not np.any((s < df.z_range / df.conv_div) & (df.n_upd > 0) & (df.a / (df.a + df.b) >= 0.15))
        p = np.concatenate(conv_pts)
        counts[rule] = len(p)
        if rule == "cnn":
            assert len(p) > 0.3 * n0, (len(p), n0)
            assert np.all(p[:, 2] > 0)
    print(f"converged seeds: CNN-SVO rule {counts['cnn']}, SVO rule {counts['svo']}")
    assert counts["cnn"] > 2 * max(counts["svo"], 1)


def test_seed_budget_goes_to_seeds_in_view(street):
    """Over ``seed_max_per_frame``, the least-updated seeds are updated first; seeds that left the
    view are never searched, so they stayed least-updated and took the whole budget (a turn on
    the long synthetic drive: 400 selected, 2-11 updated). With ``seed_budget_in_view`` the budget
    goes to the seeds whose mean depth projects into the frame."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.depth_filter import DepthFilter
    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.initializer import sample_depth
    from dsnvo.frontend.map import Keyframe
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid

    cam = street.camera
    pyr0 = build_pyramid(street.images[0], 5)
    back = street.poses[0].copy()
    back[:3, :3] = back[:3, :3] @ np.diag([-1.0, 1.0, -1.0])  # the same place, looking backwards
    stats = {}
    for in_view in (True, False):
        o = FrontendOptions(grid_size=20, seed_budget_in_view=in_view)
        uv, _ = detect_corners(pyr0, o)
        d, _ = sample_depth(DepthMap(street.depths[0]), uv, 0)
        uv, d = uv[np.isfinite(d) & (d > 0)], d[np.isfinite(d) & (d > 0)]
        df = DepthFilter(cam, o)
        df.add_seeds(0, 0, uv, d, None, 10.0, 4.0, "cnn")
        df.n_upd[:] = 1  # updated once already (the backward filtering of their keyframe)
        n_view = len(df)
        df.add_seeds(1, 1, uv, d, None, 10.0, 4.0, "cnn")  # never updated, behind the camera from now on
        o.seed_max_per_frame = n_view
        kfs = {0: Keyframe(0, street.poses[0], pyr0, set(), 10.0, 4.0), 1: Keyframe(1, back, pyr0, set(), 10.0, 4.0)}
        df.update(build_pyramid(street.images[4], 5), street.poses[4], kfs)
        stats[in_view] = dict(df.stats)
    # in view: every selected seed is searched (the ones in the frame), a third and more updated
    assert stats[True]["searched"] == stats[True]["selected"] > 0.4 * n_view
    assert stats[True]["updated"] > 0.25 * n_view
    # all seeds: the never-updated ones behind the camera take the budget, nothing is searched
    assert stats[False]["selected"] == n_view and stats[False]["searched"] == 0


def _edge_and_corner_image():
    img = np.full((120, 200), 60, np.uint8)
    img[:, 100:] = 190  # a long vertical step edge (x = 100)
    img[30:50, 20:40] = 230  # a bright square: 4 true corners
    img[80:100, 150:170] = 10  # a dark square on the bright side: 4 true corners
    import cv2

    return cv2.GaussianBlur(img, (3, 3), 0)  # slight blur as a lens does (and FAST's non-maximum ties)


def test_shi_tomasi_corners_reject_edge_points():
    """On a step edge the structure tensor has one large and one ~zero eigenvalue: Shi-Tomasi
    scores stay below the threshold all along it, so only the squares' corners are kept."""
    from dsnvo.frontend.features import detect_corners, shi_tomasi_map
    from dsnvo.frontend.options import FrontendOptions

    img = _edge_and_corner_image()
    st = shi_tomasi_map(img.astype(np.float32))
    assert st[10:110, 96:104].max() < 1e-3  # straight edge: min eigenvalue zero
    assert st[28:33, 18:23].max() > 100  # a square corner: both eigenvalues large
    o = FrontendOptions(grid_size=10, corner_score="shi_tomasi", corner_n_levels=1, corner_min_score=20.0,
                        feature_patch_size=8, fast_threshold=10)
    uv, score = detect_corners([img.astype(np.float32)], o)
    corners = np.array([[20, 30], [40, 30], [20, 50], [40, 50], [150, 80], [170, 80], [150, 100], [170, 100]], float)
    assert len(uv) >= 4 and np.all(score > 20.0)
    dist = np.linalg.norm(uv[:, None, :] - corners[None], axis=2).min(axis=1)
    assert dist.max() <= 3.0, uv[dist > 3.0]  # nothing on the step edge
    # the edge is strong (a gradient-energy or response ranking would favour it), yet rejected
    grad = np.abs(np.diff(img.astype(float), axis=1))
    assert grad[10:110, 99].min() > 50


def test_highway_preset_tracked():
    """The synthetic highway (2.7 m/frame, guard rails, sparse roadside), 30 frames at its
    640x192 size: every frame tracked with ground-truth depth, front end alone (no BA).
    (``none`` without BA loses this clip after ~20 frames; with BA, in ``dsnvo run``, all 150
    frames are tracked at a 20 px grid; not asserted here.)"""
    from dataclasses import replace

    from dsnvo.core.types import DepthMap, Frame, Trajectory
    from dsnvo.data.synthetic import PRESETS, render_frames, synth_camera
    from dsnvo.eval.metrics import ate
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.vo import SemiDirectVO

    cfg = replace(PRESETS["sim06"], n_frames=30)
    frames = list(render_frames(cfg))
    cam = synth_camera(cfg)
    gt = Trajectory(np.arange(30) * 0.1, np.stack([T.matrix() for _, T, _, _, _ in frames]))
    assert gt.path_length() > 55.0  # highway speed: 61.6 m in 30 frames (2-2.7 m per frame)
    for with_depth in (True,):
        vo = SemiDirectVO(cam, FrontendOptions(grid_size=20))
        res = [vo.process(Frame(i, 0.1 * i, left), DepthMap(depth) if with_depth else None)
               for i, _, left, _, depth in frames]
        st = [r.status for r in res]
        if with_depth:
            assert vo.n_maps == 1  # (without depth, standby re-initialisations swap maps without a loss)
        start = next(k for k, s in enumerate(st) if s.tracked and k > 0) if not with_depth else 0
        assert all(s.tracked for s in st[start:]), [s.name for s in st]
        if with_depth:
            est = Trajectory(gt.timestamps, np.stack([r.T_w_c for r in res]))
            e = ate(gt, est, align="se3")["rmse"]
            print(f"highway gt depth: ATE SE3 {e:.3f} m over {gt.path_length():.0f} m")
            assert e < 0.01 * gt.path_length()  # measured 0.287 m over 61.6 m (0.47 %): ~2x margin
