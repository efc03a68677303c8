"""Stage-level tests against ground truth: pyramid, sparse alignment, feature alignment, depth filter,
pose optimisation, options."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dsnvo.core.errors import ConfigError, DataError
from dsnvo.core.lie import SE3
from dsnvo.frontend.kernels import align2d_batch, warp_patches
from dsnvo.frontend.depth_filter import converged, init_seeds, update_seeds
from dsnvo.frontend.features import detect_features
from dsnvo.core.lie import inverse_matrix as inv_T, transform_points as transform
from dsnvo.frontend.matcher import affine_warp, clip_segments
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.pose_optimizer import optimize_pose
from dsnvo.frontend.pyramid import build_pyramid, from_level, to_level
from dsnvo.frontend.sparse_align import sparse_align


# ----------------------------------------------------------------------------- pyramid / options
def test_pyramid_geometry_matches_camera():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (375, 1241)).astype(np.uint8)
    pyr = build_pyramid(img, 5)
    from dsnvo.core.camera import PinholeCamera

    cam = PinholeCamera(700.0, 700.0, 620.0, 187.0, 1241, 375)
    for L, im in enumerate(pyr):
        c = cam.pyramid_level(L)
        assert im.shape == (c.height, c.width)
    # a level-1 pixel is the mean of its 2x2 block
    assert pyr[1][3, 5] == pytest.approx(img[6:8, 10:12].astype(np.float32).mean())
    uv = np.array([[10.3, 20.7]])
    assert np.allclose(from_level(to_level(uv, 3), 3), uv)
    with pytest.raises(DataError):
        build_pyramid(np.zeros((4, 4, 3), np.uint8), 2)


def test_options_validate():
    FrontendOptions()
    with pytest.raises(ConfigError):
        FrontendOptions(seed_rule="magic")
    with pytest.raises(ConfigError):
        FrontendOptions(align_min_level=3, align_max_level=2)
    with pytest.raises(ConfigError):
        FrontendOptions(robust_kernel="l1")


# ----------------------------------------------------------------------------- sparse image alignment
def _ref_features(street, k):
    img = street.images[k]
    uv, _ = detect_features(img, 20, 15, border=8)
    d = street.depths[k][np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
    ok = (d > 0) & (d < 200)
    return uv[ok], street.camera.backproject(uv[ok], d[ok])


@pytest.mark.parametrize("exposure", [1.0, 0.7])
def test_sparse_alignment_recovers_motion(street, exposure):
    """Frames 10 -> 12 (about 2 m forward) from the identity start; optionally 30 % darker."""
    cam, o = street.camera, FrontendOptions()
    uv, p_ref = _ref_features(street, 10)
    cur = street.images[12].astype(np.float32) * exposure
    ref_pyr, cur_pyr = build_pyramid(street.images[10], 5), build_pyramid(cur, 5)
    T_true = inv_T(street.poses[12]) @ street.poses[10]
    motion = np.linalg.norm(T_true[:3, 3])
    assert motion > 1.5
    res = sparse_align(ref_pyr, cur_pyr, cam, uv, p_ref, np.eye(4), o)
    D = SE3.from_matrix(inv_T(T_true) @ res.T_cur_ref)
    assert np.linalg.norm(D.t) < 0.01 * motion
    assert np.degrees(D.rotation_angle()) < 0.1
    assert res.gain == pytest.approx(exposure, abs=0.05)


# ----------------------------------------------------------------------------- feature alignment
def _noise_texture(seed=0, shape=(240, 320)):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.5)
    return np.clip((img - img.mean()) * 4 + 128, 0, 255).astype(np.float32)


def test_feature_alignment_subpixel_shift():
    img = _noise_texture()
    shift = np.array([0.37, -0.61])
    moved = cv2.warpAffine(img, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), img.shape[::-1], flags=cv2.INTER_CUBIC)
    pts = np.array([[60.0, 60], [120, 90], [200, 150], [250, 70], [160, 180]])
    patches, ok = warp_patches(img, pts, np.tile(np.eye(2), (len(pts), 1, 1)), 10)
    assert ok.all()
    start = pts + np.array([1.2, -0.9])  # start 1.5 px away from the answer
    res, conv = align2d_batch(moved, patches, start, 20, 1e-4)
    assert conv.all()
    err = np.abs(res - pts - shift)
    assert err.max() < 0.1 and err.mean() < 0.04  # cv2 warps quantise to 1/32 px


def test_feature_alignment_affine_warp():
    """Rotation 8 deg, scale 1.15, shear: the affine pre-warp lets 2-D alignment find the exact centre."""
    img = _noise_texture(1)
    ang = np.radians(8.0)
    A = 1.15 * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]]) @ np.array([[1.0, 0.08], [0.0, 1.0]])
    c = np.array([160.0, 120.0])
    t = c - A @ c + np.array([0.3, 0.45])
    warped = cv2.warpAffine(img, np.hstack([A, t[:, None]]).astype(np.float32), img.shape[::-1], flags=cv2.INTER_CUBIC)
    pts = np.array([[140.0, 110], [180, 130], [150, 140], [170, 100]])
    truth = pts @ A.T + t
    Ainv = np.linalg.inv(A)
    patches, ok = warp_patches(img, pts, np.tile(Ainv, (len(pts), 1, 1)), 10)
    res, conv = align2d_batch(warped, patches, truth + 1.0, 20, 1e-4)
    assert ok.all() and conv.all()
    assert np.abs(res - truth).max() < 0.1
    # without the pre-warp, the same alignment is clearly worse or fails
    p_id, _ = warp_patches(img, pts, np.tile(np.eye(2), (len(pts), 1, 1)), 10)
    r_id, c_id = align2d_batch(warped, p_id, truth + 1.0, 20, 1e-4)
    err_id = np.where(c_id, np.linalg.norm(r_id - truth, axis=1), np.inf)
    assert np.median(err_id) > 3 * np.abs(res - truth).max()


def test_affine_warp_of_forward_motion():
    """Fronto-parallel point, camera moves forward: the warp is the magnification z_ref / z_cur."""
    from dsnvo.core.camera import PinholeCamera

    cam = PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480)
    T_cur_ref = np.eye(4)
    T_cur_ref[2, 3] = -2.0  # the point 10 m ahead is 8 m ahead after the motion
    uv = np.array([[400.0, 300.0]])
    A = affine_warp(cam, T_cur_ref, uv, cam.backproject(uv, np.array([10.0])))
    assert np.allclose(A[0], np.eye(2) * 10.0 / 8.0, atol=1e-9)


def test_clip_segments():
    a = np.array([[-10.0, 5.0], [2.0, 2.0], [-5.0, -5.0]])
    b = np.array([[30.0, 5.0], [8.0, 8.0], [-1.0, -1.0]])
    ca, cb, ok = clip_segments(a, b, 0.0, 0.0, 20.0, 20.0)
    assert ok.tolist() == [True, True, False]
    assert np.allclose(ca[0], [0.0, 5.0]) and np.allclose(cb[0], [20.0, 5.0])
    assert np.allclose(ca[1], a[1]) and np.allclose(cb[1], b[1])


def _plane_pair(depth=9.7, tx=0.5):
    """A textured fronto-parallel plane ``depth`` m ahead, seen from the reference camera and
    from a camera moved ``tx`` m to the right: the image shifts by ``fx tx / depth`` px."""
    from dsnvo.core.camera import PinholeCamera

    cam = PinholeCamera(500.0, 500.0, 160.0, 120.0, 320, 240)
    ref = _noise_texture(2)
    shift = cam.fx * tx / depth
    cur = cv2.warpAffine(ref, np.float32([[1, 0, -shift], [0, 1, 0]]), ref.shape[::-1], flags=cv2.INTER_CUBIC)
    T_cur_ref = np.eye(4)
    T_cur_ref[0, 3] = -tx
    uv = np.array([[120.0, 60.0], [150.5, 100.25], [200.0, 150.0], [230.0, 90.0], [140.0, 180.0]])
    return cam, build_pyramid(ref, 3), build_pyramid(cur, 3), T_cur_ref, uv, uv - [shift, 0.0]


def test_epipolar_match_finds_the_true_pixel():
    """Seeds whose hypotheses bracket the plane's depth (mean 30 % off) find the pixel the plane
    projects to, to sub-pixel; a segment that stays outside the image is not searched."""
    from dsnvo.frontend.matcher import epipolar_match

    cam, pyr_r, pyr_c, T, uv, truth = _plane_pair()
    f = cam.bearing(uv)
    r_true = 9.7 * np.linalg.norm(f, axis=1)
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    out, found, searched = epipolar_match(pyr_c, cam, T, pyr_r[0], uv, f, 1.3 * r_true, 0.5 * r_true, 3.0 * r_true,
                                          8, 2, 0.7, 2000.0, 100.0)
    assert found.all() and searched.all()
    assert np.abs(out - truth).max() < 0.1
    # a seed far to the left whose whole segment projects left of the image: no measurement
    f_out = cam.bearing(np.array([[2.0, 120.0]]))
    f_out /= np.linalg.norm(f_out)
    _, found1, searched1 = epipolar_match(pyr_c, cam, T, pyr_r[0], np.array([[2.0, 120.0]]), f_out,
                                          np.array([2.0]), np.array([1.0]), np.array([3.0]), 8, 2, 0.7, 2000.0, 100.0)
    assert not found1[0] and not searched1[0]


def test_align_features_refines_an_off_prediction():
    """Map points on the plane, predicted 1.5 px off by a wrong pose, are aligned to where they are."""
    from dsnvo.frontend.matcher import align_features

    cam, pyr_r, pyr_c, T, uv, truth = _plane_pair()
    pts = cam.backproject(uv, np.full(len(uv), 9.7))  # reference frame = world
    T_wrong = T.copy()
    T_wrong[0, 3] += 1.5 * 9.7 / cam.fx  # the prediction 1.5 px to the right
    T_wrong[1, 3] -= 1.0 * 9.7 / cam.fy  # and 1 px up
    out, lev, ok = align_features(pyr_c, cam, T_wrong, [pyr_r[0]], [np.eye(4)], np.zeros(len(uv), np.int64), uv, pts,
                                  8, 20, 2, 3.0)
    assert ok.all() and (lev == 0).all()  # no magnification: searched at level 0
    assert np.abs(out - truth).max() < 0.1
    # a prediction off by more than max_shift is refused
    _, _, ok_far = align_features(pyr_c, cam, T_wrong, [pyr_r[0]], [np.eye(4)], np.zeros(len(uv), np.int64), uv, pts,
                                  8, 20, 2, 1.0)
    assert not ok_far.any()


def test_depth_filter_seeds_converge_on_a_plane_of_known_depth():
    """Seeds of a keyframe looking at a textured plane 9.7 m ahead, started from the scene's mean
    depth (SVO's rule, no prior), converge to the plane's depth within 2 % as the camera slides past."""
    from types import SimpleNamespace

    from dsnvo.core.camera import PinholeCamera
    from dsnvo.frontend.depth_filter import DepthFilter

    cam = PinholeCamera(500.0, 500.0, 160.0, 120.0, 320, 240)
    ref = _noise_texture(2)
    o = FrontendOptions(grid_size=20)
    df = DepthFilter(cam, o)
    uv = np.array([[120.0, 60.0], [150.5, 100.25], [200.0, 150.0], [230.0, 90.0], [140.0, 180.0], [100.0, 120.0]])
    df.add_seeds(0, 0, uv, None, None, depth_median=15.0, depth_min=3.0, rule="none")
    kfs = {0: SimpleNamespace(pyr=build_pyramid(ref, 5), T_w_c=np.eye(4))}
    depth, done = 9.7, {}
    for k in range(1, 25):
        tx = 0.05 * k  # the camera moves right along the plane
        cur = cv2.warpAffine(ref, np.float32([[1, 0, -cam.fx * tx / depth], [0, 1, 0]]), ref.shape[::-1],
                             flags=cv2.INTER_CUBIC)
        T_w_c = np.eye(4)
        T_w_c[0, 3] = tx
        out = df.update(build_pyramid(cur, 5), T_w_c, kfs)
        for u, p in zip(out.uv, out.p_ref):
            done[tuple(u)] = p[2]
    assert len(done) == len(uv)  # every seed converged
    assert np.allclose(list(done.values()), depth, rtol=0.02), done
    assert df.stats["updated"] >= len(uv) and df.stats["found"] <= df.stats["searched"]


# ----------------------------------------------------------------------------- depth filter
def _run_filter(rule, d_true, d_pred, n_max, seed, outlier_frac=0.3):
    """Updates until convergence with measurements of inverse depth (tau = 2 % of the truth)."""
    rng = np.random.default_rng(seed)
    z_min, z_med = 2.0, 15.0
    mu, s2, zr = init_seeds(np.array([d_pred]), None, rule, z_med, z_min)
    a, b = np.array([10.0]), np.array([10.0])
    rho = 1.0 / d_true
    tau = 0.02 * rho
    for k in range(1, n_max + 1):
        if rng.uniform() < outlier_frac:
            x = rng.uniform(0.0, zr[0])  # outlier: uniform over the inverse-depth range
        else:
            x = rho + tau * rng.normal()
        mu, s2, a, b = update_seeds(mu, s2, a, b, zr, np.array([x]), np.array([tau**2]))
        if converged(s2, zr, 200.0)[0]:
            return k, 1.0 / mu[0]
    return None, 1.0 / mu[0]


def test_depth_filter_converges_with_outliers():
    d_true = 12.0
    for seed in range(5):
        k, d = _run_filter("none", d_true, np.nan, 200, seed)
        assert k is not None, f"seed {seed} did not converge"
        assert abs(d - d_true) / d_true < 0.05


def test_depth_prior_converges_faster_than_none():
    d_true = 12.0
    n_cnn, n_none = [], []
    for seed in range(8):
        k1, d1 = _run_filter("cnn", d_true, d_true * 1.1, 200, seed)
        k2, d2 = _run_filter("none", d_true, np.nan, 200, seed)
        assert k1 is not None and k2 is not None
        assert abs(d1 - d_true) / d_true < 0.05 and abs(d2 - d_true) / d_true < 0.05
        n_cnn.append(k1)
        n_none.append(k2)
    assert np.mean(n_cnn) < np.mean(n_none)
    assert sum(a <= b for a, b in zip(n_cnn, n_none)) >= 6


def test_seed_rules():
    d = np.array([10.0, np.nan])
    sd = np.array([0.5, 0.5])
    mu, s2, zr = init_seeds(d, sd, "cnn", 20.0, 2.0)
    assert mu[0] == pytest.approx(0.1) and np.sqrt(s2[0]) == pytest.approx(0.1 / 6)
    assert mu[1] == pytest.approx(1 / 20.0) and np.sqrt(s2[1]) == pytest.approx(0.5 / 6)  # no depth: SVO default
    mu, s2, _ = init_seeds(d, sd, "provider", 20.0, 2.0)
    assert np.sqrt(s2[0]) == pytest.approx(0.5 / 100.0)  # sigma_d / d^2
    mu, s2, _ = init_seeds(d, sd, "none", 20.0, 2.0)
    assert np.allclose(mu, 1 / 20.0)


# ----------------------------------------------------------------------------- pose optimisation
@pytest.mark.parametrize("kernel", ["tukey", "huber"])
def test_pose_optimizer_with_outliers(kernel):
    from dsnvo.core.camera import PinholeCamera

    rng = np.random.default_rng(3)
    cam = PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480)
    pts = np.c_[rng.uniform(-8, 8, 150), rng.uniform(-3, 3, 150), rng.uniform(4, 40, 150)]
    T_c_w = SE3.exp([0.3, -0.1, 1.0, 0.02, -0.05, 0.01]).matrix()
    uv = cam.project(transform(T_c_w, pts)) + rng.normal(0, 0.5, (150, 2))
    bad = rng.choice(150, 30, replace=False)
    uv[bad] += rng.uniform(-40, 40, (30, 2))
    start = SE3.exp([0.0, 0.0, 0.6, 0.0, 0.0, 0.0]).matrix() @ T_c_w
    res = optimize_pose(start, pts, uv, np.zeros(150, int), cam, kernel, 15, 2.0)
    D = SE3.from_matrix(res.T_c_w @ inv_T(T_c_w))
    assert np.linalg.norm(D.t) < 0.03 and np.degrees(D.rotation_angle()) < 0.1
    assert not res.inliers[bad].any() or res.inliers[bad].sum() <= 2
    assert res.inliers.sum() >= 110


def test_keyframe_pickles_its_pyramid_as_the_8bit_image(street):
    """Resume snapshots: a keyframe's pyramid travels as its uint8 image and comes back
    bit-identical (measured: 0.12 MB instead of 0.65 MB at 640x192, 4 levels)."""
    import pickle

    from dsnvo.frontend.map import Keyframe, pack_pyramid
    from dsnvo.frontend.pyramid import build_pyramid

    pyr = build_pyramid(street.images[3], 4)
    kf = Keyframe(3, street.poses[3], pyr, {1, 2}, 10.0, 4.0)
    blob = pickle.dumps(kf)
    back = pickle.loads(blob)
    assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(back.pyr, pyr)) and len(back.pyr) == 4
    assert back.point_ids == {1, 2} and np.array_equal(back.T_w_c, kf.T_w_c)
    assert len(blob) < 0.25 * len(pickle.dumps(pyr))
    # a pyramid that is not build_pyramid of an 8-bit image is kept as it is
    odd = [p + 0.5 for p in pyr]
    assert pack_pyramid(odd) is odd


def test_auto_grid_size_follows_the_image_size(street):
    """``grid_size = 0`` (default): 30 px on KITTI's frames, 20 px at the presets' 640x192 (at
    least AUTO_GRID_CELLS cells, 20-30 px); the front end and the corner detector resolve it
    the same way, and an explicit size is kept."""
    from dsnvo.frontend.features import AUTO_GRID_CELLS, auto_grid_size, detect_corners
    from dsnvo.frontend.vo import SemiDirectVO

    assert FrontendOptions().grid_size == 0
    assert auto_grid_size(1241, 376) == 30 and auto_grid_size(1226, 370) == 30
    assert auto_grid_size(640, 192) == 20 and 640 * 192 / 20**2 >= AUTO_GRID_CELLS
    assert auto_grid_size(320, 96) == 20 and auto_grid_size(4000, 3000) == 30
    cam = street.camera
    assert SemiDirectVO(cam, FrontendOptions()).o.grid_size == auto_grid_size(cam.width, cam.height)
    assert SemiDirectVO(cam, FrontendOptions(grid_size=25)).o.grid_size == 25
    img = street.images[0]
    for a, b in zip(detect_corners(img, FrontendOptions()),
                    detect_corners(img, FrontendOptions(grid_size=auto_grid_size(cam.width, cam.height)))):
        assert np.array_equal(a, b)
    with pytest.raises(ConfigError):
        FrontendOptions(grid_size=-1)


def test_network_prior_sigma_is_range_weighted_only_when_asked():
    """BA prior sigma: without a provider sigma d/6 x max(1, d/20); a provider's sigma is kept
    ("never") or range-weighted the same way ("always"); an unknown mode is a config error."""
    from dsnvo.frontend.depth_filter import prior_sigma_from_range

    d = np.array([5.0, 20.0, 40.0, 80.0, 30.0])
    s = np.array([0.5, 2.0, 4.0, 8.0, np.nan])
    w = np.array([1.0, 1.0, 2.0, 4.0, 1.5])
    never = prior_sigma_from_range(d, FrontendOptions(ba_prior_range_provider="never"), s)
    always = prior_sigma_from_range(d, FrontendOptions(ba_prior_range_provider="always"), s)
    fallback = d / 6.0 * w
    np.testing.assert_allclose(never, np.where(np.isfinite(s), s, fallback))
    np.testing.assert_allclose(always, np.where(np.isfinite(s), s * w, fallback))
    np.testing.assert_allclose(prior_sigma_from_range(d, FrontendOptions()), fallback)
    # "learned" unresolved (a front end without the pipeline) reads as "never"
    np.testing.assert_allclose(prior_sigma_from_range(d, FrontendOptions(), s), never)
    with pytest.raises(ConfigError):
        FrontendOptions(ba_prior_range_provider="sometimes")


def test_alignment_kernels_exp_and_solve_match_numpy():
    """The sparse-alignment kernel's SE(3) exponential and SPD solve against dsnvo.core.lie / numpy."""
    from dsnvo.core.numba_linalg import cholesky_solve
    from dsnvo.frontend.kernels.image import se3_exp as _se3_exp

    rng = np.random.default_rng(3)
    for xi in (rng.normal(size=6), 1e-10 * rng.normal(size=6), np.r_[rng.normal(size=3), 0.0, 0.0, 0.0]):
        assert np.allclose(_se3_exp(xi), SE3.exp(xi).matrix(), atol=1e-12)
    A = rng.normal(size=(8, 8))
    H = A @ A.T + 0.1 * np.eye(8)
    g = rng.normal(size=8)
    x, ok = cholesky_solve(H, g)
    assert ok and np.allclose(x, np.linalg.solve(H, g), atol=1e-10)
    # the leading block only (no brightness parameters), as align_level solves it
    x6, ok6 = cholesky_solve(H[:6, :6].copy(), g[:6].copy())
    assert ok6 and np.allclose(x6, np.linalg.solve(H[:6, :6], g[:6]), atol=1e-10)
    assert not cholesky_solve(-H, g)[1]  # not positive definite
