"""Whole front end on a 200-frame synthetic street (ground-truth poses and depth) and on real KITTI clips."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from dsnvo.core.bundle import BAResult
from dsnvo.core.errors import DataError
from dsnvo.core.types import DepthMap, Frame, Trajectory, TrackStatus
from dsnvo.eval.metrics import ate
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO

from .conftest import shared_data

# 640x192 test frames: a finer grid than the 30 px default gives SVO's feature density.
TEST_OPTIONS = dict(grid_size=20)


def run(street, with_depth: bool, n: int | None = None, **kw):
    vo = SemiDirectVO(street.camera, FrontendOptions(**{**TEST_OPTIONS, **kw}))
    n = len(street.images) if n is None else n
    results = []
    for i in range(n):
        depth = DepthMap(street.depths[i]) if with_depth else None
        results.append(vo.process(Frame(i, float(street.timestamps[i]), street.images[i]), depth))
    return vo, results


def trajectory(results) -> Trajectory:
    return Trajectory(
        np.array([r.timestamp for r in results]),
        np.stack([r.T_w_c for r in results]),
        np.array([r.is_keyframe for r in results]),
        np.array([int(r.status) for r in results]),
    )


@pytest.fixture(scope="module")
def gt_run(street):
    return run(street, True)


def test_gt_depth_tracks_every_frame_metric(street, gt_run):
    vo, results = gt_run
    statuses = [r.status for r in results]
    assert all(s.tracked for s in statuses), {s.name: statuses.count(s) for s in set(statuses)}
    est = trajectory(results)
    gt = Trajectory(street.timestamps, street.poses)
    err = ate(gt, est, align="se3")
    length = gt.path_length()
    print(f"gt depth: ATE(SE3) {err['rmse']:.3f} m = {100 * err['rmse'] / length:.2f} % of {length:.1f} m, "
          f"{int(est.keyframe.sum())} keyframes, {len(vo.map_points())} points")
    assert err["rmse"] <= 1.3 * 0.269  # measured 0.269 m (0.14 % of 199.3 m) at 629388d; bound +30 %
    # metric scale from the depth: Sim(3) alignment finds a scale near 1
    assert abs(ate(gt, est, align="sim3")["scale"] - 1.0) < 0.02
    # outputs for the back end and the pipeline
    kfs = vo.keyframe_poses()
    assert len(kfs) == int(est.keyframe.sum()) and 0 in kfs
    pts = vo.map_points()
    assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) > 500
    for r in results[1:]:
        assert r.timings and all(v >= 0 for v in r.timings.values())


def _assert_tracked_after_startup(statuses, max_startup=15):
    """Every frame tracked, except a short run of INITIALIZING frames right after frame 0."""
    n_init = sum(s == TrackStatus.INITIALIZING for s in statuses)
    assert n_init <= max_startup
    assert all(s == TrackStatus.INITIALIZING for s in statuses[1 : 1 + n_init])
    assert all(s.tracked for s in [statuses[0]] + statuses[1 + n_init :]), {s.name: statuses.count(s) for s in set(statuses)}
    return np.array([s.tracked for s in statuses])


def test_none_tracks_every_frame_up_to_scale(street):
    vo, results = run(street, False)
    statuses = [r.status for r in results]
    ok = _assert_tracked_after_startup(statuses)
    est = trajectory(results).subset(ok)
    gt = Trajectory(street.timestamps, street.poses).subset(ok)
    err = ate(gt, est, align="sim3")
    length = gt.path_length()
    print(f"none: ATE(Sim3) {err['rmse']:.3f} m = {100 * err['rmse'] / length:.2f} % of {length:.1f} m, "
          f"scale {err['scale']:.3f}, {int(est.keyframe.sum())} keyframes")
    assert err["rmse"] <= 1.3 * 0.414  # measured 0.414 m (0.21 % of 199.3 m) at 629388d; bound +30 %


def test_deterministic(street, gt_run):
    _, first = gt_run
    _, second = run(street, True, n=60)
    a = np.stack([r.T_w_c for r in first[:60]])
    b = np.stack([r.T_w_c for r in second])
    assert np.array_equal(a, b)
    assert [r.status for r in first[:60]] == [r.status for r in second]


def test_dropped_frames_and_bad_input(street):
    vo, results = run(street, True, n=5)
    d = vo.process_dropped(5, 0.5)
    assert d.status == TrackStatus.DROPPED and d.n_tracked == 0
    rel_prev = np.linalg.inv(results[-2].T_w_c) @ results[-1].T_w_c
    assert np.allclose(np.linalg.inv(results[-1].T_w_c) @ d.T_w_c, rel_prev, atol=1e-9)
    # tracking resumes after the dropped frame
    r = vo.process(Frame(6, 0.6, street.images[6]), DepthMap(street.depths[6]))
    assert r.status.tracked
    assert np.linalg.norm(r.T_w_c[:3, 3] - street.poses[6][:3, 3]) < 0.1
    with pytest.raises(DataError):
        vo.process(Frame(7, 0.7, street.images[7][:100]), None)
    # the state pickles (pipeline snapshots)
    vo2 = pickle.loads(pickle.dumps(vo))
    r2 = vo2.process(Frame(7, 0.7, street.images[7]), DepthMap(street.depths[7]))
    r1 = vo.process(Frame(7, 0.7, street.images[7]), DepthMap(street.depths[7]))
    assert np.array_equal(r1.T_w_c, r2.T_w_c)


def test_ba_problem_roundtrip(street):
    vo, results = run(street, True, n=40)
    prob = vo.ba_problem(window=6, depth_priors=True)
    assert prob is not None
    # the 6 newest keyframes are free; older keyframes that see their points come in as fixed
    # cameras (oldest first); points are never fixed (CNN-SVO localBA)
    n_fixed = int(prob.kf_fixed.sum())
    assert prob.num_keyframes == 6 + n_fixed and prob.kf_fixed[:n_fixed].all() and not prob.kf_fixed[n_fixed:].any()
    assert np.all(np.diff(prob.kf_ids) > 0)
    assert not prob.point_fixed.any()
    assert prob.num_points > 50 and prob.num_observations >= 2 * prob.num_points
    assert len(prob.prior_point) > 0 and np.all(prob.prior_sigma > 0)
    # observations reproject close to their pixels (the map is consistent)
    cam = prob.camera
    T_c_w = np.linalg.inv(prob.kf_poses[prob.obs_kf])
    pc = np.einsum("nij,nj->ni", T_c_w[:, :3, :3], prob.points[prob.obs_point]) + T_c_w[:, :3, 3]
    err = np.linalg.norm(cam.project(pc) - prob.obs_uv, axis=1)
    assert np.median(err) < 1.5
    # priors: predicted depth matches the point's depth in its keyframe
    pk = np.linalg.inv(prob.kf_poses[prob.prior_kf])
    z = np.einsum("nj,nj->n", pk[:, 2, :3], prob.points[prob.prior_point]) + pk[:, 2, 3]
    assert np.median(np.abs(z / prob.prior_depth - 1)) < 0.05
    # apply a result that moves the free keyframes by a known offset: the current pose follows
    shift = np.eye(4)
    shift[:3, 3] = [0.1, 0.0, 0.0]
    new_poses = prob.kf_poses.copy()
    new_poses[~prob.kf_fixed] = shift @ new_poses[~prob.kf_fixed]
    inl = np.ones(prob.num_observations, bool)
    inl[0] = False
    valid = np.ones(prob.num_points, bool)
    res = BAResult(new_poses, prob.points.copy(), inl, valid, 1.0, 0.5)
    T_last = vo.T_w_last.copy()
    vo.apply_ba(prob, res)
    assert np.allclose(vo.T_w_last, shift @ T_last)
    last_kf = vo.map.last_keyframe
    assert np.allclose(last_kf.T_w_c, new_poses[list(prob.kf_ids).index(last_kf.id)])
    pid, kid = int(prob.point_ids[prob.obs_point[0]]), int(prob.kf_ids[prob.obs_kf[0]])
    p = vo.map.points.get(pid)
    assert p is None or kid not in p.obs
    r = vo.process(Frame(40, 4.0, street.images[40]), DepthMap(street.depths[40]))
    assert r.status.tracked


# ----------------------------------------------------------------------------- real KITTI clips
KITTI = shared_data() / "kitti"


def _kitti(seq):
    if not (KITTI / "sequences" / seq).is_dir():
        pytest.skip(f"KITTI clip {seq} not found under {KITTI} (set DSNVO_SHARED_DATA)")
    from dsnvo.data.kitti import KittiOdometry

    return KittiOdometry(KITTI, seq)


def _run_kitti(ds, provider, n=None, depths=None, **kw):
    """``depths``: precomputed depth maps, one per frame, instead of ``provider``."""
    vo = SemiDirectVO(ds.camera, FrontendOptions(**kw))
    results = []
    for k, fr in enumerate(ds.iter_frames()):
        if n is not None and k >= n:
            break
        if depths is not None:
            depth = depths[k]
        else:
            depth = provider.predict(fr, ds.camera) if provider is not None else None
        results.append(vo.process(fr, depth))
    return vo, results


@pytest.fixture(scope="module")
def kitti06_stereo():
    """KITTI 06 and its SGBM depth maps, computed once for both seed rules (10 s of CPU each time)."""
    ds = _kitti("06")
    from dsnvo.depth.providers import make_provider

    p = make_provider("stereo", camera=ds.camera)
    return ds, [p.predict(fr, ds.camera) for fr in ds.iter_frames()]


# Measured on the 51-frame, 59.9 m clip, front end alone (the corner matches' sigma with its
# relative term, sigma_rel 0.02; with 0 the provider rule gives 0.162 m / 0.0188 m / 0.991):
#   rule      ATE SE3   ATE Sim3   Sim3 scale
#   cnn       0.215 m   0.023 m    0.988
#   provider  0.190 m   0.0175 m   0.989
# Bounds: each measured error + 30 % (scale: its measured distance from 1 + 30 %).
KITTI06_STEREO_BOUNDS = {  # rule: (SE3 rmse m, Sim3 rmse m, |scale - 1|)
    "cnn": (1.3 * 0.215, 1.3 * 0.023, 1.3 * 0.012),
    "provider": (1.3 * 0.190, 1.3 * 0.0175, 1.3 * 0.011),
}


@pytest.mark.parametrize("rule", ["cnn", "provider"])
def test_kitti06_stereo_depth(kitti06_stereo, rule):
    """Stereo SGBM depth; seeds with the CNN-SVO rule or the provider's own (disparity-propagated) sigma."""
    ds, depths = kitti06_stereo
    vo, results = _run_kitti(ds, None, depths=depths, seed_rule=rule)
    statuses = [r.status for r in results]
    assert all(s.tracked for s in statuses), {s.name: statuses.count(s) for s in set(statuses)}
    gt = ds.gt_trajectory()
    est = trajectory(results)
    e3, s3 = ate(gt, est, align="se3"), ate(gt, est, align="sim3")
    length = gt.path_length()
    print(f"KITTI 06 stereo ({rule}): ATE SE3 {e3['rmse']:.3f} m ({100 * e3['rmse'] / length:.2f} %), Sim3 {s3['rmse']:.3f} m, "
          f"scale {s3['scale']:.3f}, {int(est.keyframe.sum())} keyframes over {length:.1f} m")
    se3_max, sim3_max, scale_max = KITTI06_STEREO_BOUNDS[rule]
    assert e3["rmse"] <= se3_max, (e3["rmse"], se3_max)
    assert s3["rmse"] <= sim3_max, (s3["rmse"], sim3_max)
    assert abs(s3["scale"] - 1.0) <= scale_max, (s3["scale"], scale_max)


