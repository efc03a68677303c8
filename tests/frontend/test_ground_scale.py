"""Scale from the camera height: the road-plane fit and the height filter on synthetic point clouds
with a known camera height (maps scaled by 0.6 and 1.5, clutter above the road, no road at all),
and the front end on the synthetic street with a depth deliberately scaled by 0.6."""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.errors import ConfigError
from dsnvo.core.types import DepthMap, Frame, Trajectory
from dsnvo.eval.metrics import ate
from dsnvo.frontend.ground_scale import HeightScale, ScaleOptions, fit_road_plane, road_region
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO

H = 1.65


def street_points(rng, *, height=H, pitch_deg=2.0, n_road=60, n_cars=40, n_wall=40, noise=0.03):
    """Camera-frame points (x right, y down, z forward): a road ``height`` below the camera (pitched),
    parked-car bodies 0.5-1.2 m above it at the right, a house wall at the left, a few outliers."""
    x = rng.uniform(-3.5, 3.5, n_road)
    z = rng.uniform(4.0, 25.0, n_road)
    road = np.stack([x, np.full(n_road, height), z], 1)
    cars = np.stack([rng.uniform(2.2, 3.8, n_cars), height - rng.uniform(0.5, 1.2, n_cars), rng.uniform(4, 20, n_cars)], 1)
    wall = np.stack([np.full(n_wall, -3.8), rng.uniform(-3, height, n_wall), rng.uniform(4, 25, n_wall)], 1)
    out = np.stack([rng.uniform(-4, 4, 8), rng.uniform(-2, 3, 8), rng.uniform(4, 25, 8)], 1)
    P = np.concatenate([road, cars, wall, out]) + rng.normal(0, noise, (n_road + n_cars + n_wall + 8, 3))
    a = np.radians(pitch_deg)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return P @ R.T


@pytest.mark.parametrize("scale", [0.6, 1.0, 1.5])
def test_plane_fit_recovers_height_in_map_units(scale):
    rng = np.random.default_rng(1)
    P = street_points(rng) * scale
    sel = road_region(P, H * scale)
    fit = fit_road_plane(P[sel], rng=np.random.default_rng(0))
    assert fit is not None
    assert fit.height == pytest.approx(H * scale, rel=0.02)
    assert np.degrees(np.arccos(-fit.normal[1])) == pytest.approx(2.0, abs=1.0)


def test_lowest_plane_beats_a_larger_cluster_above_the_road():
    """More points on the car bodies than on the road: the lowest supported plane is the road
    (``height_pick = lowest``); the largest support (the default, "most") takes the bonnets."""
    rng = np.random.default_rng(2)
    P = street_points(rng, n_road=30, n_cars=0, n_wall=0, noise=0.02)
    bonnets = np.stack([rng.uniform(2.2, 3.8, 45), np.full(45, H - 0.8), rng.uniform(4, 20, 45)], 1)
    P = np.concatenate([P, bonnets + rng.normal(0, 0.02, bonnets.shape)])
    low = fit_road_plane(P, min_inlier_frac=0.2, lowest=True, rng=np.random.default_rng(0))
    most = fit_road_plane(P, min_inlier_frac=0.2, lowest=False, rng=np.random.default_rng(0))
    assert low.height == pytest.approx(H, rel=0.02)
    assert most.height == pytest.approx(H - 0.8, rel=0.05)


def test_no_road_no_measurement():
    rng = np.random.default_rng(3)
    wall = np.stack([np.full(80, -3.0), rng.uniform(-2, 1.6, 80), rng.uniform(4, 25, 80)], 1)  # a vertical wall
    assert fit_road_plane(wall, rng=np.random.default_rng(0)) is None
    assert fit_road_plane(wall[:5]) is None  # too few points
    f = HeightScale(H, ScaleOptions())
    assert f.measure(10, None, 80) == 1.0
    assert f.total == 1.0 and f.rejected == 1 and f.height_unit is None
    assert f.log[0] == {"frame": 10, "height": None, "candidates": 80, "correction": 1.0, "scale": 1.0}


