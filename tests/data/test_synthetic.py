"""Synthetic street sequences: geometry against independent references, stereo, determinism, layout."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import SE3
from dsnvo.data import synthetic as syn
from dsnvo.data.kitti import KittiOdometry
from dsnvo.data.synthetic import (
    PRESETS,
    PhotometricFaults,
    StreetWorld,
    SynthOptions,
    camera_path,
    ensure_preset,
    render_frames,
    synth_camera,
    synthesize_sequence,
)

SMALL = dict(width=320, height=96)


@pytest.fixture(scope="module")
def scurve():
    cfg = SynthOptions(path="scurve", n_frames=40, seed=21, **SMALL)
    poses = camera_path(cfg)
    return cfg, poses, StreetWorld(cfg, poses), synth_camera(cfg)


def heading(T: SE3) -> float:
    return math.degrees(math.atan2(T.R[0, 2], T.R[2, 2]))


# --------------------------------------------------------------------------- camera paths
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_paths(name):
    cfg = PRESETS[name]
    P = camera_path(cfg)
    assert len(P) == cfg.n_frames
    assert P[0].allclose(SE3.identity(), atol=0)
    steps = np.linalg.norm(np.diff([T.t for T in P], axis=0), axis=1)
    hi = max(1.5, cfg.speed)  # steps clipped to [0.5, max(1.5, speed)] m/frame (highway: 2.7)
    assert steps.min() >= 0.5 - 2e-3 and steps.max() <= hi + 2e-3  # arc length on the track; chord + 1 cm bump
    # camera stays ~level and at the KITTI height: y (down) within a few cm of the first camera
    assert np.abs([T.t[1] for T in P]).max() < 0.05
    tilt = [math.degrees(math.acos(np.clip(T.R[1, 1], -1, 1))) for T in P]
    assert 0.05 < max(tilt) < 2.0


def test_path_shapes():
    h_turns = np.array([heading(T) for T in camera_path(PRESETS["sim02"])])
    assert np.any(np.abs(np.abs(h_turns) - 90) < 3)  # 90-degree turns
    h_s = np.array([heading(T) for T in camera_path(PRESETS["sim01"])])
    assert h_s.max() > 20 and h_s.min() < -20
    loop = camera_path(PRESETS["sim03"])
    pos = np.array([T.t for T in loop])
    length = np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()
    assert length >= 1000.0
    far = np.linalg.norm(pos, axis=1)
    assert far.max() > 300 and far[1000:].min() < 5.0  # returns to the start: a closed loop
    assert np.all(np.array([heading(T) for T in camera_path(PRESETS["sim00"])]) < 1.0)


# --------------------------------------------------------------------------- geometry
def test_ground_plane_depth_is_analytic():
    """At frame 0 (level camera 1.65 m above a flat road) z = h fy / (v - cy) on road pixels."""
    cfg = SynthOptions(path="straight", n_frames=2, car_prob=0.0, **SMALL)  # no parked cars in the way
    cam = synth_camera(cfg)
    world = StreetWorld(cfg)
    _, depth = world.render(SE3.identity(), cam)
    u = int(round(cam.cx))  # straight ahead: the camera's own lane
    v = np.arange(int(cam.cy) + 12, cam.height)
    expected = cfg.camera_height * cam.fy / (v - cam.cy)
    np.testing.assert_allclose(depth[v, u], expected, rtol=1e-4)
    # far right of the bottom row: the sidewalk, one kerb height (0.15 m) higher than the road
    uu = cam.width - 3
    x_lat = (uu - cam.cx) / cam.fx * depth[-1, uu]
    assert x_lat > world.road_half_width - cfg.lane_offset + 0.1
    assert depth[-1, uu] == pytest.approx((cfg.camera_height - 0.15) * cam.fy / (cam.height - 1 - cam.cy), rel=1e-4)
    assert (depth[: int(cam.cy) - 15] == 0).any()  # sky above the horizon has no depth


def test_depth_consistency_between_frames(scurve):
    """Back-project frame i with GT depth and pose; it lands on frame j's rendered surface."""
    cfg, P, world, cam = scurve
    for i, j in ((5, 9), (20, 23)):
        _, di = world.render(P[i], cam)
        _, dj = world.render(P[j], cam)
        uv = cam.pixel_grid()[::3, ::3].reshape(-1, 2)
        z = di[::3, ::3].reshape(-1)
        ok = (z > 0) & (z < 60)
        Xw = P[i].act(cam.backproject(uv[ok], z[ok]))
        Xj = P[j].inverse().act(Xw)
        front = Xj[:, 2] > 0.5
        pj = cam.project(Xj[front])
        inside = cam.in_image(pj, border=1)
        pj, zj = pj[inside], Xj[front][inside, 2]
        rendered = dj[np.rint(pj[:, 1]).astype(int), np.rint(pj[:, 0]).astype(int)]
        rel = np.abs(rendered - zj) / zj
        assert len(rel) > 500
        assert np.median(rel) < 0.01
        assert np.mean(rel < 0.03) > 0.85  # the rest: occlusions and depth edges at pixel rounding
        # a wrong pose (frame j+3) must not agree as well
        dw = world.render(P[j + 3], cam)[1]
        rel_w = np.abs(dw[np.rint(pj[:, 1]).astype(int), np.rint(pj[:, 0]).astype(int)] - zj) / zj
        assert np.median(rel_w) > 3 * np.median(rel)


