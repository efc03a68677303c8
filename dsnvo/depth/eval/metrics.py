"""Depth metrics (paper section "Evaluation Metrics", Eqs. eei-rmselog), numpy only.

All metrics are computed over ``T``, the ground-truth pixels that are valid
(finite, > ``MIN_DEPTH``), inside the crop and at most ``cap`` metres away;
predictions are clipped to ``[MIN_DEPTH, cap]`` as in the standard KITTI protocol.

* ``silog``: KITTI-benchmark scale-invariant log error,
  ``100 * sqrt(mean(h^2) - mean(h)^2)``, ``h = log y - log y*`` (the convention of
  the paper's tables, e.g. 13.776 for Model 1; Eq. eei of the paper prints a
  variant with a 1/2 factor, whose values would not match its own tables).
* ``abs_rel`` (Eq. dra), ``sq_rel`` (Eq. drq), ``rmse`` (Eq. rmselin),
  ``rmse_log`` (Eq. rmselog), ``log10`` (Eq. log10), ``mae`` (Eq. ema),
  ``d1``/``d2``/``d3`` (Eq. limite, fraction with ``max(y/y*, y*/y) < 1.25^k``).
"""

from __future__ import annotations

import numpy as np

MIN_DEPTH = 1e-3
METRIC_NAMES = ("silog", "abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "mae", "d1", "d2", "d3")


def crop_mask(height: int, width: int, crop: str = "garg") -> np.ndarray:
    """Boolean (H, W) evaluation crop.

    ``garg``: Garg et al. 2016 central crop, rows ``[0.40810811 H, 0.99189189 H)``,
    cols ``[0.03594771 W, 0.96405229 W)``; ``eigen``: Eigen et al. 2014 NYU crop,
    rows 45:471, cols 41:601 of 480x640, scaled to the image size; ``none``.
    """
    m = np.zeros((height, width), bool)
    if crop == "garg":
        m[int(0.40810811 * height) : int(0.99189189 * height), int(0.03594771 * width) : int(0.96405229 * width)] = True
    elif crop == "eigen":
        m[int(45 / 480 * height) : int(471 / 480 * height), int(41 / 640 * width) : int(601 / 640 * width)] = True
    elif crop == "none":
        m[:] = True
    else:
        from dsnvo.core.errors import ConfigError

        raise ConfigError(f"unknown crop {crop!r}; valid: garg, eigen, none")
    return m


def eval_mask(gt: np.ndarray, cap: float = 80.0, crop: str = "garg") -> np.ndarray:
    """Pixels of ``gt`` (H, W) metres that enter the metrics."""
    gt = np.asarray(gt)
    return np.isfinite(gt) & (gt > MIN_DEPTH) & (gt <= cap) & crop_mask(*gt.shape, crop)


def depth_errors(pred: np.ndarray, gt: np.ndarray) -> dict:
    """Metrics between 1-D arrays of predicted and ground-truth depth (metres, all > 0)."""
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if pred.size == 0:
        return {k: float("nan") for k in METRIC_NAMES} | {"n": 0}
    ratio = np.maximum(pred / gt, gt / pred)
    h = np.log(pred) - np.log(gt)
    diff = pred - gt
    return {
        "silog": float(100.0 * np.sqrt(max(np.mean(h**2) - np.mean(h) ** 2, 0.0))),
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean(h**2))),
        "log10": float(np.mean(np.abs(np.log10(pred) - np.log10(gt)))),
        "mae": float(np.mean(np.abs(diff))),
        "d1": float(np.mean(ratio < 1.25)),
        "d2": float(np.mean(ratio < 1.25**2)),
        "d3": float(np.mean(ratio < 1.25**3)),
        "n": int(pred.size),
    }


def compute_metrics(pred: np.ndarray, gt: np.ndarray, cap: float = 80.0, crop: str = "garg") -> dict:
    """Metrics of a predicted depth image against ground truth of the same (H, W) shape.

    Metrics use the evaluated ground-truth pixels where the prediction is valid
    (> 0, finite); ``coverage`` is the fraction of evaluated pixels that have a
    prediction, so semi-dense providers (``stereo``) are scored on what they
    predict and their density is reported next to it.
    """
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if pred.shape != gt.shape:
        from dsnvo.core.errors import EvalError

        raise EvalError(f"prediction shape {pred.shape} != ground truth shape {gt.shape}")
    m = eval_mask(gt, cap, crop)
    p = pred[m]
    have = np.isfinite(p) & (p > 0)
    out = depth_errors(np.clip(p[have], MIN_DEPTH, cap), gt[m][have])
    out["coverage"] = float(have.mean()) if have.size else float("nan")
    return out


def aggregate(per_frame: list[dict]) -> dict:
    """Mean of each metric over frames (the usual per-image averaging)."""
    if not per_frame:
        return {k: float("nan") for k in METRIC_NAMES}
    keys = [k for k in per_frame[0] if k != "n"]
    out = {k: float(np.nanmean([f[k] for f in per_frame])) for k in keys}
    out["n"] = int(sum(f.get("n", 0) for f in per_frame))
    out["frames"] = len(per_frame)
    return out


#: range bins (metres) of :func:`range_bins`, the ranges a driving VO's features live in
RANGE_BINS = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0))


def range_bins(pred: np.ndarray, gt: np.ndarray, cap: float = 80.0, crop: str = "garg", bins=RANGE_BINS,
               mask: np.ndarray | None = None) -> list[dict]:
    """Error and signed bias per ground-truth range bin.

    For each ``(lo, hi]`` bin of ground-truth depth: ``n`` pixels, ``ratio`` =
    median of pred/true (1.0 = unbiased; < 1 = too near), ``abs_rel`` and ``d1``.
    ``mask`` (H, W) restricts the pixels further (e.g. to the front end's corners).
    """
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    m = eval_mask(gt, cap, crop) & np.isfinite(pred) & (pred > 0)
    if mask is not None:
        m &= np.asarray(mask, bool)
    p, g = np.clip(pred[m], MIN_DEPTH, cap), gt[m]
    out = []
    for lo, hi in bins:
        sel = (g > lo) & (g <= hi)
        r = p[sel] / g[sel]
        out.append({
            "lo": float(lo), "hi": float(hi), "n": int(sel.sum()),
            "ratio": float(np.median(r)) if r.size else float("nan"),
            "abs_rel": float(np.mean(np.abs(r - 1.0))) if r.size else float("nan"),
            "d1": float(np.mean(np.maximum(r, 1.0 / r) < 1.25)) if r.size else float("nan"),
        })
    return out


def pool_range_bins(per_frame: list[list[dict]]) -> list[dict]:
    """Combine per-frame :func:`range_bins` results: pixel-weighted abs_rel / d1, n-weighted median ratio."""
    if not per_frame:
        return []
    out = []
    for j, first in enumerate(per_frame[0]):
        rows = [f[j] for f in per_frame if f[j]["n"] > 0]
        n = sum(r["n"] for r in rows)
        if not n:
            out.append(dict(first, n=0))
            continue
        w = np.array([r["n"] for r in rows], float)
        ratios = np.array([r["ratio"] for r in rows])
        order = np.argsort(ratios)
        cum = np.cumsum(w[order])
        med = float(ratios[order][np.searchsorted(cum, 0.5 * cum[-1])])
        out.append({"lo": first["lo"], "hi": first["hi"], "n": int(n), "ratio": med,
                    "abs_rel": float(np.sum(w * [r["abs_rel"] for r in rows]) / n),
                    "d1": float(np.sum(w * [r["d1"] for r in rows]) / n)})
    return out
