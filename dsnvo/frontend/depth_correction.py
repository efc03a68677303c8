"""The network's depth corrected online by the VO's own multi-view depth, per range bin.

A depth network compresses range on drives it did not see (near right, far too short):
its prior then starts the seeds and the BA depth terms at the wrong depth, and more so
the farther the point. The map measures that error without ground truth: a map point
observed from several keyframes (triangulated, refined by BA) has a depth in its first
keyframe that the network predicted there too (the point's depth prior). At every
keyframe, :class:`RangeCorrection`

1. takes the active map points observed in at least ``correction_min_obs`` keyframes
   whose prior was made under the current correction (``prior.kf_id`` after the last
   update), and their depth in the prior's keyframe;
2. per range bin of the predicted depth (``correction_edges``, metres), the median of
   ``log(map / predicted)`` over at least ``correction_min_pairs`` points; the bins are
   made relative to the nearest populated one (its ratio is 1, the factor is 1 over the
   whole first bin: the global scale is the
   camera height's, :mod:`.ground_scale`, and a correction of the whole range would feed
   back into the map's scale through the priors);
3. every ``correction_every`` keyframes with at least two populated bins, moves the
   correction's log ratio at each bin centre by ``correction_gain`` times the measured
   residual, clipped to ``correction_max``, made monotone (the corrected depth grows with
   the predicted one) and applied to the depth of later keyframes: the seeds and the
   depth priors made from then on.

The correction is a knot list in the format of the offline range calibration
(:func:`dsnvo.depth.net.calibration.apply_range_calibration`: piecewise linear in log depth,
constant ratio beyond the end knots) and is logged per update for metrics.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.errors import ConfigError

__all__ = ["CorrectionOptions", "RangeCorrection"]


@dataclass
class CorrectionOptions:
    """Online range correction of the network's depth (:mod:`dsnvo.frontend.depth_correction`).

    depth_correction : Correct the network's depth per range bin from the map's own depth.
    correction_edges : Range bins of the predicted depth, metres (edges; the last bin is open-ended).
    correction_min_pairs : Fewest map points in a bin for it to count.
    correction_min_obs : Fewest keyframes observing a point for its depth to count as the map's.
    correction_every : Keyframes between updates.
    correction_gain : Fraction of the measured residual applied per update (damping).
    correction_max : Largest correction factor of a bin (and smallest, inverted).
    correction_relative : The bins relative to the nearest populated one (its factor stays 1: the correction
        changes the depth's shape, not its level); False corrects the level too, towards the map's. The map's
        point depths are not independent of the prior (its seeds start there and search within 2 sigma of
        it): on drive 0009 they put the prior 4-9 % short where the LiDAR puts it 13 % long.
    """

    depth_correction: bool = False
    correction_edges: tuple[float, ...] = (0.0, 8.0, 16.0, 32.0, 64.0)
    correction_min_pairs: int = 15
    correction_min_obs: int = 3
    correction_every: int = 3
    correction_gain: float = 0.5
    correction_max: float = 2.0
    correction_relative: bool = True

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an out-of-range value."""
        e = tuple(self.correction_edges)
        if len(e) < 2 or any(b <= a for a, b in zip(e, e[1:])) or e[0] < 0:
            raise ConfigError(f"frontend.correction_edges must be increasing and >= 0, got {self.correction_edges}")
        if self.correction_min_pairs < 3 or self.correction_min_obs < 2 or self.correction_every < 1:
            raise ConfigError("frontend.correction_min_pairs must be >= 3, correction_min_obs >= 2, correction_every >= 1")
        if not 0 < self.correction_gain <= 1 or not self.correction_max > 1:
            raise ConfigError("frontend.correction_gain must be in (0, 1] and correction_max > 1")


class RangeCorrection:
    """The correction of one run (module docstring): ``apply(depth)``, ``observe(...)`` at keyframes."""

    def __init__(self, options: CorrectionOptions):
        self.o = options
        e = np.asarray(options.correction_edges, float)
        # knots (log depth): the geometric middle of each bin (the open last one up to twice its lower
        # edge), the first bin's at its upper edge, so that the factor is 1 over the whole nearest bin
        lo = np.maximum(e, 1.0)
        hi = np.append(e[1:], e[-1] * 2.0)
        self.x = np.log(np.sqrt(lo * hi))
        self.x[0] = np.log(hi[0])
        self.g = np.zeros(len(e))  #: log correction factor at each bin centre
        self.since = -1  #: keyframe id of the last update: only priors made after it are compared
        self._n = 0
        self.log: list[dict] = []

    @property
    def active(self) -> bool:
        """True once a correction other than the identity has been applied."""
        return bool(np.any(self.g != 0.0))

    def factor(self, depth: np.ndarray) -> np.ndarray:
        """The correction factor for predicted depths ``depth`` (any shape; 1 where depth <= 0)."""
        d = np.asarray(depth, float)
        out = np.ones_like(d)
        ok = d > 0
        if ok.any() and self.active:
            out[ok] = np.exp(np.interp(np.log(d[ok]), self.x, self.g))
        return out

    def bins(self, pred: np.ndarray, true: np.ndarray) -> list[tuple[int, int, float]]:
        """``(bin, count, median log(true / pred))`` of the populated bins of these pairs."""
        e = np.asarray(self.o.correction_edges, float)
        k = np.clip(np.searchsorted(e, pred, side="right") - 1, 0, len(e) - 1)
        r = np.log(true / pred)
        out = []
        for b in range(len(e)):
            m = k == b
            if m.sum() >= self.o.correction_min_pairs:
                out.append((b, int(m.sum()), float(np.median(r[m]))))
        return out

    def observe(self, kf_index: int, pred: np.ndarray, true: np.ndarray) -> bool:
        """One keyframe's pairs (the points' prior depth, made under the current correction, and their
        map depth in the prior's keyframe); update every ``correction_every`` keyframes. True when the
        correction changed."""
        self._n += 1
        pred, true = np.asarray(pred, float), np.asarray(true, float)
        ok = (pred > 0) & (true > 0) & np.isfinite(pred) & np.isfinite(true)
        pred, true = pred[ok], true[ok]
        if self._n % self.o.correction_every:
            return False
        b = self.bins(pred, true)
        if len(b) < 2:
            return False
        base = b[0][2] if self.o.correction_relative else 0.0  # relative: the nearest populated bin keeps ratio 1
        lim = np.log(self.o.correction_max)
        g = self.g.copy()
        idx = np.array([k for k, _, _ in b])
        res = np.array([r - base for _, _, r in b])
        # residual at the populated bins' centres, interpolated to every bin (constant beyond the ends)
        g += self.o.correction_gain * np.interp(np.arange(len(g)), idx, res)
        if self.o.correction_relative:
            g -= g[b[0][0]]  # keep the reference bin at 1
        g = np.clip(g, -lim, lim)
        # monotone: corrected log depth x + g must not decrease with x
        y = np.maximum.accumulate(self.x + g)
        self.g = y - self.x
        self.since = int(kf_index)
        self.log.append({"frame": int(kf_index), "bins": [{"bin": [float(self.o.correction_edges[k]),
                                                                    float(self.o.correction_edges[k + 1])
                                                                    if k + 1 < len(self.o.correction_edges) else None],
                                                            "n": n, "residual": float(np.exp(r - base))}
                                                           for k, n, r in b],
                         "factors": [float(v) for v in np.exp(self.g)]})
        return True

    def summary(self) -> dict:
        """For metrics.json: the bins, the knots (map depth units), the final factor per knot and the update log."""
        return {"edges": [float(v) for v in self.o.correction_edges], "knots": [float(v) for v in np.exp(self.x)],
                "factors": [float(v) for v in np.exp(self.g)],
                "updates": len(self.log), "log": self.log}