def _match_disparity(L, R, u, v, r=4, dmax=60):
    """SSD block matching along the row with a parabolic sub-pixel fit."""
    pl = L[v - r : v + r + 1, u - r : u + r + 1].astype(float)
    costs = []
    for d in range(0, min(dmax, u - r) + 1):
        pr = R[v - r : v + r + 1, u - d - r : u - d + r + 1].astype(float)
        costs.append(((pl - pr) ** 2).sum())
    c = np.array(costs)
    k = int(np.argmin(c))
    if 0 < k < len(c) - 1:
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        if den > 0:
            return k + 0.5 * (c[k - 1] - c[k + 1]) / den
    return float(k)


def test_stereo_disparity_equals_fx_b_over_depth(scurve):
    cfg, P, world, cam = scurve
    cam2 = cam.resized(640, 192)  # a bit more texture per patch
    L, R, D = world.render_stereo(P[12], cam2)
    assert not np.array_equal(L, R)
    rng = np.random.default_rng(0)
    errs, expect = [], []
    r = 4
    cand = 0
    while len(errs) < 40 and cand < 4000:
        cand += 1
        u, v = int(rng.integers(80, cam2.width - 10)), int(rng.integers(10, cam2.height - 10))
        win = D[v - r - 1 : v + r + 2, u - r - 1 : u + r + 2]
        if not (win > 0).all() or win.max() / win.min() > 1.03 or not (3.0 < D[v, u] < 40.0):
            continue
        if L[v - r : v + r + 1, u - r : u + r + 1].std() < 6:
            continue
        d_true = cam2.fx * cam2.baseline / D[v, u]
        if u - d_true - r < 2:
            continue
        errs.append(_match_disparity(L, R, u, v) - d_true)
        expect.append(d_true)
    errs = np.abs(np.array(errs))
    assert len(errs) >= 25
    assert np.ptp(expect) > 5  # patches at different depths
    assert np.median(errs) < 0.5
    assert np.mean(errs < 1.0) > 0.8


def test_images_are_textured(scurve):
    cfg, P, world, cam = scurve
    img, depth = world.render(P[3], cam.resized(640, 192))
    kps = cv2.FastFeatureDetector_create(threshold=15).detect(img)
    assert len(kps) > 150
    road = img[150:, 200:440].astype(float)
    assert road.std() > 4.0  # not a flat colour
    gx = np.abs(np.diff(img.astype(float), axis=1))
    assert np.percentile(gx, 99) > 8 * max(np.median(gx), 1.0)  # heavy-tailed gradients, as in real images