def test_kitti07_monocular_none():
    """Measured at 629388d: 157/160 frames tracked (3 INITIALIZING at the start, no loss later),
    ATE Sim3 0.599 m over 90.6 m. Bounds: 2x the startup frames, the error + 30 %."""
    ds = _kitti("07")
    vo, results = _run_kitti(ds, None)
    statuses = [r.status for r in results]
    n_tracked = sum(s.tracked for s in statuses)
    ok = _assert_tracked_after_startup(statuses, max_startup=2 * 3)
    gt = ds.gt_trajectory().subset(np.arange(len(results))).subset(ok)
    est = trajectory(results).subset(ok)
    s3 = ate(gt, est, align="sim3")
    length = gt.path_length()
    print(f"KITTI 07 none: ATE Sim3 {s3['rmse']:.3f} m ({100 * s3['rmse'] / length:.2f} %), "
          f"{n_tracked}/{len(results)} tracked, {int(est.keyframe.sum())} keyframes over {length:.1f} m")
    assert s3["rmse"] <= 1.3 * 0.599, s3["rmse"]  # measured 0.599 m at 629388d; bound +30 %


def test_black_frame_and_exposure_change(street):
    """A black frame (sensor drop-out) is LOST without losing the map; a 30 % exposure drop later is tracked."""
    vo = SemiDirectVO(street.camera, FrontendOptions(**TEST_OPTIONS))
    results = []
    for i in range(80):
        img = street.images[i]
        if i == 40:
            img = np.zeros_like(img)
        elif i >= 60:
            img = np.clip(img.astype(np.float32) * 0.7, 0, 255).astype(np.uint8)
        results.append(vo.process(Frame(i, float(street.timestamps[i]), img), DepthMap(street.depths[i])))
    statuses = [r.status for r in results]
    assert statuses[40] == TrackStatus.LOST
    assert vo.n_maps == 1  # the map survived the black frame
    others = [s for i, s in enumerate(statuses) if i != 40]
    assert all(s.tracked for s in others), {s.name: others.count(s) for s in set(others)}
    est = np.stack([r.T_w_c[:3, 3] for r in results])
    err = np.linalg.norm(est - street.poses[:80, :3, 3], axis=1)
    assert err.max() < 0.01 * Trajectory(street.timestamps[:80], street.poses[:80]).path_length() + 0.2


