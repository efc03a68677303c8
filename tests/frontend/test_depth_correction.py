"""Online range correction of the network's depth: a synthetic network with a known range bias is
recovered per bin from (prior, map depth) pairs fed back as the front end does; monotone, bounded,
relative to the nearest bin; and the front end applies it to the depth of later keyframes."""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.errors import ConfigError
from dsnvo.frontend.depth_correction import CorrectionOptions, RangeCorrection

EDGES = (0.0, 8.0, 16.0, 32.0, 64.0)


def _bias(z):
    """predicted / true of the synthetic network: right to 8 m, then compressed (0.84 at 16 m, 0.59 at 64 m),
    the shape the shipped DSN shows on unseen LiDAR"""
    return np.exp(-0.25 * np.maximum(0.0, np.log(np.asarray(z) / 8.0)))


def test_known_range_bias_recovered_per_bin():
    rng = np.random.default_rng(0)
    c = RangeCorrection(CorrectionOptions(depth_correction=True, correction_every=1, correction_min_pairs=20))
    for it in range(14):
        true = np.exp(rng.uniform(np.log(3.0), np.log(90.0), 600))
        raw = true * _bias(true) * np.exp(rng.normal(0, 0.03, true.size))  # the network
        pred = raw * c.factor(raw)  # the priors are made from the corrected depth
        c.observe(10 * it + 10, pred, true)
    true = np.exp(rng.uniform(np.log(3.0), np.log(90.0), 4000))
    raw = true * _bias(true)
    got = raw * c.factor(raw)
    k = np.clip(np.searchsorted(EDGES, true, side="right") - 1, 0, 4)
    for b in range(5):
        m = k == b
        before, after = float(np.median(raw[m] / true[m])), float(np.median(got[m] / true[m]))
        print(f"bin {EDGES[b]:.0f}-: predicted / true {before:.3f} -> corrected {after:.3f}")
        assert after == pytest.approx(1.0, abs=0.05)
    f = c.factor(np.array([2.0, 5.0, 10.0, 20.0, 40.0, 80.0, 200.0]))
    assert np.all(np.diff(np.log([2.0, 5.0, 10.0, 20.0, 40.0, 80.0, 200.0]) + np.log(f)) >= 0)  # monotone
    assert c.summary()["updates"] == 14 and len(c.summary()["factors"]) == 5


def test_no_update_without_two_populated_bins_and_bounds():
    c = RangeCorrection(CorrectionOptions(depth_correction=True, correction_every=1, correction_max=1.2,
                                          correction_gain=1.0))
    assert not c.observe(1, np.full(50, 5.0), np.full(50, 5.0))  # one bin only: no shape to correct
    assert not c.active and np.all(c.factor(np.array([3.0, 30.0])) == 1.0)
    # the far bin at a third of the truth: the factor is bounded by correction_max
    pred = np.r_[np.full(30, 5.0), np.full(30, 40.0)]
    assert c.observe(2, pred, np.r_[np.full(30, 5.0), np.full(30, 120.0)])
    centre = np.exp(c.x)  # the bins' centres: the nearest bin's factor is 1, the far ones bounded
    assert c.factor(centre[:1])[0] == pytest.approx(1.0) and c.factor(centre[3:])[0] == pytest.approx(1.2)
    assert c.since == 2  # only priors made after this update are compared from now on
    with pytest.raises(ConfigError):
        CorrectionOptions(correction_edges=(0.0, 10.0, 5.0)).validate()


def test_front_end_applies_it_to_later_depth():
    """A correction in place multiplies the depth (and sigma) the front end is given, per pixel."""
    from dsnvo.core.types import DepthMap
    from dsnvo.frontend.base import LazyDepth

    c = RangeCorrection(CorrectionOptions(depth_correction=True, correction_every=1, correction_gain=1.0))
    c.observe(1, np.r_[np.full(30, 5.0), np.full(30, 40.0)], np.r_[np.full(30, 5.0), np.full(30, 60.0)])
    d = DepthMap(np.array([[5.0, 40.0]], np.float32), np.array([[0.5, 4.0]], np.float32))
    out = LazyDepth(d, (1, 2), 0, 2.0, c.factor).get()
    assert out.depth[0, 0] == pytest.approx(10.0 * c.factor(np.array([10.0]))[0], rel=1e-5)
    assert out.depth[0, 1] / out.sigma[0, 1] == pytest.approx(10.0, rel=1e-5)
