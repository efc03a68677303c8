"""CNN-SVO behaviours of the front end: warp geometry, seed convergence, corners."""

from __future__ import annotations

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.lie import SE3
from dsnvo.frontend.matcher import PATCH_HALF, affine_warp


def _plane_homography_warp(cam, T_cur_ref, uv, z0):
    """Finite-difference affine (same +-PATCH_HALF stencil) of the exact homography induced by the
    fronto-parallel plane z = z0 of the reference camera."""
    K = cam.K() if callable(getattr(cam, "K", None)) else np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    R, t = T_cur_ref[:3, :3], T_cur_ref[:3, 3]
    n = np.array([0.0, 0.0, 1.0])
    H = K @ (R + np.outer(t, n) / z0) @ np.linalg.inv(K)

    def h(p):
        q = H @ np.array([p[0], p[1], 1.0])
        return q[:2] / q[2]

    c0 = h(uv)
    return np.stack([(h(uv + [PATCH_HALF, 0.0]) - c0) / PATCH_HALF, (h(uv + [0.0, PATCH_HALF]) - c0) / PATCH_HALF], axis=1)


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
    cu = cam.project((T_cur_ref[:3, :3] @ cam.backproject(uv + [PATCH_HALF, 0.0], z).T).T + T_cur_ref[:3, 3])
    assert np.abs((cu - c0)[0] / PATCH_HALF - A_true[:, 0]).max() > 0.3


def _street_seeds(street, o):
    """A depth filter for the street's first frame as a keyframe, and its corners with their true
    depth: ``(filter, keyframe, uv, depth)``."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.depth_filter import DepthFilter
    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.map import Keyframe
    from dsnvo.frontend.pyramid import build_pyramid
    from dsnvo.frontend.two_view import sample_depth

    pyr0 = build_pyramid(street.images[0], 5)
    kf = Keyframe(0, street.poses[0], pyr0, set(), 10.0, 4.0)
    uv, _ = detect_corners(pyr0, o)
    d, _ = sample_depth(DepthMap(street.depths[0]), uv, 0)
    ok = np.isfinite(d) & (d > 0)
    return DepthFilter(street.camera, o), kf, uv[ok], d[ok]


def test_seed_convergence_follows_cnn_svo_rule(street):
    """Seeds started from the (ground-truth) depth of a synthetic street keyframe, updated by the
    next frames, converge by CNN-SVO's rule as its C++ has it: ``Seed(ftr, mean, min, depth_real)``
    sets ``sigma2 = 1 / (36 depth_real^2)`` and ``z_range = 1 / depth_min``, FrameHandlerMono passes
    ``0.5 * depth_min``, and depth_filter.h's ``seed_convergence_sigma2_thresh`` is 50 (SVO's 200).
    dsnvo's own addition, ``z_range >= 1.5 mu`` (a seed nearer than half the keyframe's nearest
    depth keeps a range of its own), binds only for such seeds. SVO's rule converges far fewer."""
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid

    counts = {}
    for rule in ("cnn", "svo"):
        df, kf, uv, d = _street_seeds(street, FrontendOptions(grid_size=20, seed_convergence_rule=rule))
        d_min = 4.0
        df.add_seeds(0, 0, uv, d, None, 10.0, d_min, "cnn")
        if rule == "cnn":
            cpp_z_range = 1.0 / (0.5 * d_min)
            cpp_sigma = np.sqrt(1.0 / (36.0 * (1.0 / df.mu) ** 2))  # inverse-depth sigma from depth_real = 1/mu
            assert np.allclose(np.sqrt(df.sigma2), cpp_sigma)
            near = 1.5 * df.mu > cpp_z_range  # dsnvo's floor binds (seeds nearer than d_min / 3)
            assert np.allclose(df.z_range[~near], cpp_z_range) and np.allclose(df.z_range[near], 1.5 * df.mu[near])
            assert near.mean() < 0.2, near.mean()
            assert np.all(df.conv_div == 50.0) and np.all(df.conv_rel == 0.0)
        else:
            assert np.all(df.conv_div == 200.0)
        n0, conv_pts = len(df), []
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


