"""Surface normals (Eq. MMQ2, Sobel, 2.5D loss, metrics) and the sparse-depth sampler / closing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.depth.net.normals import (
    depth_to_points,
    loss_25d,
    normals_from_depth,
    normals_loss,
    normals_metrics,
    sobel_edges,
)
from dsnvo.depth.train.sparse import densify_closing, sample_sparse

FX, FY, CX, CY, W, H = 120.0, 110.0, 40.0, 30.0, 80, 60


def plane_depth(n, d0):
    """Depth of the plane n . X = d0 seen by the pinhole camera (n unit, facing the camera)."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    ray = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], -1)
    return d0 / (ray @ n)


@pytest.mark.parametrize("n", [np.array([0.0, 0.0, -1.0]), np.array([0.3, -0.5, -0.8]), np.array([0.0, -0.9, -0.3])])
def test_plane_fit_recovers_plane_normal(n):
    n = n / np.linalg.norm(n)
    depth = plane_depth(n, -5.0)  # n . X = -5, so the plane faces the camera
    assert (depth > 0).all()
    est = normals_from_depth(depth, FX, FY, CX, CY, k=5)
    inner = est[3:-3, 3:-3].reshape(-1, 3)
    assert np.isfinite(inner).all()
    err = np.degrees(np.arccos(np.clip(inner @ n, -1, 1)))
    assert err.max() < 1e-3


def test_plane_fit_skips_invalid_pixels():
    n = np.array([0.0, 0.0, -1.0])
    depth = plane_depth(n, -4.0)
    depth[20:30, 20:30] = 0.0
    est = normals_from_depth(depth, FX, FY, CX, CY)
    assert np.isnan(est[25, 25]).all()
    ok = np.isfinite(est).all(-1)
    assert np.allclose(est[ok], n, atol=1e-4)


def test_points_follow_pinhole_equation():
    depth = torch.full((1, 1, 4, 5), 2.0)
    K = torch.tensor([[FX, FY, 1.0, 2.0]])
    p = depth_to_points(depth, K)
    assert float(p[0, 0, 2, 4]) == pytest.approx(2.0 * (4 - 1.0) / FX)
    assert float(p[0, 1, 3, 0]) == pytest.approx(2.0 * (3 - 2.0) / FY)
    assert float(p[0, 2, 0, 0]) == 2.0


def test_sobel_of_ramp():
    ramp = torch.arange(40, dtype=torch.float32).repeat(30, 1)[None, None] / 40.0
    e = sobel_edges(ramp)
    # H_x applied to a unit-per-pixel ramp gives 8 per pixel step (weights 1+2+1, distance 2); blur keeps a ramp a ramp
    assert float(e[0, 0, 15, 20]) == pytest.approx(8.0 / 40.0, rel=1e-4)
    assert abs(float(e[0, 1, 15, 20])) < 1e-5


def test_normals_loss_and_25d():
    n = torch.nn.functional.normalize(torch.randn(1, 3, 4, 4, generator=torch.Generator().manual_seed(0)), dim=1)
    m = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    assert float(normals_loss(n, n, m)) == pytest.approx(0.0, abs=1e-6)
    assert float(normals_loss(-n, n, m)) == pytest.approx(2.0, abs=1e-6)
    assert float(loss_25d(torch.tensor(0.5), -n, n, m, psi=0.25)) == pytest.approx(1.0, abs=1e-6)


def test_normals_metrics_known_angles():
    t = np.tile([0.0, 0.0, 1.0], (4, 1))
    ang = np.radians([0.0, 10.0, 20.0, 40.0])
    p = np.stack([np.sin(ang), np.zeros(4), np.cos(ang)], 1)
    m = normals_metrics(p, t)
    assert m["mean"] == pytest.approx(17.5, abs=1e-4)
    assert m["median"] == pytest.approx(15.0, abs=1e-4)
    assert m["rmse"] == pytest.approx(np.sqrt((0 + 100 + 400 + 1600) / 4), abs=1e-4)
    assert (m["a11.25"], m["a22.5"], m["a30"]) == (50.0, 75.0, 75.0)


def test_categorical_sampler_keeps_d_points_on_average():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 50, size=(100, 200)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.6] = 0  # d* ~ 8000 valid pixels
    counts = []
    for _ in range(200):
        s = sample_sparse(depth, 500, rng)
        assert np.all(s[s > 0] == depth[s > 0]) and not np.any(s[depth == 0])
        counts.append(int((s > 0).sum()))
    assert np.mean(counts) == pytest.approx(500, rel=0.02)
    assert np.std(counts) > 5  # a random draw, not a fixed subset size
    assert (sample_sparse(depth, 10**6, rng) > 0).sum() == (depth > 0).sum()


def test_morphological_closing_fills_holes_and_keeps_samples():
    d = np.full((20, 20), 10.0, np.float32)
    d[::2, ::2] = 0.0  # a regular pattern of 1-pixel holes
    dense = densify_closing(d, kernel=3, iterations=1)
    assert (dense[2:-2, 2:-2] > 0).all()
    keep = d > 0
    assert np.array_equal(dense[keep], d[keep])
    assert (densify_closing(d, 3, 2) > 0).sum() >= (dense > 0).sum()