def test_depth_prior_seeds_converge_more(street):
    """CNN-SVO's point: seeds started from the predicted depth converge far more often than SVO's
    default seeds on the same frames (both maps start metric from the same depth)."""
    counts, good = {}, {}
    for rule in ("cnn", "none"):
        vo, results = run(street, True, n=80, seed_rule=rule, weak_depth_points=False)
        counts[rule] = vo.df.stats["converged"]
        good[rule] = sum(r.status == TrackStatus.GOOD for r in results)
    print(f"80 frames: converged seeds cnn {counts['cnn']} / none {counts['none']}, "
          f"GOOD frames cnn {good['cnn']} / none {good['none']}")
    assert counts["cnn"] > 3 * max(counts["none"], 1)
    assert good["cnn"] >= good["none"]


def test_keyframe_prior_count_of_the_map_or_of_the_window(street):
    """"keyframe" priors: each sigma is inflated by sqrt(N), N a keyframe's priors among the whole
    map's points ("map") or among the points of the window solved ("window")."""
    from dsnvo.frontend.ba_export import BAExportOptions, map_problem

    vo, _ = run(street, True, n=40)

    def problem(mode, count="map"):
        return map_problem(vo.map, vo.camera, BAExportOptions(ba_prior_mode=mode, ba_prior_count=count), window=3)

    raw, whole, win = problem("point"), problem("keyframe", "map"), problem("keyframe", "window")  # point: no inflation
    assert np.array_equal(win.prior_point, raw.prior_point) and len(raw.prior_point) > 20
    n_win = np.bincount(win.prior_kf, minlength=win.num_keyframes)[win.prior_kf]
    assert np.allclose(win.prior_sigma, raw.prior_sigma * np.sqrt(n_win))
    n_map = (whole.prior_sigma / raw.prior_sigma) ** 2
    assert np.all(n_map >= n_win - 1e-9) and np.any(n_map > n_win + 0.5)  # the map counts points outside the window