def test_converged_seed_depths_match_ground_truth_from_a_biased_start(street):
    """Seeds started 8 % too far or 7 % too near (alternately) on a synthetic street keyframe, updated
    by the next frames with the true poses: the seeds that converge sit within 5 % of the true depth
    at their pixel (the median), closer than they started (CNN-SVO's rule, sigma < z_range / 50,
    lets a seed converge with an inverse-depth sigma of a few per cent at this range, so not all
    the way)."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid
    from dsnvo.frontend.two_view import sample_depth

    df, kf, uv, d = _street_seeds(street, FrontendOptions(grid_size=20))
    start = d * np.where(np.arange(len(d)) % 2 == 0, 1.08, 0.93)
    df.add_seeds(0, 0, uv, start, None, 10.0, 4.0, "cnn")
    got_uv, got_z = [], []
    for i in (2, 4, 6, 8):
        out = df.update(build_pyramid(street.images[i], 5), street.poses[i], {0: kf})
        got_uv.append(out.uv)
        got_z.append(out.p_ref[:, 2])
    uv_c, z_c = np.concatenate(got_uv), np.concatenate(got_z)
    assert len(z_c) > 0.3 * len(d), (len(z_c), len(d))
    truth, _ = sample_depth(DepthMap(street.depths[0]), uv_c, 0)
    rel = np.abs(z_c / truth - 1)
    closer = rel < 0.07  # both starts were at least 7 % off
    print(f"{len(z_c)} of {len(d)} seeds converged: |z/true - 1| median {np.median(rel):.4f}, 80th pct "
          f"{np.percentile(rel, 80):.4f}, closer than the start {closer.mean():.2f}")
    assert np.median(rel) < 0.05 and closer.mean() > 0.75  # measured 0.029 and 0.80


def test_seed_budget_goes_to_seeds_in_view(street):
    """Over ``seed_max_per_frame``, the least-updated seeds are updated first; seeds that left the
    view are never searched, so they stayed least-updated and took the whole budget (a turn on
    the long synthetic drive: 400 selected, 2-11 updated). With ``seed_budget_in_view`` the budget
    goes to the seeds whose mean depth projects into the frame."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.depth_filter import DepthFilter
    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.two_view import sample_depth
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


# --- the options of `--preset cnn-svo`, each against what CNN-SVO's C++ does --------------------

def _cnnsvo_inlier_weight(mu, sigma2, a, b, x, tau2):
    """C1 of CNN-SVO's ``DepthFilter::updateSeed`` (rpg_svo/svo/src/depth_filter.cpp), written
    from the C++: the Gaussian evidence against ``b / (a + b)`` times a depth in metres drawn
    uniformly between ``1 / (mu + sigma)`` and ``1 / max(mu - sigma, 1 / 150)``, here the draw's
    expected value."""
    s = np.sqrt(sigma2)
    ns = np.sqrt(sigma2 + tau2)
    c1 = a / (a + b) * np.exp(-0.5 * ((x - mu) / ns) ** 2) / (ns * np.sqrt(2 * np.pi))
    c2 = b / (a + b) * 0.5 * (1.0 / (mu + s) + 1.0 / max(mu - s, 1.0 / 150.0))
    return c1 / (c1 + c2)


