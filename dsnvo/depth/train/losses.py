"""SIDE loss functions (paper section "SIDE Loss Functions"), pure functions.

Every loss takes ``pred`` (predicted depth y, metres), ``target`` (ground truth
y*, metres) and ``mask`` (bool, valid ground-truth pixels) of the same shape and
returns a scalar tensor. Pixels outside ``mask`` are disregarded (the paper:
"pixels without depth information are disregarded by the loss functions").
Logarithms need ``pred > 0``; the DSN's sigmoid output guarantees it, and
:data:`EPS` guards the log otherwise.

Names accepted by :func:`get_loss`: ``silog``, ``silog+``, ``silog+rb`` (range-balanced), ``huber``, ``berhu``,
``l1``, ``l2``, ``l1+``, ``l2+``, ``charbonnier``, ``logcosh``; any of the
pixel-wise ones can be wrapped by the attention loss :func:`attention_loss`
(``get_loss("berhu", attention=True)``).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Callable

import torch

EPS = 1e-6
LossFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def _log_residual(pred, target, mask):
    m = mask.bool()
    return torch.log(pred[m].clamp_min(EPS)) - torch.log(target[m].clamp_min(EPS))


def silog(pred, target, mask, lam: float = 0.85):
    """Scale-invariant error of Eigen et al. (paper Eq. ``eq:silog_original``).

    ``L = 1/N sum h_i^2 - lam/N^2 (sum h_i)^2``, ``h_i = log y_i - log y*_i``, lambda 0.85.
    """
    h = _log_residual(pred, target, mask)
    n = h.numel()
    return (h**2).sum() / n - lam * h.sum() ** 2 / n**2


def silog_plus(pred, target, mask, lam: float = 0.85, theta: float = 10.0):
    """Modified scale-invariant error of Lee et al. (paper Eq. ``silog``).

    ``L = theta sqrt(S)``, ``S = mean(h^2) - mean(h)^2 + (1 - lam) mean(h)^2``,
    lambda 0.85, theta 10.
    """
    h = _log_residual(pred, target, mask)
    mean = h.mean()
    s = (h**2).mean() - mean**2 + (1.0 - lam) * mean**2
    return theta * torch.sqrt(s.clamp_min(1e-12))


def laplace_nll(pred, log_b, target, mask):
    """Negative log-likelihood of the log-depth error under a Laplace distribution.

    ``r = |log y - log y*|`` with the depth detached (the uncertainty head learns
    how wrong the depth is, it does not move the depth), ``b = exp(log_b)``:
    ``NLL = mean(r / b + log b) + log 2``. Minimised by ``b = E|r|``, so ``b``
    is a calibrated per-pixel scale of the relative depth error.
    """
    m = mask.bool()
    r = (torch.log(pred.detach()[m].clamp_min(EPS)) - torch.log(target[m].clamp_min(EPS))).abs()
    lb = log_b[m]
    return (r * torch.exp(-lb) + lb).mean() + 0.6931471805599453


def range_weights(target, mask, bins: int = 8, lo: float = 1.0, hi: float = 80.0, power: float = 0.5, clip: float = 5.0):
    """Per-pixel weights that balance ground-truth depth ranges within a batch.

    Pixels are binned by ``log(target)`` (``bins`` bins over ``[lo, hi]`` m); a
    pixel's weight is ``(mean count / its bin's count) ** power``, clipped to
    ``[1/clip, clip]`` and normalised to mean 1. Far pixels are rare in driving
    scenes (on a residential drive ~3 % lie at 40-80 m), so an unweighted loss
    regresses them towards the common near range: the far range comes out short.
    """
    m = mask.bool()
    t = target[m].clamp(lo, hi)
    k = ((torch.log(t) - math.log(lo)) / (math.log(hi) - math.log(lo)) * bins).long().clamp(0, bins - 1)
    counts = torch.bincount(k, minlength=bins).float()
    occupied = counts > 0
    mean = counts[occupied].mean()
    w = (mean / counts.clamp_min(1.0))[k] ** power
    w = w.clamp(1.0 / clip, clip)
    return w / w.mean()


def silog_plus_balanced(pred, target, mask, lam: float = 0.85, theta: float = 10.0):
    """:func:`silog_plus` with the range-balancing weights of :func:`range_weights`."""
    h = _log_residual(pred, target, mask)
    w = range_weights(target, mask).detach()
    mean = (w * h).mean()
    s = (w * h**2).mean() - mean**2 + (1.0 - lam) * mean**2
    return theta * torch.sqrt(s.clamp_min(1e-12))


def _threshold(h, kappa):
    # g = max_i |h_i| / kappa; differentiated like the rest of the formula (the
    # gradient reaches the arg-max pixel), so autograd gives the exact gradient of Eq. huber/berhu
    return (h.abs().max() / kappa).clamp_min(1e-12)


def huber_pixels(h, kappa: float = 5.0):
    """Per-pixel Huber penalty of paper Eq. ``huber``: ``|h|`` if ``|h| >= g`` else ``(h^2 + g^2) / 2g``."""
    g = _threshold(h, kappa)
    a = h.abs()
    return torch.where(a >= g, a, (h**2 + g**2) / (2 * g))


def berhu_pixels(h, kappa: float = 5.0):
    """Per-pixel reverse Huber (BerHu) of paper Eq. ``berhu``: ``|h|`` if ``|h| <= g`` else ``(h^2 + g^2) / 2g``."""
    g = _threshold(h, kappa)
    a = h.abs()
    return torch.where(a <= g, a, (h**2 + g**2) / (2 * g))


def huber(pred, target, mask, kappa: float = 5.0):
    """Huber loss, paper Eq. ``huber``, mean over valid pixels, ``h`` log residual, ``g = max|h| / kappa``, kappa 5."""
    return huber_pixels(_log_residual(pred, target, mask), kappa).mean()


def berhu(pred, target, mask, kappa: float = 5.0):
    """BerHu loss, paper Eq. ``berhu``, mean over valid pixels, ``g = max|h| / kappa``, kappa 5."""
    return berhu_pixels(_log_residual(pred, target, mask), kappa).mean()


def l1(pred, target, mask):
    """``L1 = 1/N sum |h_i|`` with log residual ``h`` (paper Eq. ``l1``)."""
    return _log_residual(pred, target, mask).abs().mean()


def l2(pred, target, mask):
    """``L2 = 1/N sum h_i^2`` with log residual ``h`` (paper Eq. ``l2``)."""
    return (_log_residual(pred, target, mask) ** 2).mean()


def l1_plus(pred, target, mask):
    """``L1+ = sum |h_i|``: Eq. ``l1`` summed instead of averaged (paper, end of section "SIDE Loss Functions")."""
    return _log_residual(pred, target, mask).abs().sum()


def l2_plus(pred, target, mask):
    """``L2+ = sum h_i^2``: Eq. ``l2`` summed instead of averaged."""
    return (_log_residual(pred, target, mask) ** 2).sum()


def charbonnier_pixels(h, a: float = 0.45, alpha: float = 1e-3):
    """Per-pixel Charbonnier penalty ``(h^2 + alpha^2)^a`` of residuals ``h`` (any shape, same shape out)."""
    return (h**2 + alpha**2) ** a


def charbonnier(pred, target, mask, a: float = 0.45, alpha: float = 1e-3):
    """Charbonnier penalty ``1/N sum (h_i^2 + alpha^2)^a``, a 0.45, alpha 1e-3 (paper Eq. ``charbo``)."""
    return charbonnier_pixels(_log_residual(pred, target, mask), a, alpha).mean()


def logcosh_pixels(h):
    # log(cosh(h)) = |h| + log1p(exp(-2|h|)) - log 2, stable for large |h|
    """Per-pixel ``log(cosh(h))`` of residuals ``h`` (any shape, same shape out), stable for large ``|h|``."""
    a = h.abs()
    return a + torch.log1p(torch.exp(-2 * a)) - torch.log(torch.tensor(2.0, dtype=h.dtype, device=h.device))


def logcosh(pred, target, mask):
    """Log-cosh ``sum log(cosh(h_i))`` with *linear* residual ``h_i = y_i - y*_i`` (paper Eq. ``logcosh``)."""
    m = mask.bool()
    return logcosh_pixels(pred[m] - target[m]).sum()


#: per-pixel penalties rho(h) used by the attention wrapper, with the residual they use
_PIXELWISE = {
    "l1": (lambda h: h.abs(), "log"),
    "l2": (lambda h: h**2, "log"),
    "l1+": (lambda h: h.abs(), "log"),
    "l2+": (lambda h: h**2, "log"),
    "huber": (huber_pixels, "log"),
    "berhu": (berhu_pixels, "log"),
    "charbonnier": (charbonnier_pixels, "log"),
    "logcosh": (logcosh_pixels, "linear"),
}


def attention_weights(pred, target, mask, beta: float = 1.0):
    """``gamma_i + eps_i`` of paper Eq. ``eqatten`` over valid pixels.

    ``gamma = log y*_i / max_i log y*_i`` and
    ``eps = 1 - min(log beta y_i, log beta y*_i) / max(log beta y_i, log beta y*_i)``.
    """
    m = mask.bool()
    y = pred[m].clamp_min(EPS)
    t = target[m].clamp_min(EPS)
    lt = torch.log(t)
    gamma = lt / lt.max().clamp_min(EPS)
    a, b = torch.log(beta * y), torch.log(beta * t)
    hi = torch.maximum(a, b)
    hi = torch.where(hi.abs() < EPS, torch.full_like(hi, EPS), hi)
    eps = 1.0 - torch.minimum(a, b) / hi
    return gamma + eps


def attention_loss(pred, target, mask, base: str = "berhu", beta: float = 1.0):
    """Attention loss at distant depths of Jiao et al. as modified by the paper (Eq. ``eqatten``).

    ``L_a = sum_i (gamma_i + eps_i) rho(h_i)`` with ``rho`` the per-pixel penalty of
    ``base`` (l1, l2, l1+, l2+, huber, berhu, charbonnier, logcosh); beta = 1
    outdoors, 10 indoors.  The weights are differentiated too (``eps`` depends on
    the prediction), so autograd gives the exact gradient of Eq. eqatten.
    """
    from dsnvo.core.errors import ConfigError

    if base not in _PIXELWISE:
        raise ConfigError(f"attention loss needs a pixel-wise base loss, one of {', '.join(_PIXELWISE)}; got {base!r}")
    rho, kind = _PIXELWISE[base]
    m = mask.bool()
    h = _log_residual(pred, target, mask) if kind == "log" else pred[m] - target[m]
    w = attention_weights(pred, target, mask, beta)
    return (w * rho(h)).sum()


LOSSES: dict[str, LossFn] = {
    "silog": silog,
    "silog+": silog_plus,
    "huber": huber,
    "berhu": berhu,
    "silog+rb": silog_plus_balanced,
    "l1": l1,
    "l2": l2,
    "l1+": l1_plus,
    "l2+": l2_plus,
    "charbonnier": charbonnier,
    "logcosh": logcosh,
}


#: the losses with a scale-invariance weight ``lam``
SCALE_INVARIANT = ("silog", "silog+", "silog+rb")


def get_loss(name: str, attention: bool = False, beta: float = 1.0, lam: float | None = None) -> LossFn:
    """Loss function by name, optionally wrapped by the attention loss ``L_a``; ``lam``
    (None: each loss's default, 0.85) sets lambda of the scale-invariant ones."""
    from dsnvo.core.errors import ConfigError

    key = name.lower()
    if key not in LOSSES:
        raise ConfigError(f"unknown loss {name!r}; valid: {', '.join(LOSSES)}")
    if attention:
        return partial(attention_loss, base=key, beta=beta)
    if lam is not None and key in SCALE_INVARIANT:
        return partial(LOSSES[key], lam=lam)
    return LOSSES[key]
