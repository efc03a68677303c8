"""Headless evaluation plots (matplotlib Agg): trajectories, scale drift, error over distance.

The output format follows the file extension (``.png``, ``.pdf``, ``.svg``);
parent directories are created. Every function returns the written path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsnvo.core.errors import EvalError
from dsnvo.core.types import Trajectory

_FORMATS = (".png", ".pdf", ".svg")


def _figure(**kw):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt, plt.figure(**kw)


def _save(plt, fig, out_path) -> Path:
    out = Path(out_path)
    if out.suffix.lower() not in _FORMATS:
        plt.close(fig)
        raise EvalError(f"{out}: plot format must be one of {', '.join(_FORMATS)} (by file extension)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_trajectories(gt: Trajectory, estimates: dict[str, Trajectory], out_path, title: str | None = None) -> Path:
    """Top-down x-z view (KITTI camera frame: x right, z forward) of GT and estimates.

    Ground truth is a dashed black line, each estimate a coloured line with its
    dict key in the legend; the start is marked. Estimates are drawn as given:
    align them first (e.g. :func:`dsnvo.eval.metrics.align_trajectory`) for a
    monocular run. Axes in metres with equal aspect.
    """
    plt, fig = _figure(figsize=(6.4, 6.0))
    ax = fig.add_subplot(111)
    p = gt.positions
    ax.plot(p[:, 0], p[:, 2], "k--", lw=1.2, label="ground truth", zorder=3)
    ax.plot(p[:1, 0], p[:1, 2], "ko", ms=5)
    for name, est in estimates.items():
        q = est.positions
        if len(q):
            ax.plot(q[:, 0], q[:, 2], lw=1.2, label=str(name))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    return _save(plt, fig, out_path)


def plot_scale_bars(scales: dict[str, dict[str, float]], out_path, title: str | None = "Scale drift") -> Path:
    """Grouped bar chart of the Sim(3) scale factor per sequence (groups) and method (bars).

    ``scales[seq][method]`` is the whole-run scale (1.0 = correct scale; drawn as
    a dotted reference line), as in the paper's scale-drift figure. Missing or
    ``None`` entries leave a gap.
    """
    seqs = list(scales)
    methods: list[str] = []
    for row in scales.values():
        for m in row:
            if m not in methods:
                methods.append(m)
    if not seqs or not methods:
        raise EvalError("plot_scale_bars: no scales to plot")
    plt, fig = _figure(figsize=(max(4.0, 0.9 * len(seqs) * max(1, len(methods)) ** 0.5 + 2), 3.6))
    ax = fig.add_subplot(111)
    width = 0.8 / len(methods)
    x = np.arange(len(seqs))
    for j, m in enumerate(methods):
        vals = [scales[s].get(m) for s in seqs]
        v = np.array([np.nan if a is None else float(a) for a in vals])
        ax.bar(x - 0.4 + width * (j + 0.5), v, width, label=m)
    ax.axhline(1.0, color="k", ls=":", lw=1)
    ax.set_xticks(x)
    ax.set_xticklabels(seqs)
    ax.set_xlabel("sequence")
    ax.set_ylabel("Sim(3) scale factor")
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize="small")
    return _save(plt, fig, out_path)


def plot_error_over_distance(gt: Trajectory, est: Trajectory, out_path, align: str = "sim3", title: str | None = None) -> Path:
    """Translation error [m] of each pose against distance travelled on the ground truth [m].

    ``est`` is associated to ``gt`` by timestamp and aligned (evo Umeyama,
    ``align`` = sim3 / se3 / none) before the per-pose error
    ``|p_gt - p_est|`` (the APE translation part) is drawn.
    """
    from .metrics import align_trajectory, associate, trajectory_distances

    g, e = associate(gt, est)
    ea, _ = align_trajectory(g, e, align)  # type: ignore[arg-type]
    d = trajectory_distances(g.poses)
    err = np.linalg.norm(g.positions - ea.positions, axis=1)
    plt, fig = _figure(figsize=(6.4, 3.2))
    ax = fig.add_subplot(111)
    ax.plot(d, err, lw=1)
    ax.set_xlabel("distance travelled [m]")
    ax.set_ylabel("translation error [m]")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    return _save(plt, fig, out_path)
