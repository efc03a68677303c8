"""Checkpoints, TorchScript export and every depth provider (in memory and on the real KITTI 06 clip)."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
import torch

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import CheckpointError, ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame
from dsnvo.depth.net.checkpoint import export_torchscript, load_checkpoint, model_meta, save_model
from dsnvo.depth.net.dsn import build_dsn
from dsnvo.depth.providers import (
    StereoProvider,
    DEFAULT_CHECKPOINT,
    DepthProvider,
    ScaleAdapter,
    check_depth_units,
    make_provider,
)


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    torch.manual_seed(3)
    model = build_dsn("grasp", 32, max_depth=80.0).eval()
    path = tmp_path_factory.mktemp("ck") / "tiny.pt"
    save_model(path, model, model_meta(model, (64, 192), command="test", seed=3, fx_px=100.0))
    return path, model


def _frame(h=96, w=256, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return Frame(5, 0.5, rng.integers(0, 255, (h, w), dtype=np.uint8), **kw)


CAM = PinholeCamera(200.0, 200.0, 127.5, 47.5, 256, 96, 0.5)


# --------------------------------------------------------------------------- checkpoints
def test_checkpoint_loads_with_weights_only_and_reproduces_the_model(tiny_ckpt):
    path, model = tiny_ckpt
    raw = torch.load(path, weights_only=True)
    assert raw["meta"]["encoder"] == "grasp" and raw["meta"]["input_size"] == [64, 192]
    loaded, meta = load_checkpoint(path)
    x = torch.rand(1, 3, 64, 192)
    with torch.no_grad():
        assert torch.allclose(loaded(x), model(x), atol=1e-6)
    assert meta["dsnvo_version"] and meta["command"] == "test"


def test_corrupt_and_foreign_checkpoints_raise_checkpoint_error(tiny_ckpt, tmp_path):
    path, _ = tiny_ckpt
    bad = tmp_path / "trunc.pt"
    bad.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="trunc.pt"):
        load_checkpoint(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="foreign.pt: not a dsnvo"):
        load_checkpoint(foreign)
    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps(ConfigError("x")))  # arbitrary pickle: refused by weights_only
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(evil)
    with pytest.raises(CheckpointError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")
    obj = torch.load(path, weights_only=True)
    obj["meta"]["encoder"] = "model1"  # weights of a different network
    wrong = tmp_path / "wrong.pt"
    torch.save(obj, wrong)
    with pytest.raises(CheckpointError, match="wrong.pt: weights do not fit"):
        load_checkpoint(wrong)


def test_torchscript_export_then_provider_gives_same_depth(tiny_ckpt, tmp_path):
    path, model = tiny_ckpt
    ts = export_torchscript(model, tmp_path / "net.pt", 64, 192)
    frame = _frame(64, 192)
    dsn = make_provider(f"dsn:{path}", camera=None)
    tsp = make_provider(f"torchscript:{ts},output=depth", camera=None)
    a = dsn.predict(frame, None).depth
    b = tsp.predict(frame, None).depth
    assert a.shape == b.shape == (64, 192)
    assert np.allclose(a, b, atol=1e-4)
    with pytest.raises(CheckpointError, match="nope.pt"):
        make_provider(f"torchscript:{tmp_path / 'nope.pt'}")


def test_torchscript_inverse_and_disparity_outputs(tmp_path):
    class Disp(torch.nn.Module):
        def forward(self, x):
            return torch.full_like(x[:, :1], 10.0)  # 10 px disparity everywhere

    f = tmp_path / "disp.pt"
    torch.jit.script(Disp()).save(str(f))
    frame = _frame(96, 256)
    d = make_provider(f"torchscript:{f},output=disparity", camera=CAM).predict(frame, CAM).depth
    assert np.allclose(d, 200.0 * 0.5 / 10.0)  # fx * b / disparity at the network input size
    inv = make_provider(f"torchscript:{f},output=inverse,scale=50", camera=CAM).predict(frame, CAM).depth
    assert np.allclose(inv, 5.0)
    rel = make_provider(f"torchscript:{f},output=inverse", camera=CAM)
    assert rel.metric is False and "scale unknown" in " ".join(rel.notes)
    with pytest.raises(ConfigError, match="unknown option"):
        make_provider(f"torchscript:{f},outptu=depth")

    class Small(torch.nn.Module):
        def forward(self, x):
            return x[:, :1, ::2, ::2] + 1.0

    g = tmp_path / "small.pt"
    torch.jit.script(Small()).save(str(g))
    with pytest.raises(DepthError, match="torchscript"):
        make_provider(f"torchscript:{g}").predict(frame, CAM)


# --------------------------------------------------------------------------- simple providers in memory
def test_factory_names_and_protocol():
    for spec in ("none", "gt", "stereo"):
        p = make_provider(spec, camera=CAM)
        assert isinstance(p, DepthProvider) and p.notes
    with pytest.raises(ConfigError, match="dsn\\[:CHECKPOINT\\].*folder:DIR.*stereo.*gt.*none"):
        make_provider("monodepth")
    with pytest.raises(DepthError, match="baseline"):
        make_provider("stereo", camera=PinholeCamera(200, 200, 100, 50, 256, 96))


def test_gt_and_none_providers():
    d = np.full((96, 256), 7.0, np.float32)
    d[0, 0], d[0, 1], d[0, 2] = np.nan, -3.0, np.inf
    frame = _frame(depth_gt=DepthMap(d))
    out = make_provider("gt").predict(frame, CAM)
    assert out.depth[0, 0] == out.depth[0, 1] == out.depth[0, 2] == 0.0 and out.depth[5, 5] == 7.0
    assert make_provider("none").predict(frame, CAM) is None
    with pytest.raises(DepthError, match="no ground-truth depth"):
        make_provider("gt").predict(_frame(), CAM)


def test_folder_provider_npy_png_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.uniform(2, 60, (96, 256)).astype(np.float32)
    d = np.sort(d, axis=0)[::-1].copy()  # far at the top, near at the bottom, like a street
    np.save(tmp_path / "000005.npy", d)
    cv2.imwrite(str(tmp_path / "000006.png"), np.rint(d * 256).astype(np.uint16))
    p = make_provider(f"folder:{tmp_path}")
    assert np.allclose(p.predict(_frame(), CAM).depth, d)
    f6 = Frame(6, 0.6, _frame().image)
    assert np.allclose(p.predict(f6, CAM).depth, d, atol=1 / 256)
    with pytest.raises(DepthError, match="000007.npy"):
        p.predict(Frame(7, 0.7, _frame().image), CAM)
    np.save(tmp_path / "000008.npy", d[:50])
    with pytest.raises(DepthError, match="folder"):
        p.predict(Frame(8, 0.8, _frame().image), CAM)
    np.save(tmp_path / "000009.npy", d * 1000.0)  # millimetres
    with pytest.raises(DepthError, match="millimetres"):
        p.predict(Frame(9, 0.9, _frame().image), CAM)
    with pytest.raises(DepthError, match="no such directory"):
        make_provider(f"folder:{tmp_path / 'absent'}")


def test_unit_sanity_check_catches_millimetres_and_inverse_depth():
    rows = np.linspace(60.0, 4.0, 96)[:, None] * np.ones((1, 256))  # metric street depth: near at the bottom
    check_depth_units(rows, "ok")  # passes
    check_depth_units(DepthMap(rows.astype(np.float32)), "ok")  # DepthMap accepted too
    with pytest.raises(DepthError, match="millimetres"):
        check_depth_units(rows * 1000.0, "p")
    with pytest.raises(DepthError, match="inverse depth"):
        check_depth_units(1.0 / rows, "p")
    with pytest.raises(DepthError, match="grow towards the bottom"):
        check_depth_units(200.0 * 0.5 / rows, "p")  # disparity in pixels: plausible values, wrong trend


def test_scale_adapter_recovers_scale_against_metric_reference(tmp_path):
    rng = np.random.default_rng(1)
    truth = np.sort(rng.uniform(3, 50, (96, 256)), axis=0)[::-1].astype(np.float32)
    np.save(tmp_path / "000005.npy", truth / 7.3)  # relative depth, unknown scale
    frame = _frame(depth_gt=DepthMap(truth))
    p = make_provider(f"folder:{tmp_path},ref=gt")
    assert isinstance(p, ScaleAdapter) and "median ratio against gt" in " ".join(p.notes)
    out = p.predict(frame, CAM)
    assert p.last_scale == pytest.approx(7.3, rel=1e-5)
    assert np.allclose(out.depth, truth, rtol=1e-5)


def test_stereo_on_synthetic_pair_matches_ground_truth(synth_frames):
    frames, cam = synth_frames
    p = make_provider("stereo,corners=0", camera=cam)  # dense SGBM
    fr = frames[1]
    out = p.predict(fr, cam)
    gt = fr.depth_gt.depth
    ok = out.valid() & (gt > 0) & (gt < 40)
    # measured at 256x96: 0.29 of the pixels kept with the filters (0.46 without), median error 0.026
    assert ok.mean() > 0.2 and p.last_kept == pytest.approx(out.valid().mean())
    rel = np.abs(out.depth[ok] - gt[ok]) / gt[ok]
    assert np.median(rel) < 0.05
    raw = StereoProvider(lr_check=False, min_texture=0, min_disparity_px=1).predict(fr, cam)
    assert np.all(raw.valid()[out.valid()])  # the filters only remove pixels
    assert out.sigma is not None and np.all(out.sigma[ok] > 0)
    small = Frame(1, 0.1, fr.image, fr.right[:, :-8])
    with pytest.raises(DepthError, match="differ in size"):
        p.predict(small, cam)
    with pytest.raises(DepthError, match="no right image"):
        p.predict(Frame(1, 0.1, fr.image), cam)


def test_dsn_provider_resizes_and_handles_focal_length(tiny_ckpt):
    path, _ = tiny_ckpt
    p = make_provider(f"dsn:{path}")
    frame = _frame(100, 300)
    cam = PinholeCamera(312.5, 312.5, 150, 50, 300, 100)  # 312.5 px at 300 -> 200 px... at 192 wide: 200 px
    d = p.predict(frame, cam).depth
    assert d.shape == (100, 300) and np.all(d > 0)
    assert p.focal_factor(cam) == pytest.approx(np.sqrt(200.0 * 312.5 * 64 / 100) / 100.0)
    d2 = p.predict(frame, cam.resized(150, 50).resized(300, 100)).depth
    assert np.allclose(d, d2, rtol=1e-5)


def test_dsn_zoomed_centre_crop_replaces_the_depth_inside_and_blends_at_its_border(tiny_ckpt):
    """``dsn,zoom=2``: inside the centre crop (half the size, around the principal point) the
    depth is the network's on that crop, through the focal correction of the crop's camera
    (z times the focal length); outside it, the whole-image depth; a log-space blend between."""
    path, _ = tiny_ckpt
    plain, zoomed = make_provider(f"dsn:{path}"), make_provider(f"dsn:{path},zoom=2")
    frame = _frame(96, 256, seed=4)
    full = plain.predict(frame, CAM).depth
    dz = zoomed.predict(frame, CAM)
    x0, y0, w, h = 64, 24, 128, 48  # round(127.5 - 127.5 / 2), round(47.5 - 47.5 / 2), 256 / 2, 96 / 2
    sub = Frame(5, 0.5, np.ascontiguousarray(frame.image[y0:y0 + h, x0:x0 + w]))
    crop = plain.predict(sub, CAM.cropped(x0, y0, w, h)).depth
    assert plain.focal_factor(CAM.cropped(x0, y0, w, h)) == pytest.approx(2 * plain.focal_factor(CAM))
    inner = (slice(y0 + 4, y0 + h - 4), slice(x0 + 11, x0 + w - 11))  # beyond the 8 % feather
    assert np.allclose(dz.depth[inner], crop[4:-4, 11:-11], rtol=1e-5)
    outside = np.ones(full.shape, bool)
    outside[y0:y0 + h, x0:x0 + w] = False
    assert np.array_equal(dz.depth[outside], full[outside])
    edge = dz.depth[y0 + h // 2, x0 + 2]  # inside the feather: between the two, in log space
    lo, hi = sorted([full[y0 + h // 2, x0 + 2], crop[h // 2, 2]])
    assert lo - 1e-6 <= edge <= hi + 1e-6
    assert "zoomed centre crops x2" in zoomed.notes[0]
    with pytest.raises(DepthError, match="zoom factors"):
        make_provider(f"dsn:{path},zoom=2+1.5")
    with pytest.raises(ConfigError, match="zoom"):
        make_provider(f"dsn:{path},zoom=big")
    with pytest.raises(ConfigError, match="unknown option 'zoom'"):
        make_provider("stereo,zoom=2")


def test_shipped_default_checkpoint_is_the_dsn_default(synth_frames):
    if not DEFAULT_CHECKPOINT.exists():
        pytest.fail(f"shipped checkpoint missing: {DEFAULT_CHECKPOINT}")
    assert DEFAULT_CHECKPOINT.stat().st_size <= 20 * 1024 * 1024
    p = make_provider("dsn")
    frames, cam = synth_frames
    d = p.predict(frames[0], cam).depth
    assert d.shape == frames[0].shape and np.all(np.isfinite(d)) and np.all(d > 0)


def test_shipped_dsn_depth_quality_on_real_kitti_lidar(data_root):
    """The shipped DSN against annotated LiDAR (the 3 KITTI-Depth samples), through the library
    behind ``dsnvo depth-eval --dataset kitti-depth --depth dsn`` (Garg crop, 0-80 m).
    Measured at de806b1: AbsRel 0.1828, delta1 0.6540, RMSE 7.525 m, coverage 1.0 over 264220 px.
    Bounds: measured + 0.015 AbsRel, - 0.03 delta1, + 0.75 m RMSE (about 10 % of each; the
    ONNX and torch engines differ by < 1e-4 m, so only a changed network or preprocessing moves these)."""
    from dsnvo.depth.eval.evaluate import evaluate_provider, kitti_depth_items

    root = data_root / "kitti_depth_samples"
    if not (root / "test_annotations.json").exists():
        pytest.skip(f"KITTI depth samples (real LiDAR) not found under {root} (set DSNVO_SHARED_DATA)")
    if not DEFAULT_CHECKPOINT.exists():
        pytest.fail(f"shipped checkpoint missing: {DEFAULT_CHECKPOINT}")
    cam = next(iter(kitti_depth_items(root)))[1]
    m = evaluate_provider(make_provider("dsn", camera=cam, threads=1), kitti_depth_items(root), cap=80.0, crop="garg")
    assert m["frames"] == 3 and m["coverage"] == pytest.approx(1.0)
    assert m["abs_rel"] <= 0.1828 + 0.015, m
    assert m["d1"] >= 0.6540 - 0.03, m
    assert m["rmse"] <= 7.525 + 0.75, m


# --------------------------------------------------------------------------- real KITTI 06
def test_every_provider_on_real_kitti06(kitti06, tiny_ckpt, tmp_path):
    frames, cam = kitti06
    fr = frames[0]
    stereo = make_provider("stereo", camera=cam).predict(fr, cam)
    v = stereo.valid()
    assert v.mean() >= 0.602 - 0.05  # measured 0.602 of the pixels at de806b1; bound -0.05
    med = float(np.median(stereo.depth[v]))
    assert abs(med - 12.82) <= 1.0, med  # measured median 12.82 m at de806b1; bound +-1 m
    check_depth_units(stereo.depth, "stereo")
    # folder: the stereo map written as a 16-bit PNG and read back
    cv2.imwrite(str(tmp_path / "000000.png"), np.rint(np.clip(stereo.depth, 0, 255) * 256).astype(np.uint16))
    back = make_provider(f"folder:{tmp_path}").predict(fr, cam)
    near = stereo.depth < 250.0  # the PNG stores at most 255.99 m
    assert np.allclose(back.depth[near], stereo.depth[near], atol=1 / 512 + 1e-5)
    dsn = make_provider(f"dsn:{tiny_ckpt[0]}", camera=cam).predict(fr, cam)
    assert dsn.shape == fr.shape
    if DEFAULT_CHECKPOINT.exists():
        d = make_provider("dsn", camera=cam).predict(fr, cam)
        assert d.shape == fr.shape and np.isfinite(d.depth).all()
        # measured median 17.07 m over all pixels at de806b1; bound +-1.5 m
        assert abs(float(np.median(d.depth)) - 17.07) <= 1.5
    assert make_provider("none").predict(fr, cam) is None
    with pytest.raises(DepthError, match="no ground-truth depth"):
        make_provider("gt").predict(fr, cam)


def test_stereo_depth_sigma_and_range_cut_on_shifted_texture():
    """A textured fronto-parallel plane at a known disparity: exact depth, sigma = z^2/(f b) sigma_d,
    and a plane beyond the range cut (disparity < 3 px) is rejected rather than returned biased."""
    import cv2

    rng = np.random.default_rng(4)
    tex = cv2.resize(rng.integers(0, 255, (60, 120), dtype=np.uint8), (480, 240), interpolation=cv2.INTER_NEAREST)
    cam = PinholeCamera(400.0, 400.0, 240.0, 120.0, 480, 240, baseline=0.5)
    fb = 400.0 * 0.5
    p = StereoProvider(num_disparities=64)
    for disp, kept in ((8, True), (2, False)):
        right = np.roll(tex, -disp, axis=1)  # x_right = x_left - disp
        out = p.predict(Frame(0, 0.0, tex, right), cam)
        inner = out.depth[20:-20, 80:-20]
        if kept:
            ok = inner > 0
            assert ok.mean() > 0.8
            assert np.median(inner[ok]) == pytest.approx(fb / disp, rel=0.01)
            z = fb / disp
            assert np.median(out.sigma[20:-20, 80:-20][ok]) == pytest.approx(z * z / fb * 0.5, rel=0.02)
        else:
            assert (inner > 0).mean() < 0.01


def test_corner_stereo_matches_ground_truth_at_corners_and_stays_sparse():
    """``stereo,corners=1``: NCC row matching at the asked-for pixels agrees with the rendered
    depth (640x192 street), rejects textureless sky, and builds no dense map unless one is read."""
    from dsnvo.data.synthetic import StreetWorld, SynthOptions, camera_path, synth_camera
    from dsnvo.frontend.features import detect_features
    from dsnvo.depth.providers.corner_stereo import CornerStereoProvider

    cfg = SynthOptions(path="straight", n_frames=3, width=640, height=192, seed=0)
    poses = camera_path(cfg)
    world, cam = StreetWorld(cfg, poses), synth_camera(cfg)
    left, right, gt = world.render_stereo(poses[1], cam)
    uv, _ = detect_features(left.astype(np.float32), 20, 20.0)
    p = make_provider("stereo,corners=1", camera=cam)
    assert isinstance(p, CornerStereoProvider) and "corners only" in p.notes[0]
    assert isinstance(make_provider("stereo", camera=cam), CornerStereoProvider)  # the default
    assert isinstance(make_provider("stereo,corners=0", camera=cam), StereoProvider)
    dm = p.predict(Frame(1, 0.1, left, right), cam)
    z, s = dm.sample(uv)
    g = gt[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
    ok = np.isfinite(z) & (g > 0)
    # measured: 65 % of the 155 corners matched, median error 1.8 %, 78 % within 5 % (dense SGBM at
    # the same corners: 66 %, 2.9 %, 68 %)
    assert ok.mean() > 0.5
    rel = np.abs(z[ok] / g[ok] - 1.0)
    assert np.median(rel) < 0.03 and np.mean(rel < 0.05) > 0.7
    assert np.all(s[ok] > 0) and dm._dense is None  # no dense SGBM so far
    sky = np.array([[320.0, 5.0 + 6.0]])  # the top rows are sky (no texture): rejected
    assert gt[11, 320] == 0 and np.isnan(dm.sample(sky)[0][0])
    assert dm.depth.shape == left.shape and dm._dense is not None  # the dense map, on demand
    with pytest.raises(ConfigError, match="corners= must be 0 or 1"):
        make_provider("stereo,corners=2", camera=cam)


def test_corner_stereo_sigma_is_the_disparity_term_plus_a_relative_depth_error():
    """``sigma = z^2 / (fx b) * sigma_disp + sigma_rel * z`` at every matched corner, worked by hand
    from the returned depth: 0.02 by default, ``stereo,sigma_rel=R`` sets it; R outside [0, 1), a
    non-number, or the option on the dense provider is refused with the spec named."""
    from dsnvo.data.synthetic import StreetWorld, SynthOptions, camera_path, synth_camera
    from dsnvo.frontend.features import detect_features

    cfg = SynthOptions(path="straight", n_frames=3, width=640, height=192, seed=0)
    poses = camera_path(cfg)
    world, cam = StreetWorld(cfg, poses), synth_camera(cfg)
    left, right, _ = world.render_stereo(poses[1], cam)
    uv, _ = detect_features(left.astype(np.float32), 20, 20.0)
    fb = cam.fx * cam.baseline
    for spec, rel in (("stereo", 0.02), ("stereo,sigma_rel=0", 0.0), ("stereo,sigma_rel=0.05", 0.05)):
        p = make_provider(spec, camera=cam)
        z, s = p.predict(Frame(1, 0.1, left, right), cam).sample(uv)
        ok = np.isfinite(z)
        assert ok.sum() > 20
        np.testing.assert_allclose(s[ok], z[ok] ** 2 / fb * 0.5 + rel * z[ok], rtol=1e-12)
        assert f"+ {rel:g} z" in p.notes[0]
    for spec, what in (("stereo,sigma_rel=1.5", "must be in \\[0, 1\\)"), ("stereo,sigma_rel=-0.1", "must be in"),
                       ("stereo,sigma_rel=x", "sigma_rel must be a number"),
                       ("stereo,corners=0,sigma_rel=0.02", "corner matches'")):
        with pytest.raises(ConfigError, match=what) as e:
            make_provider(spec, camera=cam)
        assert spec in str(e.value)