@pytest.mark.parametrize("map_scale", [0.6, 1.5])
def test_filter_recovers_a_scaled_map(map_scale):
    """A map 0.6x / 1.5x too large: the corrections, applied to the map as the front end does,
    bring the measured height to 1.65 m within 2 %."""
    rng = np.random.default_rng(4)
    f = HeightScale(H, ScaleOptions())
    s = map_scale
    for k in range(12):
        P = street_points(rng) * s
        unit = f.height_unit or H  # metres before the first measurement (a metric depth source)
        sel = road_region(P, unit)
        c = f.measure(k, fit_road_plane(P[sel], rng=np.random.default_rng(k)), int(sel.sum()))
        s *= c  # the front end rescales the map by c
    assert s == pytest.approx(1.0, abs=0.02)
    assert f.total == pytest.approx(1.0 / map_scale, rel=0.02)
    assert len(f.summary()["keyframes"]) == 12


class _Fit:
    def __init__(self, h):
        self.height, self.inliers, self.candidates = h, 50, 80


def test_filter_settles_then_gates_and_bounds():
    o = ScaleOptions(height_settle=3, height_max_step=0.05, height_deadband=0.01, height_window=5, height_gate=0.25)
    f = HeightScale(H, o)
    # the map is 2x too small: no correction until three measurements, then their median whole
    assert f.measure(0, _Fit(H / 2.1)) == 1.0 and not f.settled
    assert f.measure(1, _Fit(H / 1.9)) == 1.0
    assert f.measure(2, _Fit(H / 2.0)) == pytest.approx(2.0)
    assert f.settled and f.total == pytest.approx(2.0)
    # a plane at a third of the height (a car's bonnet) is gated out
    assert f.measure(3, _Fit(H / 3.0)) == 1.0
    assert f.rejected == 1 and f.log[-1]["gated"] == pytest.approx(H / 3.0)
    # the map drifts 10 % too large: the corrections follow the median by at most 5 % a keyframe
    s_map, cs = 1.1, []
    for k in range(8):
        cs.append(f.measure(4 + k, _Fit(H * s_map)))
        s_map *= cs[-1]  # the front end rescales the map
    assert all(1 / 1.05 - 1e-12 <= c <= 1.0 for c in cs)
    assert s_map == pytest.approx(1.0, abs=0.01)
    g = HeightScale(H, ScaleOptions(height_settle=1, height_deadband=0.01))
    assert g.measure(0, _Fit(H / 1.005)) == pytest.approx(1.005)  # the settled scale is taken however small
    assert g.measure(1, _Fit(H / 1.005)) == 1.0  # later: inside the deadband, nothing applied
    # not following (a depth prior holds the scale): measured and logged, never corrected after settling
    n = HeightScale(H, ScaleOptions(height_settle=1))
    assert n.measure(0, _Fit(H / 1.5), follow=False) == pytest.approx(1.5)
    assert n.measure(1, _Fit(H / 1.2), follow=False) == 1.0 and n.log[-1]["height"] == pytest.approx(H / 1.2)
    with pytest.raises(ConfigError):
        ScaleOptions(height_max_step=0.02, height_deadband=0.05).validate()  # could never correct
    with pytest.raises(ConfigError):
        ScaleOptions(height_follow="on").validate()  # the values are auto, always, never
    ScaleOptions(height_follow="always").validate()
    with pytest.raises(ConfigError):
        HeightScale(0.0, ScaleOptions())
    with pytest.raises(ConfigError):
        ScaleOptions(height_ahead=(5.0, 2.0)).validate()
    with pytest.raises(ConfigError):
        ScaleOptions(height_pick="highest").validate()


def _run_vo(street, n, depth_scale, camera_height):
    o = FrontendOptions(grid_size=20, camera_height=camera_height)
    vo = SemiDirectVO(street.camera, o)
    res = [vo.process(Frame(i, float(street.timestamps[i]), street.images[i]), DepthMap(street.depths[i] * depth_scale))
           for i in range(n)]
    est = Trajectory(np.array([r.timestamp for r in res]), np.stack([r.T_w_c for r in res]))
    gt = Trajectory(street.timestamps[:n], street.poses[:n])
    return vo, est, gt


