"""Stereo photometric self-supervision: the reconstruction error is lowest at the true depth,
before and after the augmentation (flip, rotation, zoom turn the pair geometry with the image),
and ``--photometric`` adds a term that trains."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.depth.train import loop as T
from dsnvo.depth.train.losses import get_loss
from dsnvo.depth.train.photometric import stereo_photometric_loss


@pytest.fixture(scope="module")
def street_pair():
    """A rendered synthetic stereo pair of the street (320x96) with the left camera's exact depth."""
    from dsnvo.data.synthetic import StreetWorld, SynthOptions, camera_path, synth_camera
    from dsnvo.depth.train.samples import Sample, with_pair
    from dsnvo.depth.train.config import TrainOptions

    cfg = SynthOptions(path="straight", n_frames=3, width=640, height=192, seed=0)
    poses = camera_path(cfg)
    world = StreetWorld(cfg, poses)
    cam = synth_camera(cfg)
    left, right, _ = world.render_stereo(poses[1], cam)
    _, depth = world.render(poses[1], cam)
    import cv2

    h, w = 96, 320
    c = cam.resized(w, h)
    rgb = np.repeat(cv2.resize(left, (w, h), interpolation=cv2.INTER_AREA)[..., None], 3, 2)
    d = cv2.resize(depth.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    d = np.where(d > 0, d, 200.0).astype(np.float32)  # sky: far away (no disparity)
    tc = TrainOptions(data="-", out="-", height=h, width=w, photometric=1.0)
    pair = np.repeat(cv2.resize(right, (w, h), interpolation=cv2.INTER_AREA)[..., None], 3, 2)
    return with_pair(Sample(rgb, d, (c.fx, c.fy, c.cx, c.cy)), pair, cam.baseline, (-1.0, 0.0)), tc


def _loss(sample, depth_scale: float) -> float:
    b = T.make_batch([sample], T.TrainOptions(data="-", out="-"), np.random.default_rng(0), train=False)
    d = torch.from_numpy(np.ascontiguousarray(sample.depth))[None, None] * depth_scale
    return float(stereo_photometric_loss(d, b["image"], b["pair"], b["pair_shift"], b["has_pair"], smooth_weight=0.0))


def test_reconstruction_error_is_lowest_at_the_true_depth(street_pair):
    smp, _ = street_pair
    losses = {s: _loss(smp, s) for s in (0.6, 0.8, 1.0, 1.25, 1.6)}
    assert min(losses, key=losses.get) == 1.0, losses
    assert losses[0.6] > 1.3 * losses[1.0] and losses[1.6] > 1.1 * losses[1.0], losses
    # the wrong direction (a right image's pair geometry) reconstructs worse than the true depth does
    wrong = T.Sample(smp.rgb, smp.depth, smp.K, pair=smp.pair, pair_fb=smp.pair_fb, pair_dir=(1.0, 0.0))
    assert _loss(wrong, 1.0) > 1.3 * losses[1.0]


def test_augmentation_keeps_the_pair_geometry(street_pair):
    """After flip / rotation / zoom the augmented label depth still reconstructs the image best."""
    smp, _ = street_pair
    flipped = 0
    for k in range(12):
        a = T.augment(smp, np.random.default_rng(k), zoom=1.25)
        assert a.pair is not None and a.pair.shape == a.rgb.shape and abs(np.hypot(*a.pair_dir) - 1) < 1e-9
        flipped += a.pair_dir[0] > 0
        a = T.Sample(a.rgb, np.where(a.depth > 0, a.depth, 200.0).astype(np.float32), a.K, pair=a.pair,
                     pair_fb=a.pair_fb, pair_dir=a.pair_dir)
        at_true, too_near = _loss(a, 1.0), _loss(a, 0.7)
        assert at_true < too_near, (k, a.pair_dir, at_true, too_near)
    assert 0 < flipped < 12  # both the flipped and the unflipped geometry were checked


def test_photometric_term_takes_part_in_training(street_pair):
    smp, tc = street_pair
    torch.manual_seed(0)
    cfg = T.TrainOptions(data="mem", out="unused", encoder="grasp", decoder_width=32, height=96, width=320,
                        batch_size=2, lr=1e-3, photometric=1.0)
    model = T.make_model(cfg)
    batch = T.make_batch([smp, smp], cfg, np.random.default_rng(0), train=False)
    assert batch["has_pair"].all() and batch["pair_shift"][0, 0] < 0
    loss_fn = get_loss("silog+")
    with torch.no_grad():
        with_photo = float(T.compute_loss(model, batch, cfg, loss_fn)[0])
        cfg.photometric = 0.0
        without = float(T.compute_loss(model, batch, cfg, loss_fn)[0])
    assert with_photo > without + 1e-4
    cfg.photometric = 1.0
    opt, sched = T.make_optimizer(model, cfg, 30)
    first = None
    for step in range(30):
        loss, _ = T.train_step(model, opt, sched, T.make_batch([smp, smp], cfg, np.random.default_rng(step)), cfg, loss_fn)
        first = loss if first is None else first
    model.eval()
    with torch.no_grad():
        after = float(T.compute_loss(model, batch, cfg, loss_fn)[0])
    assert np.isfinite(after) and after < with_photo