def test_view_priors_measure_each_point_again_in_later_keyframes(street):
    """``ba_prior_views = "all"``: a tracked point gets the provider's depth at its pixel in every
    later keyframe that observes it, and the BA problem carries them beside the first keyframe's
    prior; with ground-truth depth each one is the point's true z-depth in that keyframe."""
    from dsnvo.frontend.ba_export import BAExportOptions, map_problem

    vo, _ = run(street, True, n=40, ba_prior_views="all")
    views = [(p, k, pr) for p in vo.map.points.values() for k, pr in p.view_priors.items()]
    assert len(views) > 50
    assert all(k in p.obs and k != p.prior.kf_id for p, k, pr in views if p.prior is not None)
    rel = []
    for p, k, pr in views:
        uv = p.obs[k][0]
        true = street.depths[k][int(round(uv[1])), int(round(uv[0]))]
        rel.append(abs(pr.depth - true) / true)
    assert np.median(rel) < 0.02, np.median(rel)
    prob = map_problem(vo.map, vo.camera, BAExportOptions(ba_prior_mode="point"), window=4)
    per_point = np.bincount(prob.prior_point, minlength=prob.num_points)
    assert per_point.max() >= 3 and len(prob.prior_point) > 1.5 * np.count_nonzero(per_point)
    # a point's priors name distinct keyframes, each one of its observations
    pairs = set(zip(prob.prior_point.tolist(), prob.prior_kf.tolist()))
    assert len(pairs) == len(prob.prior_point)
    assert pairs <= set(zip(prob.obs_point.tolist(), prob.obs_kf.tolist()))
    vo_first, _ = run(street, True, n=40)
    assert not any(p.view_priors for p in vo_first.map.points.values())
    prob1 = map_problem(vo_first.map, vo_first.camera, BAExportOptions(ba_prior_mode="point"), window=4)
    assert np.bincount(prob1.prior_point).max() == 1