def test_outlier_model_cnnsvo_is_the_cpp_expected_draw():
    """A seed at 10 m (sigma = mu / 6, CNN-SVO's start), d_min 4 m, a measurement of sigma 0.002
    at mu, mu + 1 sigma, mu + 2 sigma: the update's inlier weight C1 (recovered from the new mean,
    mu' = C1 m + (1 - C1) mu) is the C++'s, 0.70 / 0.59 / 0.24, and SVO's uniform term keeps more
    (0.86 / 0.78 / 0.45)."""
    from dsnvo.frontend.depth_filter import update_seeds

    mu, a, b, z_range, tau2 = 0.1, 10.0, 10.0, 1 / 4.0, 0.002 ** 2
    sigma2 = (mu / 6) ** 2
    weights = {}
    for model in ("uniform", "cnnsvo"):
        w = []
        for k in (1, 2):
            x = mu + k * np.sqrt(sigma2)
            one = lambda v: np.array([v], float)  # noqa: E731
            mu_new, s2_new, a_new, b_new = update_seeds(one(mu), one(sigma2), one(a), one(b), one(z_range), one(x),
                                                        one(tau2), model)
            s2 = 1 / (1 / sigma2 + 1 / tau2)
            m = s2 * (mu / sigma2 + x / tau2)
            w.append((mu_new[0] - mu) / (m - mu))
        weights[model] = w
    ref = [_cnnsvo_inlier_weight(mu, sigma2, a, b, mu + k * np.sqrt(sigma2), tau2) for k in (0, 1, 2)]
    assert np.allclose(ref, [0.70, 0.59, 0.24], atol=0.01)
    assert np.allclose(weights["cnnsvo"], ref[1:], atol=1e-6)
    assert weights["uniform"][0] > ref[1] + 0.1 and weights["uniform"][1] > ref[2] + 0.1


