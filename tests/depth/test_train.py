"""Training: a short run lowers the loss; interrupted runs resume exactly; the CLI writes checkpoints and logs."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
import torch

from dsnvo.depth.train import loop as T
from dsnvo.depth.net.checkpoint import load_checkpoint
from dsnvo.depth.train.losses import get_loss


def _samples(synth_frames, h=64, w=128):
    frames, cam = synth_frames
    c = cam.resized(w, h)
    out = []
    for fr in frames:
        g = cv2.resize(fr.image, (w, h), interpolation=cv2.INTER_AREA)
        d = cv2.resize(fr.depth_gt.depth, (w, h), interpolation=cv2.INTER_NEAREST)
        out.append(T.Sample(np.repeat(g[..., None], 3, 2), d, (c.fx, c.fy, c.cx, c.cy)))
    return out


def test_fifty_steps_lower_the_loss(synth_frames):
    torch.manual_seed(0)
    samples = _samples(synth_frames)
    cfg = T.TrainOptions(data="mem", out="unused", encoder="grasp", decoder_width=32, loss="berhu", lr=2e-3, height=64, width=128, batch_size=2)
    model = T.make_model(cfg)
    opt, sched = T.make_optimizer(model, cfg, 50)
    loss_fn = get_loss(cfg.loss)
    fixed = T.make_batch(samples, cfg, np.random.default_rng(0), train=False)

    def eval_loss():
        model.eval()
        with torch.no_grad():
            return float(T.compute_loss(model, fixed, cfg, loss_fn)[0])

    before = eval_loss()
    for step in range(50):
        rng = np.random.default_rng([1, step])
        idx = rng.choice(len(samples), 2, replace=False)
        T.train_step(model, opt, sched, T.make_batch([samples[i] for i in idx], cfg, rng), cfg, loss_fn)
    after = eval_loss()
    assert after < 0.75 * before, (before, after)
    assert opt.param_groups[0]["lr"] == pytest.approx(0.0)  # polynomial decay reached the end


def test_augmentation_keeps_geometry_consistent():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
    depth = np.tile(np.linspace(1, 50, 96, dtype=np.float32), (64, 1))
    s = T.Sample(rgb, depth, (80.0, 80.0, 30.0, 31.5))
    flips = 0
    for k in range(40):
        a = T.augment(s, np.random.default_rng(k))
        assert a.rgb.shape == (64, 96, 3) and 0.0 <= a.rgb.min() and a.rgb.max() <= 1.0
        if a.K[2] != 30.0:
            flips += 1
            assert a.K[2] == pytest.approx(95 - 30.0)
            assert a.depth[32, 5] > a.depth[32, 90]  # the depth ramp was mirrored with the image
    assert 10 < flips < 30


def test_gamma_and_wider_brightness_augmentation_change_only_the_image_and_default_draws_are_kept():
    """``aug_gamma`` / ``aug_brightness``: photometric changes of the image over a wider range,
    geometry and depth untouched (a constant grey image: the paper's gain and colour alone reach
    0.38-0.63); the defaults give the paper's augmentation draw for draw."""
    rgb = np.full((32, 48, 3), 128, np.uint8)
    depth = np.full((32, 48), 10.0, np.float32)
    s = T.Sample(rgb, depth, (40.0, 40.0, 23.5, 15.5))
    means, gammas = [], 0
    for k in range(60):
        base = T.augment(s, np.random.default_rng(k))
        a = T.augment(s, np.random.default_rng(k), brightness=1.6, gamma=1.6)
        assert np.array_equal(a.depth, base.depth) and a.K == base.K
        means.append(float(a.rgb[16, 24].mean()))
        gammas += not np.allclose(a.rgb, base.rgb)
        dflt = T.augment(s, np.random.default_rng(k), brightness=1.25, gamma=1.0)
        assert np.array_equal(dflt.rgb, base.rgb)
    assert 0.0 < min(means) and max(means) <= 1.0
    assert min(means) < 0.36 and max(means) > 0.62  # wider than the paper's 0.75-1.25 alone (0.38-0.63)
    assert gammas > 20
    cfg = T.TrainOptions(data="mem", out="unused", aug_gamma=0.5)
    with pytest.raises(Exception, match="aug-gamma"):
        cfg.check()


def _args(root, out, resume=False):
    """Parsed ``dsnvo train`` arguments of the resume test (defaults from the parser, i.e. TrainOptions)."""
    from dsnvo.cli import build_parser

    argv = ["train", "--data", str(root), "--dataset", "kitti-depth", "--encoder", "grasp", "--decoder-width", "32",
            "--loss", "berhu", "--epochs", "10", "--batch-size", "2", "--lr", "1e-3", "--height", "64", "--width", "192",
            "--max-steps", "4", "--seed", "5", "--threads", "1", "--save-every", "2", "--out", str(out), "--quiet"]
    return build_parser().parse_args(argv + (["--resume"] if resume else []))