def test_view_prior_without_a_provider_sigma_takes_the_range_rule(street):
    """``add_view_priors``: a pixel where the provider gives depth but no sigma still gets a prior,
    with the range rule's sigma (as the first view's prior would), not none."""
    from dsnvo.frontend.depth_filter import prior_sigma_from_range
    from dsnvo.frontend.map import Keyframe, Map
    from dsnvo.frontend.mapping import Mapper

    o = FrontendOptions(**{**TEST_OPTIONS, "ba_prior_views": "all"})
    mapper, map_ = Mapper(street.camera, o), Map(window=10)
    kf = Keyframe(3, np.eye(4), None)
    map_.add_keyframe(kf)
    uv = np.array([[100.0, 60.0], [300.0, 90.0]])
    pids = []
    for u in uv:
        p = map_.new_point(np.array([0.0, 0.0, 10.0]))
        map_.add_observation(p.id, kf.id, u)
        pids.append(p.id)
    h, w = street.images[0].shape[:2]
    depth, sigma = np.full((h, w), 10.0, np.float32), np.full((h, w), 0.5, np.float32)
    sigma[85:96, 295:306] = np.nan  # no sigma around the second point
    mapper.add_view_priors(map_, kf, DepthMap(depth, sigma), np.array(pids), uv)
    got = [map_.points[p].view_priors[kf.id] for p in pids]
    assert [g.depth for g in got] == pytest.approx([10.0, 10.0])
    assert got[0].sigma == pytest.approx(0.5)
    assert got[1].sigma == pytest.approx(float(prior_sigma_from_range(np.array([10.0]), o)[0]))