def test_search_over_one_sigma_misses_a_seed_two_sigma_finds(street):
    """CNN-SVO searches the epipolar segment of mu +- 1 sigma (findEpipolarMatchDirect between
    1 / (mu + sigma) and 1 / (mu - sigma)); dsnvo's default 2 sigma. Seeds started 25 % too far
    (the truth at mu + 1.5 sigma with sigma = mu / 6) are found within 2 sigma and pulled to the
    truth; within 1 sigma fewer match, and those that do stay off it (the match is not there)."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.depth_filter import DepthFilter
    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.two_view import sample_depth
    from dsnvo.frontend.map import Keyframe
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid

    cam = street.camera
    pyr0 = build_pyramid(street.images[0], 5)
    found = {}
    for sig in (1.0, 2.0):
        o = FrontendOptions(grid_size=20, seed_search_sigmas=sig, seed_match_ratio=1.0)
        uv, _ = detect_corners(pyr0, o)
        d, _ = sample_depth(DepthMap(street.depths[0]), uv, 0)
        ok = np.isfinite(d) & (d > 2) & (d < 40)
        uv, d = uv[ok], d[ok]
        df = DepthFilter(cam, o)
        df.add_seeds(0, 0, uv, 1.25 * d, None, 10.0, 2.0, "cnn")
        n0 = len(df)
        rng = np.linalg.norm(cam.backproject(uv, d), axis=1)  # seeds hold inverse range along the ray
        truth = {tuple(p): 1.0 / r for p, r in zip(np.round(df.uv, 3), rng)}
        out = df.update(build_pyramid(street.images[3], 5), street.poses[3],
                        {0: Keyframe(0, street.poses[0], pyr0, set(), 10.0, 2.0)})
        upd = df.n_upd > 0  # updated and still seeds, and the converged ones
        mu = np.concatenate([df.mu[upd], 1.0 / np.linalg.norm(out.p_ref, axis=1)])
        px = np.concatenate([df.uv[upd], out.uv])
        true_mu = np.array([truth[tuple(p)] for p in np.round(px, 3)])
        err = np.abs(mu - true_mu) / true_mu
        found[sig] = (df.stats["updated"] / n0, float(np.median(err)))
    assert found[2.0][0] > 1.3 * found[1.0][0], found
    assert found[2.0][1] < 0.06 < found[1.0][1], found  # started 20 % off in inverse depth


def test_seed_lifetime_and_backward_filtering_of_all_seeds(street):
    """CNN-SVO drops a seed once its keyframe is more than 3 keyframes old (DepthFilter
    ``max_n_kfs``), and after each keyframe the previous keyframes (``core_n_kfs_df``) update every
    seed (``backward_seeds = all``), where dsnvo's default updates only the new keyframe's."""
    from dsnvo.frontend.depth_filter import DepthFilter
    from dsnvo.frontend.map import Keyframe, Map
    from dsnvo.frontend.mapping import Mapper
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid

    o = FrontendOptions(seed_max_kf_age=3)
    df = DepthFilter(street.camera, o)
    for k in range(5):
        df.add_seeds(k, k, np.array([[100.0 + k, 50.0]]), np.array([10.0]), None, 10.0, 4.0, "cnn")
    df.remove_old(4)
    assert sorted(df.kf_id.tolist()) == [1, 2, 3, 4]

    calls = {}
    for mode in ("new", "all"):
        class Spy(DepthFilter):
            def update(self, pyr, T_w_c, keyframes, only_kf=None, skip_kf=None, rel=None):
                calls.setdefault(mode, []).append((only_kf, skip_kf))
                return super().update(pyr, T_w_c, keyframes, only_kf=only_kf, skip_kf=skip_kf, rel=rel)

        opts = FrontendOptions(grid_size=20, n_backward_keyframes=2, backward_seeds=mode)
        mapper = Mapper(street.camera, opts)
        mapper.df = Spy(street.camera, opts)
        map_ = Map(window=10)
        for i in (0, 2, 4):
            pyr = build_pyramid(street.images[i], 5)
            from dsnvo.core.types import DepthMap

            mapper.add_keyframe(map_, i, street.poses[i], pyr, DepthMap(street.depths[i]), np.zeros(0, np.int64),
                                np.zeros((0, 2)), np.zeros(0, np.int64))
        assert isinstance(map_.last_keyframe, Keyframe)
    # the third keyframe: one forward update, then the two previous keyframes backwards
    last_new, last_all = calls["new"][-3:], calls["all"][-3:]
    new_kf = max(k for k, _ in last_new[1:])
    assert [c[0] for c in last_new[1:]] == [new_kf, new_kf] and all(c[1] is None for c in last_new[1:])
    assert all(c[0] is None for c in last_all[1:]) and len({c[1] for c in last_all[1:]}) == 2


def test_keyframe_and_failure_rules_of_the_preset(street):
    """CNN-SVO takes a keyframe when at most ``min_num_features_kf`` (100) features are tracked,
    also right next to the last keyframe, and treats fewer than ``quality_min_fts`` (50) inliers
    as a failure (INSUFFICIENT: relocalise); the preset's ``kf_min_tracked = 101`` and
    ``quality_min_tracked = 50`` are those rules, dsnvo's defaults (< 50, < 20) are not."""
    from dsnvo.frontend.map import Keyframe, Map
    from dsnvo.frontend.mapping import Mapper
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.pipeline import build_config

    cnn = build_config(preset="cnn-svo").frontend
    assert cnn.kf_min_tracked == 101 and cnn.quality_min_tracked == cnn.quality_min_good == 50
    for opts, want in ((cnn, True), (FrontendOptions(), False)):
        mapper = Mapper(street.camera, opts)
        map_ = Map(window=10)
        map_.add_keyframe(Keyframe(0, street.poses[0], None, set(), 10.0, 4.0))
        T_near = street.poses[0].copy()
        T_near[2, 3] += 0.01  # 1 cm from the keyframe: the distance rule does not fire
        assert mapper.need_keyframe(map_, 1, T_near, np.zeros(0, np.int64), 100) is want