def test_interrupted_training_resumes_exactly_and_cli_writes_outputs(data_root, tmp_path, monkeypatch):
    root = data_root / "kitti_depth_samples"
    if not (root / "test_annotations.json").exists():
        pytest.skip(f"KITTI depth samples not found under {root}")
    from dsnvo.cli import main
    from dsnvo.cli.depth import train_cli

    # reference: 4 uninterrupted steps through the CLI
    rc = main(["train", "--data", str(root), "--dataset", "kitti-depth", "--encoder", "grasp", "--decoder-width", "32",
               "--loss", "berhu", "--epochs", "10", "--batch-size", "2", "--lr", "1e-3", "--height", "64", "--width", "192",
               "--max-steps", "4", "--seed", "5", "--threads", "1", "--save-every", "2", "--out", str(tmp_path / "a"), "--quiet"])
    assert rc == 0
    ref, meta = load_checkpoint(tmp_path / "a" / "model.pt")
    assert meta["input_size"] == [64, 192] and meta["seed"] == 5 and "train" in meta["command"]
    rows = list(csv.DictReader(open(tmp_path / "a" / "log.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4] and all(float(r["loss"]) > 0 for r in rows)

    # interrupted after step 2 (checkpoint at step 2), then resumed
    real_step = T.train_step
    calls = {"n": 0}

    def interrupting(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real_step(*a, **k)

    monkeypatch.setattr(T, "train_step", interrupting)
    with pytest.raises(KeyboardInterrupt):
        train_cli(_args(root, tmp_path / "b"))
    monkeypatch.setattr(T, "train_step", real_step)
    assert torch.load(tmp_path / "b" / "last.pt", weights_only=True)["step"] == 2
    train_cli(_args(root, tmp_path / "b", resume=True))
    got, _ = load_checkpoint(tmp_path / "b" / "model.pt")
    for (k, a), (_, b) in zip(ref.state_dict().items(), got.state_dict().items()):
        assert torch.equal(a, b), k
    rows = list(csv.DictReader(open(tmp_path / "b" / "log.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]


def test_normals_and_sparse_training_step(synth_frames):
    samples = _samples(synth_frames)
    cfg = T.TrainOptions(data="mem", out="unused", encoder="grasp", decoder_width=32, normals=True, sparse_input=100, height=64, width=128)
    model = T.make_model(cfg)
    opt, sched = T.make_optimizer(model, cfg, 10)
    batch = T.make_batch(samples[:2], cfg, np.random.default_rng(0))
    assert 30 < int((batch["sparse"] > 0).sum()) < 400 and batch["normals_mask"].any()
    loss, depth = T.train_step(model, opt, sched, batch, cfg, get_loss("silog+"))
    assert np.isfinite(loss) and depth.shape == (2, 1, 64, 128)


def test_right_view_sample_has_the_right_images_depth():
    """``--right-images``: the right image's SGBM depth from the mirrored, swapped pair agrees
    with the right camera's rendered depth (synthetic stereo street, exact ground truth)."""
    from dsnvo.core.lie import SE3
    from dsnvo.core.types import Frame
    from dsnvo.data.synthetic import StreetWorld, SynthOptions, camera_path, synth_camera
    from dsnvo.depth.providers import StereoProvider
    from dsnvo.depth.train.samples import right_view_sample
    from dsnvo.depth.train.config import TrainOptions

    cfg = SynthOptions(path="straight", n_frames=3, width=640, height=192, seed=0)
    poses = camera_path(cfg)
    world = StreetWorld(cfg, poses)
    cam = synth_camera(cfg)
    assert cam.baseline > 0
    left, right, _ = world.render_stereo(poses[1], cam)
    _, depth_right = world.render(poses[1] @ SE3(t=[cam.baseline, 0.0, 0.0]), cam)
    tc = TrainOptions(data="-", out="-", height=192, width=640, right_images=True)
    smp = right_view_sample(Frame(1, 0.1, left, right=right), cam, StereoProvider(max_depth=80.0), tc)
    assert smp.right_view and smp.K == (cam.fx, cam.fy, cam.cx, cam.cy)
    assert np.array_equal(smp.rgb[..., 0], right)
    ok = (smp.depth > 0) & (depth_right > 0)
    assert ok.mean() > 0.2  # SGBM keeps a good part of the textured street
    ratio = smp.depth[ok] / depth_right[ok]
    # measured: 53 % kept, median 1.001, 94 % of the kept pixels within 10 % (90 % within 6.9 %)
    assert abs(np.median(ratio) - 1.0) < 0.01
    assert np.mean(np.abs(ratio - 1.0) < 0.1) > 0.85