# --------------------------------------------------------------------------- photometry
def test_photometric_faults():
    faults = PhotometricFaults(exposure_jumps=[(2, 2.0), (4, -2.0)], black_frames=[3], noise_sigma=1.5, vignetting=0.3)
    cfg = SynthOptions(path="straight", n_frames=5, photometric=faults, width=160, height=48, seed=3)
    fr = list(render_frames(cfg))
    means = [f[2].mean() for f in fr]
    assert means[2] > 1.4 * means[1]
    assert not fr[3][2].any() and not fr[3][3].any()
    assert (fr[3][4] > 0).mean() > 0.5  # depth unaffected by a black frame
    assert abs(means[4] - means[1]) < 0.2 * means[1]  # +2 then -2 stops
    clean = list(render_frames(SynthOptions(path="straight", n_frames=2, width=160, height=48, seed=3)))
    diff = fr[1][2].astype(float) - clean[1][2].astype(float)
    h, w = diff.shape
    assert diff[: h // 6, : w // 6].mean() < diff[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3].mean() - 2  # vignetting


# --------------------------------------------------------------------------- files
def _tree_bytes(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files(tmp_path):
    faults = PhotometricFaults(noise_sigma=2.0, exposure_jumps=[(1, 1.0)])
    cfg = SynthOptions(path="turns", n_frames=3, width=96, height=32, seed=17, photometric=faults)
    a = synthesize_sequence(cfg, tmp_path / "a")
    b = synthesize_sequence(cfg, tmp_path / "b")
    ta, tb = _tree_bytes(tmp_path / "a"), _tree_bytes(tmp_path / "b")
    assert len(ta) == 3 * 3 + 5 and ta == tb  # 3 folders x 3 frames, calib, times, config, marker, poses
    c = synthesize_sequence(SynthOptions(**{**cfg.__dict__, "seed": 18}), tmp_path / "c")
    assert (a / "image_0/000001.png").read_bytes() != (c / "image_0/000001.png").read_bytes()
    assert a.name == b.name


def test_preset_loads_through_kitti_reader(tmp_path):
    seq_dir = synthesize_sequence("sim00", tmp_path, n_frames=4, size=(160, 48))
    ds = KittiOdometry(tmp_path, "sim00")
    assert ds.seq_dir == seq_dir and ds.num_frames == 4 and ds.has_right and ds.has_depth
    cfg = SynthOptions(**{**PRESETS["sim00"].__dict__, "n_frames": 4, "width": 160, "height": 48})
    cam = synth_camera(cfg)
    assert ds.camera.fx == pytest.approx(cam.fx, rel=1e-12) and ds.camera.cy == pytest.approx(cam.cy, rel=1e-12)
    assert ds.camera.baseline == pytest.approx(0.54, rel=1e-9)
    np.testing.assert_allclose(ds.timestamps, [0.0, 0.1, 0.2, 0.3])
    gt = ds.gt_trajectory()
    np.testing.assert_allclose(gt.poses, np.stack([T.matrix() for T in camera_path(cfg)]), atol=1e-12)
    mem = list(render_frames(cfg))
    for f, (i, T, left, right, depth) in zip(ds.iter_frames(), mem):
        np.testing.assert_array_equal(f.image, left)
        np.testing.assert_array_equal(f.right, right)
        ok = (depth > 0) & (depth < 255)
        assert np.abs(f.depth_gt.depth[ok] - depth[ok]).max() <= 0.5 / 256 + 1e-5
        assert not f.depth_gt.valid()[depth == 0].any()


def test_ensure_preset_caches(tmp_path, monkeypatch):
    monkeypatch.setitem(PRESETS, "tiny", SynthOptions(path="straight", n_frames=2, width=64, height=32, seed=1))
    root = ensure_preset("tiny", cache_dir=tmp_path)
    img = root / "sequences/tiny/image_0/000001.png"
    stamp = img.stat().st_mtime_ns
    assert ensure_preset("tiny", cache_dir=tmp_path) == root and img.stat().st_mtime_ns == stamp
    # a half-written sequence (no completion marker) is rendered again
    (root / "sequences/tiny/.complete").unlink()
    img.unlink()
    ensure_preset("tiny", cache_dir=tmp_path)
    assert img.exists() and KittiOdometry(root, "tiny").num_frames == 2
    monkeypatch.setenv("DSNVO_CACHE", str(tmp_path / "env"))
    assert syn.default_cache_dir() == tmp_path / "env"
    with pytest.raises(ConfigError, match="sim00.*sim06"):
        ensure_preset("nope", cache_dir=tmp_path)


def test_cli_data_synth(tmp_path, capsys):
    from dsnvo.cli import main

    assert main(["data", "synth", "--seq", "sim01", "--out", str(tmp_path), "--frames", "2", "--size", "64x32"]) == 0
    assert KittiOdometry(tmp_path, "sim01").camera.size == (64, 32)
    assert main(["data", "synth", "--seq", "sim01", "--out", str(tmp_path), "--size", "64by32"]) == 2
    assert "--size" in capsys.readouterr().err


def test_crash_mid_render_leaves_no_half_sequence(tmp_path, monkeypatch):
    import dsnvo.data.kitti_depth as kd

    cfg = SynthOptions(path="straight", n_frames=3, width=64, height=32, seed=2)
    good = synthesize_sequence(cfg, tmp_path)
    before = _tree_bytes(good)
    calls = {"n": 0}
    real = kd.write_depth_png

    def flaky(path, depth):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full (simulated)")
        real(path, depth)

    monkeypatch.setattr(kd, "write_depth_png", flaky)
    with pytest.raises(OSError, match="simulated"):
        synthesize_sequence(SynthOptions(**{**cfg.__dict__, "seed": 3}), tmp_path)
    assert _tree_bytes(good) == before  # the complete older copy is untouched
    assert sorted(p.name for p in (tmp_path / "sequences").iterdir()) == [good.name]
