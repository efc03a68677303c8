"""Camera-height scale adapter, uncertainty head, sparse-input guard, training provenance."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import DepthError
from dsnvo.core.types import DepthMap, Frame
from dsnvo.depth.providers.height import CameraHeightScale, fit_ground_plane


class _Fixed:
    """A provider that returns a given map (the adapter under test wraps it)."""

    name, metric, has_sigma, notes = "fixed", True, False, []

    def __init__(self, depth):
        self.depth = depth

    def predict(self, frame, camera):
        return DepthMap(self.depth.copy())


def test_ground_plane_height_on_rendered_road(synth_frames):
    frames, cam = synth_frames
    h, n, inl, cand = fit_ground_plane(frames[0].depth_gt.depth, cam)
    # the renderer's camera is 1.65 m above its road plane; its normal is the camera's -y axis
    assert h == pytest.approx(1.65, abs=0.03)
    assert n[1] < -0.98 and inl > 0.3 * cand


def test_camera_height_adapter_recovers_a_known_scale(synth_frames):
    frames, cam = synth_frames
    adapter = CameraHeightScale(_Fixed(frames[0].depth_gt.depth * 1.3), 1.65)
    for fr in frames:
        adapter.inner.depth = fr.depth_gt.depth * 1.3  # a provider 30 % too far on every frame
        out = adapter.predict(fr, cam)
    assert adapter.scale == pytest.approx(1 / 1.3, rel=0.02)
    ok = fr.depth_gt.depth > 0
    assert np.median(out.depth[ok] / fr.depth_gt.depth[ok]) == pytest.approx(1.0, abs=0.02)
    s = adapter.summary()
    assert s["accepted"] == len(frames) and s["rejected"] == 0


def test_camera_height_adapter_keeps_its_factor_without_a_road():
    cam = PinholeCamera(180.0, 180.0, 128.0, 48.0, 256, 96)
    wall = np.full((96, 256), 8.0, np.float32)  # a fronto-parallel wall filling the view: no road plane
    adapter = CameraHeightScale(_Fixed(wall), 1.65)
    adapter.scale = 0.9
    out = adapter.predict(Frame(0, 0.0, np.zeros((96, 256), np.uint8)), cam)
    assert adapter.scale == 0.9 and adapter.rejected == 1 and not adapter.factors
    assert np.allclose(out.depth, wall * 0.9)


def test_camera_height_adapter_bounds_the_change_per_frame(synth_frames):
    frames, cam = synth_frames
    adapter = CameraHeightScale(_Fixed(frames[0].depth_gt.depth), 1.65, max_step=0.05)
    adapter.predict(frames[0], cam)
    first = adapter.scale
    adapter.inner.depth = frames[1].depth_gt.depth * 2.0  # a sudden jump: the applied factor moves <= 5 %
    adapter.predict(frames[1], cam)
    assert adapter.scale == pytest.approx(first * 0.95, rel=1e-6)


def test_provider_spec_scale_height(tmp_path):
    from dsnvo.core.errors import ConfigError
    from dsnvo.depth.net.checkpoint import model_meta, save_model
    from dsnvo.depth.net.dsn import build_dsn
    from dsnvo.depth.providers import make_provider

    net = build_dsn("grasp", 32)
    path = save_model(tmp_path / "g.pt", net, model_meta(net, (64, 192)))
    p = make_provider(f"dsn:{path},scale=height,height=1.65")
    assert isinstance(p, CameraHeightScale) and p.camera_height == 1.65
    assert make_provider(f"dsn:{path},scale=height", camera_height=1.5).camera_height == 1.5
    with pytest.raises(ConfigError, match="needs the camera height: height=H"):
        make_provider(f"dsn:{path},scale=height")
    with pytest.raises(ConfigError, match="unknown option"):
        make_provider(f"dsn:{path},bogus=1")
    with pytest.raises(ConfigError, match="scale must be a number or 'height'"):
        make_provider("stereo,scale=abc")
    with pytest.raises(ConfigError, match="height must be a number of metres"):
        make_provider(f"dsn:{path},scale=height,height=tall")
    assert make_provider("stereo,scale=0.5").dense.downscale == 0.5  # corners matched, dense SGBM on demand
    assert isinstance(make_provider("stereo,scale=height,height=1.6"), CameraHeightScale)
    p = make_provider("stereo,scale=0.5,lr=0,corners=0")
    assert (p.downscale, p.lr_check) == (0.5, False) and make_provider("stereo,lr=1").dense.lr_check
    hs = make_provider("stereo,scale=height,height=1.6,lr=0")
    assert isinstance(hs, CameraHeightScale) and hs.inner.dense.lr_check is False
    with pytest.raises(ConfigError, match="lr= must be 0 or 1"):
        make_provider("stereo,lr=2")
    with pytest.raises(ConfigError, match="unknown option 'lr'; valid: adapt, adapt_every, adapt_level, adapt_lr, adapt_sources, adapt_sparse, adapt_steps, calib, engine, height, scale, sparse, zoom"):
        make_provider(f"dsn:{path},lr=0")  # the message lists what dsn takes


def test_log_output_spans_its_range():
    from dsnvo.depth.net.dsn import build_dsn

    net = build_dsn("model1", 32, max_depth=80.0, output="log", min_depth=0.5)
    d = net.to_depth(torch.tensor([-50.0, 0.0, 50.0]))
    assert d[0] == pytest.approx(0.5, rel=1e-4) and d[2] == pytest.approx(80.0, rel=1e-4)
    assert d[1] == pytest.approx(np.sqrt(0.5 * 80.0), rel=1e-4)  # the middle of the logit range is the geometric mean


def test_uncertainty_head_nll_decreases_and_reaches_the_provider(tmp_path, synth_frames):
    from dsnvo.depth.net.checkpoint import model_meta, save_model
    from dsnvo.depth.train.losses import laplace_nll
    from dsnvo.depth.providers import make_provider
    from dsnvo.depth.train.loop import TrainOptions, compute_loss, make_batch, make_model, make_optimizer, resize_pair
    from dsnvo.depth.train.losses import get_loss

    frames, cam = synth_frames
    torch.manual_seed(0)
    cfg = TrainOptions(data="", out=str(tmp_path), encoder="model1", decoder_width=32, height=64, width=160, uncertainty=True, lr=1e-3)
    samples = [resize_pair(np.repeat(f.image[..., None], 3, 2), f.depth_gt.depth, cam, 64, 160) for f in frames]
    model = make_model(cfg)
    opt, sched = make_optimizer(model, cfg, 40)
    loss_fn = get_loss("silog+")
    batch = make_batch(samples, cfg, np.random.default_rng(0), train=False)

    def nll():  # batch-norm in training mode: the statistics of this batch, as in training
        with torch.no_grad():
            out = model(batch["image"], None, batch["K"], return_all=True)
        return float(laplace_nll(out["depth"], out["log_b"], batch["depth"], batch["mask"]))

    before = nll()
    for step in range(25):
        opt.zero_grad()
        loss, _ = compute_loss(model, batch, cfg, loss_fn)
        loss.backward()
        opt.step()
    after = nll()
    assert after < before - 0.1, (before, after)  # measured 1.51 -> 1.32 (25 steps, lr 1e-3); margin ~2x
    path = save_model(tmp_path / "u.pt", model, model_meta(model, (64, 160), fx_px=float(cam.resized(160, 64).fx)))
    p = make_provider(f"dsn:{path}")
    dm = p.predict(frames[0], cam)
    assert p.has_sigma and dm.sigma is not None and dm.sigma.shape == dm.depth.shape
    assert np.all(dm.sigma[dm.depth > 0] > 0)


def test_sparse_input_model_refuses_to_run_without_sparse_input(tmp_path, synth_frames):
    from dsnvo.depth.net.checkpoint import model_meta, save_model
    from dsnvo.depth.net.dsn import build_dsn
    from dsnvo.depth.providers import make_provider

    frames, cam = synth_frames
    net = build_dsn("model1", 32, sparse_input=True)
    path = save_model(tmp_path / "sp.pt", net, model_meta(net, (64, 160)))
    with pytest.raises(DepthError, match="sparse depth input"):
        make_provider(f"dsn:{path}")
    assert make_provider(f"dsn:{path},sparse=none").predict(frames[0], cam).depth.shape == frames[0].shape
    maps = tmp_path / "sparse"
    maps.mkdir()
    sp = np.zeros(frames[0].shape, np.float32)
    sp[60:, ::16] = frames[0].depth_gt.depth[60:, ::16]
    np.save(maps / "000000.npy", sp)
    p = make_provider(f"dsn:{path},sparse={maps}")
    assert p.predict(frames[0], cam).depth.shape == frames[0].shape
    plain = build_dsn("model1", 32)
    path2 = save_model(tmp_path / "plain.pt", plain, model_meta(plain, (64, 160)))
    with pytest.raises(DepthError, match="takes no sparse input"):
        make_provider(f"dsn:{path2},sparse={maps}")


def test_zoom_crop_keeps_apparent_size_and_depth_consistent():
    from dsnvo.depth.train.loop import zoom_crop

    h, w = 96, 320
    K = (185.0, 185.0, 160.0, 48.0)
    depth = np.tile(np.linspace(5, 50, w, dtype=np.float32), (h, 1))
    rgb = np.random.default_rng(0).random((h, w, 3)).astype(np.float32)
    r2, d2, K2 = zoom_crop(rgb, depth, K, 1.25, np.random.default_rng(1))
    assert r2.shape == rgb.shape and d2.shape == depth.shape
    assert K2[0] == pytest.approx(185.0 * 1.25)
    # depth / zoom: what a camera with the training focal length would see at that apparent size
    assert d2.max() <= depth.max() / 1.25 + 1e-4 and d2.min() >= depth.min() / 1.25 - 1e-4
    assert abs(K2[3] - 48.0) <= 0.02 * h + 1  # horizon row kept


def test_trained_on_note(tmp_path):
    from dsnvo.depth.providers import trained_overlap

    class P:
        meta = {"trained_on": [{"root": str(tmp_path), "seq": "r26a", "frames": [0, 151]}]}

    assert "not held-out" in trained_overlap(P(), tmp_path, "r26a")
    assert trained_overlap(P(), tmp_path, "r26a", (151, 189)) is None
    assert "same recording" in trained_overlap(P(), tmp_path / "other", "r26a")
    assert trained_overlap(P(), tmp_path, "07") is None


def test_range_calibration_undoes_a_range_compression_measured_on_its_fitting_data():
    from dsnvo.depth.net.calibration import apply_range_calibration, fit_range_calibration
    from dsnvo.depth.eval.metrics import range_bins

    rng = np.random.default_rng(0)
    gt = np.exp(rng.uniform(np.log(2.0), np.log(80.0), 200000))
    pred = 2.0 * (gt / 2.0) ** 0.8 * np.exp(rng.normal(0, 0.05, gt.size))  # right at 2 m, x0.48 at 80 m
    cal = fit_range_calibration(pred, gt)
    before = [b["ratio"] for b in range_bins(pred[None], gt[None], crop="none")]
    after = [b["ratio"] for b in range_bins(apply_range_calibration(pred, cal)[None], gt[None], crop="none")]
    assert before[-1] < 0.6
    assert all(abs(r - 1.0) < 0.03 for r in after), after
    assert np.all(np.diff(cal["log_pred"]) > 0)  # monotone knots
    assert apply_range_calibration(pred, None) is pred


def test_validator_keeps_the_best_model_across_a_resume(tmp_path):
    from dsnvo.depth.train.loop import TrainOptions, Validator

    path = tmp_path / "val.csv"
    path.write_text("step,val_abs_rel,val_d1,val_nll,lidar_abs_rel,lidar_d1,lidar_ratio_0_10,lidar_ratio_10_20,"
                    "lidar_ratio_20_40,lidar_ratio_40_80\n100,0.30,0.5,,,,,,,\n200,0.21,0.6,,,,,,,\n300,0.25,0.6,,,,,,,\n")
    v = Validator(TrainOptions(data="", out=str(tmp_path)), [], path, resume=True)
    assert v.best == {"step": 200, "val_abs_rel": 0.21, "val_d1": 0.6}
    assert Validator(TrainOptions(data="", out=str(tmp_path)), [], path, resume=False).best is None


def test_calibrate_checkpoint_fits_on_the_requested_split(tmp_path):
    """``dsnvo depth calibrate --fit-on val`` fits on the held-out frames of the stereo-target
    sequence, ``--fit-on train`` on the others; the knots differ and the note says which."""
    from dataclasses import replace

    from dsnvo.cli import main
    from dsnvo.data import synthetic
    from dsnvo.depth.net.checkpoint import read_checkpoint, save_model
    from dsnvo.depth.train.loop import TrainOptions, make_model

    cfg = replace(synthetic.PRESETS["sim00"], path="straight", n_frames=10, width=320, height=96, seed=3)
    name = synthetic.synthesize_sequence(cfg, tmp_path / "root").name
    torch.manual_seed(0)
    model = make_model(TrainOptions(data="", out="", encoder="grasp", decoder_width=32, height=64, width=160))
    ck = tmp_path / "m.pt"
    from dsnvo.depth.net.checkpoint import model_meta

    save_model(ck, model, model_meta(model, (64, 160)))
    knots = {}
    for split in ("train", "val"):
        out = tmp_path / f"cal_{split}.pt"
        rc = main(["depth", "calibrate", "--ckpt", str(ck), "--data", str(tmp_path / "root"), "--seqs", name,
                   "--target", "stereo", "--val-frac", "0.3", "--fit-on", split, "--min-fit-depth", "3", "--out", str(out)])
        assert rc == 0
        cal = read_checkpoint(out)["meta"]["calibration"]
        assert cal["fitted_on"].startswith(f"{split} frames of ") and "7 training + 3 validation" in cal["fitted_on"]
        assert cal["range_m"][0] == 3.0 and np.all(np.diff(cal["log_pred"]) > 0)
        knots[split] = cal["log_pred"]
    assert knots["train"] != knots["val"]
