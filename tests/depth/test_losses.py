"""Losses against direct numpy formulas of the paper's equations, and float64 gradchecks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.core.errors import ConfigError
from dsnvo.depth.train import losses as L


def _data(seed=0, n=(2, 1, 6, 7)):
    g = torch.Generator().manual_seed(seed)
    pred = torch.rand(n, generator=g, dtype=torch.float64) * 30 + 0.5
    target = torch.rand(n, generator=g, dtype=torch.float64) * 30 + 0.5
    mask = torch.rand(n, generator=g) > 0.3
    return pred, target, mask


def _np(pred, target, mask):
    m = mask.numpy()
    y, t = pred.detach().numpy()[m], target.numpy()[m]
    return y, t, np.log(y) - np.log(t)


def ref_huber(h, kappa=5.0):
    g = np.abs(h).max() / kappa
    return np.mean([abs(x) if abs(x) >= g else (x * x + g * g) / (2 * g) for x in h])


def ref_berhu(h, kappa=5.0):
    g = np.abs(h).max() / kappa
    return np.mean([abs(x) if abs(x) <= g else (x * x + g * g) / (2 * g) for x in h])


REFS = {
    "silog": lambda y, t, h: np.sum(h**2) / h.size - 0.85 * np.sum(h) ** 2 / h.size**2,
    "silog+": lambda y, t, h: 10.0 * np.sqrt(np.mean(h**2) - np.mean(h) ** 2 + 0.15 * np.mean(h) ** 2),
    "huber": lambda y, t, h: ref_huber(h),
    "berhu": lambda y, t, h: ref_berhu(h),
    "l1": lambda y, t, h: np.mean(np.abs(h)),
    "l2": lambda y, t, h: np.mean(h**2),
    "l1+": lambda y, t, h: np.sum(np.abs(h)),
    "l2+": lambda y, t, h: np.sum(h**2),
    "charbonnier": lambda y, t, h: np.mean((h**2 + 1e-6) ** 0.45),
    "logcosh": lambda y, t, h: np.sum(np.log(np.cosh(y - t))),
}


@pytest.mark.parametrize("name", list(REFS))
def test_loss_matches_numpy_formula(name):
    pred, target, mask = _data()
    got = float(L.get_loss(name)(pred, target, mask))
    want = REFS[name](*_np(pred, target, mask))
    assert got == pytest.approx(want, rel=1e-9)


def test_masked_pixels_do_not_count():
    pred, target, mask = _data(1)
    pred2 = pred.clone()
    pred2[~mask] = 1e4  # garbage outside the mask
    for name in L.LOSSES:
        assert float(L.get_loss(name)(pred, target, mask)) == pytest.approx(float(L.get_loss(name)(pred2, target, mask)))


def test_losses_vanish_at_the_answer_and_silog_ignores_scale():
    _, target, mask = _data(2)
    for name in ("l1", "l2", "huber", "berhu", "logcosh"):
        assert float(L.get_loss(name)(target.clone(), target, mask)) == pytest.approx(0.0, abs=1e-12)
    # SILog with lambda = 1 is exactly scale invariant; with 0.85 it is not
    assert float(L.silog(2.0 * target, target, mask, lam=1.0)) == pytest.approx(0.0, abs=1e-12)
    assert float(L.silog(2.0 * target, target, mask)) > 0.01


def test_attention_loss_matches_formula():
    pred, target, mask = _data(3)
    y, t, h = _np(pred, target, mask)
    for beta in (1.0, 10.0):
        gamma = np.log(t) / np.log(t).max()
        a, b = np.log(beta * y), np.log(beta * t)
        eps = 1.0 - np.minimum(a, b) / np.maximum(a, b)
        want = np.sum((gamma + eps) * np.abs(h))
        got = float(L.get_loss("l1", attention=True, beta=beta)(pred, target, mask))
        assert got == pytest.approx(want, rel=1e-9)
    with pytest.raises(ConfigError):
        L.attention_loss(pred, target, mask, base="silog")


@pytest.mark.parametrize("name", list(L.LOSSES) + ["attention-berhu"])
def test_gradcheck_float64(name):
    pred, target, mask = _data(4, (1, 1, 4, 5))
    fn = L.get_loss("berhu", attention=True) if name == "attention-berhu" else L.get_loss(name)
    p = pred.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: fn(x, target, mask), (p,), eps=1e-6, atol=1e-5)


def test_unknown_loss():
    with pytest.raises(ConfigError, match="valid"):
        L.get_loss("mse")


def test_range_balanced_silog_weights_rare_far_pixels_up():
    from dsnvo.depth.train.losses import get_loss, range_weights

    # 90 % of the pixels at 5 m, 10 % at 60 m: square-root balancing gives the far ones 3x the near weight
    t = torch.cat([torch.full((900,), 5.0), torch.full((100,), 60.0)]).view(1, 1, 10, 100)
    m = t > 0
    w = range_weights(t, m)
    assert float(w.mean()) == pytest.approx(1.0)
    assert float(w[900:].mean() / w[:900].mean()) == pytest.approx(3.0, rel=1e-5)
    # a uniform relative error is scored the same either way; an error on the far pixels only costs more balanced
    f = get_loss("silog+rb")
    assert float(f(t * 0.9, t, m)) == pytest.approx(float(get_loss("silog+")(t * 0.9, t, m)), rel=1e-5)
    far_short = t.clone()
    far_short[..., 9, :] *= 0.7
    assert float(f(far_short, t, m)) > 1.3 * float(get_loss("silog+")(far_short, t, m))


def test_silog_lambda_sets_the_weight_of_a_scale_error():
    """A prediction twice the target everywhere: silog+ gives theta sqrt(1 - lambda) log 2."""
    import math

    from dsnvo.depth.train.config import TrainOptions

    get_loss = L.get_loss

    t = torch.rand(2, 1, 8, 8) * 20 + 1
    m = torch.ones_like(t)
    for name in ("silog+", "silog+rb"):
        assert float(get_loss(name)(2 * t, t, m)) == pytest.approx(10 * math.sqrt(0.15) * math.log(2), rel=1e-4)
        assert float(get_loss(name, lam=0.0)(2 * t, t, m)) == pytest.approx(10 * math.log(2), rel=1e-4)
        assert float(get_loss(name, lam=1.0)(2 * t, t, m)) == pytest.approx(0.0, abs=0.01)
    assert float(get_loss("l1", lam=0.0)(2 * t, t, m)) == pytest.approx(math.log(2), rel=1e-4)  # no lambda: unchanged
    with pytest.raises(ConfigError, match="silog-lambda"):
        TrainOptions(data="x", out="y", silog_lambda=1.5).check()