def test_vo_with_a_depth_scaled_by_0_6_ends_metric(street):
    """The depth 0.6x the truth: without the camera height the map is 0.6x too small; with it, the
    motion after the first keyframes is metric within 5 % (the frames before the first correction
    keep the depth's scale)."""
    n = 80
    vo_off, est_off, gt = _run_vo(street, n, 0.6, 0.0)
    vo_on, est_on, _ = _run_vo(street, n, 0.6, H)
    assert vo_off.height is None
    later = slice(30, n)
    step = lambda t: np.linalg.norm(np.diff(t.poses[later, :3, 3], axis=0), axis=1).sum()
    ratio_off, ratio_on = step(est_off) / step(gt), step(est_on) / step(gt)
    print(f"path length ratio, frames 30-{n}: off {ratio_off:.3f}, on {ratio_on:.3f}; "
          f"scale {vo_on.height.total:.3f}, {vo_on.height.summary()['accepted']} keyframes measured")
    assert ratio_off == pytest.approx(0.6, abs=0.05)
    assert ratio_on == pytest.approx(1.0, abs=0.05)
    assert vo_on.height.total == pytest.approx(1 / 0.6, rel=0.05)
    assert ate(gt, est_on, align="se3")["rmse"] < ate(gt, est_off, align="se3")["rmse"]


def test_road_prior_depth_is_the_ray_meeting_the_plane_at_the_camera_height():
    """A map whose road lies 1.2 map units under a keyframe (posed off the world origin): each road
    point's prior is where its ray meets the same plane at 1.65 m, i.e. its depth times 1.65 / 1.2,
    with sigma ``height_prior_sigma`` of it, and more for far points with ``height_prior_tilt``."""
    from types import SimpleNamespace

    from dsnvo.frontend.map import Keyframe, Map
    from dsnvo.frontend.map_scale import add_road_priors

    rng = np.random.default_rng(3)
    a = np.radians(4.0)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [2.0, -1.0, 5.0]
    m = Map(10)
    m.add_keyframe(Keyframe(7, T, None))
    Pc = street_points(rng, height=1.2, pitch_deg=0.0, n_cars=0, n_wall=0, noise=0.0)[:60]  # the road, camera frame
    ids = np.array([m.new_point(T[:3, :3] @ p + T[:3, 3]).id for p in Pc])
    vo = SimpleNamespace(map=m, height=SimpleNamespace(H=H), o=SimpleNamespace(height_prior_sigma=0.05,
                                                                                height_prior_tilt=0.0))
    add_road_priors(vo, m.keyframes[7], ids, np.array([0.0, -1.0, 0.0]))
    pids, z, sig = m.road_priors[7]
    assert np.array_equal(pids, ids)
    assert np.allclose(z, Pc[:, 2] * H / 1.2, rtol=1e-9)
    assert np.allclose(sig, 0.05 * z)
    vo.o.height_prior_tilt = 0.01  # the far road is less sure: 1 cm of height per metre ahead
    add_road_priors(vo, m.keyframes[7], ids, np.array([0.0, -1.0, 0.0]))
    _, z2, sig2 = m.road_priors[7]
    assert np.allclose(z2, z) and np.allclose(sig2 / z2, np.sqrt(0.05**2 + (0.01 * z / H) ** 2))