def test_reference_patch_from_the_feature_level():
    """SVO samples a reference patch from the pyramid level of the point's feature
    (``warpAffine`` on ``img_pyr_[ref_ftr.level]``) and searches it where the current image shows
    it at that size: with no magnification, a level-1 feature is searched at level 1, its patch is
    level 1 of the reference pyramid around the feature (not level 0 with a stride), and the
    alignment still lands on the true pixel."""
    from .test_components import _plane_pair

    from dsnvo.frontend.kernels.image import bil
    from dsnvo.frontend.kernels.patches import reference_patch
    from dsnvo.frontend.matcher import align_features

    cam, pyr_r, pyr_c, T, uv, truth = _plane_pair()
    pts = cam.backproject(uv, np.full(len(uv), 9.7))
    T_off = T.copy()
    T_off[0, 3] += 1.0 * 9.7 / cam.fx  # the prediction 1 px off
    n = len(uv)
    for level in (0, 1):
        out, lev, ok = align_features(pyr_c, cam, T_off, [pyr_r], [np.eye(4)], np.zeros(n, np.int64), uv, pts,
                                      8, 30, 2, 4.0, ref_level=np.full(n, level))
        assert ok.all() and (lev == level).all()
        assert np.abs(out - truth).max() < 0.15 * 2**level
    # the patch itself: level 1 of the reference around the feature's level-1 pixel, unit steps
    pb = np.empty((10, 10), np.float32)
    u, v = uv[1]
    L, ok = reference_patch(tuple(pyr_r), u, v, 1, 1.0, 0.0, 0.0, 1.0, 2, pb)
    x1, y1 = (u + 0.5) / 2 - 0.5, (v + 0.5) / 2 - 0.5
    want = np.array([[bil(pyr_r[1], x1 + dx, y1 + dy) for dx in np.arange(10) - 4.5] for dy in np.arange(10) - 4.5])
    assert ok and L == 1 and np.allclose(pb, want, atol=1e-4)
    L0, _ = reference_patch(tuple(pyr_r), u, v, 0, 1.0, 0.0, 0.0, 1.0, 2, pb)
    assert L0 == 0  # a level-0 feature, same magnification: level 0
    # a level-1 feature seen twice as large (a det-4 warp) is searched one level higher still
    L2, _ = reference_patch(tuple(pyr_r), u, v, 1, 2.0, 0.0, 0.0, 2.0, 2, pb)
    assert L2 == 2
    from dsnvo.pipeline import build_config

    assert build_config(preset="cnn-svo").frontend.ref_patch_level == "feature"
    assert build_config().frontend.ref_patch_level == "zero"


def test_corner_levels_reach_the_seeds_and_their_points(street):
    """Shi-Tomasi corners carry the pyramid level they were found at; with ``ref_patch_level =
    feature`` the seeds keep it and a converged seed's observation in its keyframe is at that
    level (with ``zero`` the keyframe's corners all get level 0, the patches' level)."""
    from dsnvo.frontend.map import Keyframe, Map
    from dsnvo.frontend.mapping import Mapper
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.pyramid import build_pyramid

    cam, img = street.camera, street.images[0]
    pyr = build_pyramid(img, 4)
    o = FrontendOptions(corner_score="shi_tomasi", corner_n_levels=3, ref_patch_level="feature")
    mapper = Mapper(cam, o)
    uv, lev = mapper.new_corners(pyr, None)
    assert len(uv) > 20 and set(np.unique(lev)) <= {0, 1, 2} and (lev > 0).any()
    for L in (1, 2):  # a level-L corner sits on that level's grid
        assert np.allclose(uv[lev == L] % 2**L, 0.0)
    zero = Mapper(cam, FrontendOptions(corner_score="shi_tomasi", corner_n_levels=3))
    assert (zero.new_corners(pyr, None)[1] == 0).all()
    map_ = Map(window=10)
    kf = Keyframe(0, np.eye(4), pyr)
    map_.add_keyframe(kf)
    df = mapper.df
    df.add_seeds(kf.id, kf.seq, uv, np.full(len(uv), 8.0), np.full(len(uv), 1.0), 8.0, 4.0, "provider", level=lev)
    df._keep(np.arange(len(uv)) % 2 == 0)
    assert np.array_equal(df.level, lev[::2])
    df.sigma2[:] = 1e-12  # every seed converged: no keyframe to update them from, they are popped
    df.n_upd[:] = 1
    conv = df.update(pyr, np.eye(4), {})
    assert np.array_equal(conv.level, lev[::2])
    mapper.absorb(map_, conv)
    got = sorted((tuple(p.obs[kf.id][0]), p.obs[kf.id][1]) for p in map_.points.values())
    assert got == sorted((tuple(u), int(L)) for u, L in zip(uv[::2], lev[::2]))