def test_ba_retired_keyframes_fixed_points_free(street):
    """Keyframes that left the active window enter BA as fixed cameras: their poses come back
    bit-identical while the points they observe (with the window's keyframes) move."""
    from dsnvo.backend.ba import optimize

    vo, _ = run(street, True, n=70, kf_window=4)
    assert len(vo.map.retired_kfs) > 0
    prob = vo.ba_problem(window=4, depth_priors=True)
    retired = np.isin(prob.kf_ids, list(vo.map.retired_kfs))
    assert retired.any() and prob.kf_fixed[retired].all()
    assert not prob.point_fixed.any()
    seen_by_retired = np.unique(prob.obs_point[retired[prob.obs_kf]])
    assert len(seen_by_retired) > 10
    before = {k: T.copy() for k, T in vo.map.retired_kfs.items()}
    res = optimize(prob)
    assert np.array_equal(res.kf_poses[retired], prob.kf_poses[retired])
    moved = np.linalg.norm(res.points[seen_by_retired] - prob.points[seen_by_retired], axis=1)
    assert np.median(moved) > 1e-6 and np.all(np.isfinite(moved))
    vo.apply_ba(prob, res)
    for k, T in before.items():
        assert np.array_equal(vo.map.retired_kfs[k], T)
    valid = res.point_valid[seen_by_retired]
    for j in seen_by_retired[valid][:20]:
        p = vo.map.points.get(int(prob.point_ids[j]))
        if p is not None:
            assert np.array_equal(p.pos, res.points[j])


def test_rescale_keeps_the_keyframe_trajectory_continuous(street):
    """A scale correction of the active map (``shift``): the active keyframes scale about the centre
    and, but for the keyframe being made, count it in ``kf_rescaled``; the retired keyframes'
    output poses keep their shape and move with the oldest active one, so no step opens where
    the window begins, while BA's fixed copy of them scales with the map. The settled scale
    (``scale``) scales them all, and a refinement of it (``refine``) scales them all and counts
    it in every keyframe; both take the keyframes of the maps before this one (lost or swapped
    for a standby map before the scale settled) along, which a drift's ``shift`` leaves."""
    from dsnvo.frontend.map_scale import rescale_map

    vo, _ = run(street, True, n=70, kf_window=4)
    m = vo.map
    assert len(m.retired_kfs) >= 2
    old_map = {-2: np.eye(4), -1: np.eye(4)}  # the keyframes of an earlier map
    old_map[-1][:3, 3] = [0.5, 0.0, 1.0]
    vo._old_kf_poses = {k: T.copy() for k, T in old_map.items()}
    ret, act = list(m.retired_kfs), list(m.keyframes)
    P = {k: T[:3, 3].copy() for k, T in {**m.retired_kfs, **{k: kf.T_w_c for k, kf in m.keyframes.items()}}.items()}
    C = P[act[-1]]
    rescale_map(vo, 1.1, C.copy(), "shift", current=act[-1])
    for k in act:
        assert m.keyframes[k].T_w_c[:3, 3] == pytest.approx(C + 1.1 * (P[k] - C))
    # the keyframe being made is output after the correction: it does not count it
    assert m.kf_rescaled == {k: pytest.approx(1.1) for k in act[:-1]}
    # the segment from the newest retired keyframe into the window, and every retired one, unchanged
    boundary = m.keyframes[act[0]].T_w_c[:3, 3] - m.retired_kfs[ret[-1]][:3, 3]
    assert boundary == pytest.approx(P[act[0]] - P[ret[-1]])
    for a, b in zip(ret, ret[1:]):
        assert m.retired_kfs[b][:3, 3] - m.retired_kfs[a][:3, 3] == pytest.approx(P[b] - P[a])
    for k in ret:
        assert m.retired_ba[k][:3, 3] == pytest.approx(C + 1.1 * (P[k] - C))
    assert vo.keyframe_scales() == {k: pytest.approx(1.1) for k in act[:-1]}
    assert all(np.array_equal(vo._old_kf_poses[k], T) for k, T in old_map.items())  # a drift: the past stays
    before = {k: T[:3, 3].copy() for k, T in m.retired_kfs.items()}
    rescale_map(vo, 2.0, C.copy(), "scale")
    for k in ret:
        assert m.retired_kfs[k][:3, 3] == pytest.approx(C + 2.0 * (before[k] - C))
    for k, T in old_map.items():
        assert vo.keyframe_poses()[k][:3, 3] == pytest.approx(C + 2.0 * (T[:3, 3] - C))
        assert np.array_equal(vo.keyframe_poses()[k][:3, :3], T[:3, :3])
    assert m.kf_rescaled[act[0]] == pytest.approx(1.1)  # the settled scale is the output's too
    assert not set(vo.keyframe_scales()) & set(old_map)
    # a refinement of the settled scale: the retired keyframes scale too, and count it as well
    before = {k: T[:3, 3].copy() for k, T in m.retired_kfs.items()}
    rescale_map(vo, 0.5, C.copy(), "refine", current=act[-1])
    for k in ret:
        assert m.retired_kfs[k][:3, 3] == pytest.approx(C + 0.5 * (before[k] - C))
        assert m.kf_rescaled[k] == pytest.approx(0.5)
    assert m.kf_rescaled[act[0]] == pytest.approx(0.55) and act[-1] not in m.kf_rescaled
    for k, T in old_map.items():
        assert vo.keyframe_poses()[k][:3, 3] == pytest.approx(C + 0.5 * (C + 2.0 * (T[:3, 3] - C) - C))
        assert vo.keyframe_scales()[k] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="past"):
        rescale_map(vo, 1.0, C, "both")