def test_road_priors_put_the_road_points_at_the_camera_height(tmp_path, monkeypatch):
    """``height_prior_sigma`` > 0 without depth: once the scale has settled, every measured keyframe's
    road inliers get BA depth priors on the plane at the camera height. On a synthetic drive (road
    1.65 m under the camera) the priors are the true depths at the points' pixels, they enter the BA
    problem, and a keyframe's priors leave the map with it."""
    from dataclasses import replace

    from dsnvo.data import synthetic
    from dsnvo.data.kitti_depth import read_depth_png
    from dsnvo.pipeline import hooks, run_sequence
    from dsnvo.pipeline.config import build_config

    cfg_s = replace(synthetic.PRESETS["sim00"], path="straight", n_frames=80, width=640, height=192, seed=0)
    name = synthetic.synthesize_sequence(cfg_s, tmp_path / "data").name
    depth_dir = tmp_path / "data" / "sequences" / name / "depth_0"
    seen = {}
    after = hooks.after_run

    def keep(ds, vo, *a, **k):
        seen["vo"] = vo
        return after(ds, vo, *a, **k)

    monkeypatch.setattr(hooks, "after_run", keep)
    runs = {}
    for sigma in ("0.05", "0"):
        cfg = build_config(overrides=[f"data.root={tmp_path / 'data'}", "depth.provider=none", "frontend.grid_size=20",
                                      f"frontend.height_prior_sigma={sigma}", f"run.out={tmp_path / 'runs'}",
                                      "run.progress=false"])
        run_sequence(cfg, name, name=f"s{sigma}")
        runs[sigma] = seen.pop("vo")
    vo = runs["0.05"]
    road = vo.map.road_priors
    assert vo.height.settled and len(road) >= 2
    assert set(road) <= set(vo.map.keyframes)
    rel = []
    for k, (pids, z, sig) in road.items():
        assert np.allclose(sig, z * np.hypot(0.05, 0.01 * z / H)) and np.all(z > 0)
        for i, zi in zip(pids.tolist(), z.tolist()):
            obs = vo.map.points[i].obs.get(k) if i in vo.map.points else None
            if obs is not None:
                u, v = np.rint(obs[0]).astype(int)
                true = read_depth_png(depth_dir / f"{k:06d}.png").depth[v, u]
                rel.append(abs(zi - true) / true)
    print(f"{len(road)} keyframes with road priors; depth error median {np.median(rel):.3f} over {len(rel)}")
    assert len(rel) > 20 and np.median(rel) < 0.15  # the fitted plane carries the map's own errors
    prob = vo.ba_problem(window=10**6, retired=False)
    pairs = set(zip(prob.point_ids[prob.prior_point].tolist(), prob.kf_ids[prob.prior_kf].tolist()))
    want = {(i, k) for k, (pids, _, _) in road.items() for i in pids.tolist()
            if i in vo.map.points and sum(j in vo.map.keyframes for j in vo.map.points[i].obs) >= 2}
    assert want and want <= pairs
    assert not runs["0"].map.road_priors


def test_pipeline_none_is_metric_from_the_camera_height(tmp_path):
    """No depth at all: the camera height alone makes the monocular trajectory metric; the frames
    held while the scale settled are written in the settled scale, and metrics.json / frames.csv
    carry the estimates."""
    import csv
    import json
    from dataclasses import replace

    from dsnvo.data import synthetic
    from dsnvo.pipeline import run_sequence
    from dsnvo.pipeline.config import build_config

    cfg_s = replace(synthetic.PRESETS["sim00"], path="straight", n_frames=80, width=640, height=192, seed=0)
    name = synthetic.synthesize_sequence(cfg_s, tmp_path / "data").name
    res = {}
    for h in ("-1", "0"):
        cfg = build_config(overrides=[f"data.root={tmp_path / 'data'}", "depth.provider=none", "frontend.grid_size=20",
                                      f"frontend.camera_height={h}", f"run.out={tmp_path / 'runs'}", "run.progress=false"])
        res[h] = run_sequence(cfg, name, name=f"h{h}")
    on, off = res["-1"], res["0"]
    print(f"none: scale with the camera height {on.eval.ate['scale']:.3f}, without {off.eval.ate['scale']:.3f}")
    assert abs(on.eval.ate["scale"] - 1.0) < 0.05
    assert abs(off.eval.ate["scale"] - 1.0) > 0.5  # the two-view map's arbitrary scale
    assert on.height_scale["camera_height"] == pytest.approx(1.65) and off.height_scale is None
    doc = json.loads((tmp_path / "runs" / name / "h-1" / "metrics.json").read_text())
    assert doc["height_scale"]["accepted"] >= 3
    rows = list(csv.DictReader(open(tmp_path / "runs" / name / "h-1" / "frames.csv")))
    assert len(rows) == 80 and float(rows[-1]["scale_height"]) == pytest.approx(doc["height_scale"]["scale"], rel=1e-5)
    assert "Camera-height scale" in (tmp_path / "runs" / name / "h-1" / "report.html").read_text()
    # the first frames were held and rescaled: the head of the trajectory has the settled scale too
    P = np.loadtxt(tmp_path / "runs" / name / "h-1" / "trajectory.kitti.txt").reshape(-1, 3, 4)[:, :, 3]
    G = np.loadtxt(tmp_path / "data" / "poses" / f"{name}.txt").reshape(-1, 3, 4)[:, :, 3]
    ratio = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.linalg.norm(np.diff(G, axis=0), axis=1)
    head = ratio[:15][ratio[:15] > 0]  # the frames before the first map have no motion
    assert np.median(head) == pytest.approx(np.median(ratio[-30:]), rel=0.15)


