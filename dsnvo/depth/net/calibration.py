"""Range calibration of a depth network: undo a range-dependent bias measured on its training frames.

A network trained on few far pixels regresses them towards the common near
range: its median prediction at 60 m true depth may be 40 m while it is right
at 6 m. :func:`fit_range_calibration` measures that curve on frames the network
was *trained* on (never on evaluation frames): per bin of true log-depth, the
median predicted log-depth ``m_k``; the calibration is the monotone
piecewise-linear map ``m_k -> t_k`` (``t_k`` = median true log-depth of the bin)
in log space, identity-sloped beyond the end knots. Because the map is monotone,
after it the median pred/true of each bin is ~1 on the fitting data; on other
data it corrects what is systematic in the bias (held-out figures in
``docs/models.md``).

The knots live in the checkpoint (``meta["calibration"]``) and
:class:`dsnvo.depth.providers.DSNProvider` applies them to the network's output
at its input size, before the focal-length correction.
:func:`dsnvo.depth.train.loop.calibrate_checkpoint` fits it on a checkpoint's frames.
"""

from __future__ import annotations

import numpy as np


def fit_range_calibration(pred: np.ndarray, gt: np.ndarray, lo: float = 2.0, hi: float = 80.0, bins: int = 12,
                          min_pixels: int = 200) -> dict:
    """Knots ``{"log_pred": [...], "log_true": [...]}`` from matched 1-D arrays of depth (metres)."""
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    ok = np.isfinite(pred) & np.isfinite(gt) & (pred > 0) & (gt > lo) & (gt <= hi)
    lp, lt = np.log(pred[ok]), np.log(gt[ok])
    edges = np.linspace(np.log(lo), np.log(hi), bins + 1)
    xs, ys = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (lt > a) & (lt <= b)
        if sel.sum() < min_pixels:
            continue
        xs.append(float(np.median(lp[sel])))
        ys.append(float(np.median(lt[sel])))
    if len(xs) < 2:
        raise ValueError("too few valid pixels to fit a range calibration")
    xs = np.maximum.accumulate(np.array(xs))  # monotone: a farther true bin never maps to a nearer prediction
    keep = np.concatenate([[True], np.diff(xs) > 1e-4])
    return {"log_pred": xs[keep].tolist(), "log_true": np.array(ys)[keep].tolist(), "range_m": [lo, hi]}


def apply_range_calibration(depth: np.ndarray, cal: dict | None) -> np.ndarray:
    """Depth (metres) through the calibration knots (identity when ``cal`` is None)."""
    if not cal:
        return depth
    x = np.asarray(cal["log_pred"], np.float64)
    y = np.asarray(cal["log_true"], np.float64)
    d = np.asarray(depth, np.float64)
    out = np.zeros_like(d)
    ok = d > 0
    ld = np.log(d[ok])
    mid = np.interp(ld, x, y)
    # beyond the end knots: keep the end offsets (slope 1 in log space, i.e. a constant factor)
    mid = np.where(ld < x[0], ld + (y[0] - x[0]), mid)
    mid = np.where(ld > x[-1], ld + (y[-1] - x[-1]), mid)
    out[ok] = np.exp(mid)
    return out.astype(np.float32)