def test_lazy_depth_gives_identical_trajectory(street):
    """``process`` with a zero-argument callable for the depth: called only where the depth is
    consumed (keyframes, the initial map), and the trajectory is bit-identical to eager depth."""
    n = 40
    _, eager = run(street, True, n=n)
    vo = SemiDirectVO(street.camera, FrontendOptions(**TEST_OPTIONS))
    calls = []
    lazy = []
    for i in range(n):
        def depth(i=i):
            calls.append(i)
            return DepthMap(street.depths[i])
        lazy.append(vo.process(Frame(i, float(street.timestamps[i]), street.images[i]), depth))
    for a, b in zip(eager, lazy):
        assert np.array_equal(a.T_w_c, b.T_w_c) and a.status == b.status and a.is_keyframe == b.is_keyframe
    kf = [r.index for r in lazy if r.is_keyframe]
    assert len(set(calls)) == len(calls)  # at most once per frame
    assert set(kf) <= set(calls) and len(calls) < n // 2, (len(calls), len(kf))


def test_stage_timings_do_not_overlap(street):
    """The stages of a frame are disjoint intervals of ``process``: their sum (what the pipeline's
    fps.total counts) is at most the call's wall time, also at keyframes the monocular standby adds
    (which once timed the same interval as both ``standby`` and ``init``)."""
    import time

    vo = SemiDirectVO(street.camera, FrontendOptions(**TEST_OPTIONS, mono_standby_below=10_000))
    standby_kfs = 0
    for i in range(60):
        t = time.perf_counter()
        r = vo.process(Frame(i, float(street.timestamps[i]), street.images[i]), None)
        wall = time.perf_counter() - t
        assert sum(r.timings.values()) <= wall, (i, r.timings, wall)
        standby_kfs += int(r.is_keyframe and "standby" in r.timings)
    assert standby_kfs >= 1  # the standby ran and added keyframes: the case that was double-counted