def _resolved(provider: str, *sets: str, reader=None):
    """The front-end options the pipeline resolves for ``provider`` with ``--set`` overrides ``sets``."""
    from dsnvo.pipeline.config import build_config
    from dsnvo.pipeline.run import frontend_options

    cfg = build_config(overrides=[f"depth.provider={provider}", *sets])
    return frontend_options(cfg, object() if reader is None else reader)


def test_camera_height_default_per_provider():
    """camera_height = -1 resolves to the reader's rig height for network depth and none, and to
    off for the measured depth of stereo, gt and lidar; an explicit height applies to every provider."""
    from dsnvo.data.kitti import KITTI_CAMERA_HEIGHT

    class Reader:
        camera_height = KITTI_CAMERA_HEIGHT

    for prov, want in [("dsn", 1.65), ("none", 1.65), ("torchscript:x.pt", 1.65), ("stereo", 0.0), ("gt", 0.0),
                       ("lidar", 0.0)]:
        assert _resolved(prov, reader=Reader()).camera_height == pytest.approx(want), prov
    assert _resolved("stereo", "frontend.camera_height=1.2", reader=Reader()).camera_height == pytest.approx(1.2)
    assert _resolved("dsn").camera_height == 0.0  # a reader that does not know its rig


def test_keyframe_distance_default_per_provider():
    """kf_min_dist = -1 resolves to 0.06 for stereo and 0.12 for every other provider; an explicit
    value applies to every provider, and a front end built without the pipeline reads -1 as 0.12."""
    from dsnvo.frontend.mapping import KeyframeOptions

    for prov, want in [("stereo", 0.06), ("dsn", 0.12), ("none", 0.12), ("gt", 0.12), ("lidar", 0.12),
                       ("torchscript:x.pt", 0.12)]:
        assert _resolved(prov).kf_min_dist == pytest.approx(want), prov
    assert _resolved("stereo", "frontend.kf_min_dist=0.1").kf_min_dist == pytest.approx(0.1)
    assert KeyframeOptions().kf_distance == 0.12 and KeyframeOptions(kf_min_dist=0.05).kf_distance == 0.05
    with pytest.raises(ConfigError, match="kf_min_dist"):
        KeyframeOptions(kf_min_dist=0.0)


def test_settle_count_default_per_provider():
    """height_settle = -1 resolves to 7 planes for none (no depth holds its first map's scale) and to
    5 for every other provider; an explicit count applies to every provider, and a filter built
    without the pipeline reads -1 as 5 (the first correction comes at the fifth plane)."""
    for prov, want in [("none", 7), ("dsn", 5), ("torchscript:x.pt", 5), ("stereo", 5), ("gt", 5)]:
        assert _resolved(prov).height_settle == want, prov
    assert _resolved("none", "frontend.height_settle=5").height_settle == 5
    f = HeightScale(H, ScaleOptions())
    assert f.n_settle == 5 and HeightScale(H, ScaleOptions(height_settle=2)).n_settle == 2
    assert [f.measure(k, _Fit(H / 2.0)) for k in range(5)] == [1.0] * 4 + [pytest.approx(2.0)]
    seven = HeightScale(H, ScaleOptions(height_settle=_resolved("none").height_settle))
    assert [seven.measure(k, _Fit(H / 2.0)) for k in range(7)] == [1.0] * 6 + [pytest.approx(2.0)]
    with pytest.raises(ConfigError, match="height_settle"):
        ScaleOptions(height_settle=-2).validate()


def test_reader_knows_a_synthetic_rigs_height(tmp_path):
    """A synthetic sequence rendered with another camera height is read with it (config.json); an
    Odometry tree without one has the KITTI rig's 1.65 m."""
    from dataclasses import replace

    from dsnvo.data import synthetic
    from dsnvo.data.kitti import KittiOdometry

    cfg_s = replace(synthetic.PRESETS["sim00"], n_frames=3, width=320, height=96, camera_height=2.1)
    name = synthetic.synthesize_sequence(cfg_s, tmp_path / "data").name
    assert KittiOdometry(tmp_path / "data", name).camera_height == pytest.approx(2.1)
    (tmp_path / "data" / "sequences" / name / "config.json").unlink()
    assert KittiOdometry(tmp_path / "data", name).camera_height == pytest.approx(1.65)
