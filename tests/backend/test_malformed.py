"""Malformed BA problems raise BackendError."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dsnvo.backend import BAOptions, optimize
from dsnvo.backend.synthetic import make_scene
from dsnvo.core.errors import BackendError, DsnvoError


@pytest.fixture(scope="module")
def problem():
    return make_scene(seed=9, n_keyframes=4, n_points=40).problem


def _with(p, **kw):
    return replace(p, **kw)


def test_obs_index_out_of_range(problem):
    bad = problem.obs_point.copy()
    bad[3] = problem.num_points
    with pytest.raises(BackendError, match="obs_point"):
        optimize(_with(problem, obs_point=bad))
    bad = problem.obs_kf.copy()
    bad[0] = -1
    with pytest.raises(BackendError, match="obs_kf"):
        optimize(_with(problem, obs_kf=bad))


def test_prior_index_out_of_range(problem):
    bad = problem.prior_kf.copy()
    bad[0] = 99
    with pytest.raises(BackendError, match="prior_kf"):
        optimize(_with(problem, prior_kf=bad))


@pytest.mark.parametrize("field", ["points", "obs_uv", "kf_poses", "prior_depth"])
def test_nan(problem, field):
    a = getattr(problem, field).copy()
    a.reshape(-1)[1] = np.nan
    with pytest.raises(BackendError, match=field):
        optimize(_with(problem, **{field: a}))


def test_shape_and_values(problem):
    with pytest.raises(BackendError, match="obs_uv"):
        optimize(_with(problem, obs_uv=problem.obs_uv[:-1]))
    poses = problem.kf_poses.copy()
    poses[1, :3, :3] *= 2.0
    with pytest.raises(BackendError, match="rigid"):
        optimize(_with(problem, kf_poses=poses))
    with pytest.raises(BackendError, match="prior_sigma"):
        optimize(_with(problem, prior_sigma=-problem.prior_sigma))


def test_gauge_and_options(problem):
    with pytest.raises(BackendError, match="gauge"):
        optimize(problem, BAOptions(n_gauge_kfs=0))
    with pytest.raises(BackendError, match="factor"):
        optimize(problem, BAOptions(factor="magic"))
    with pytest.raises(BackendError, match="sigma_px"):
        optimize(problem, BAOptions(sigma_px=0.0))
    assert issubclass(BackendError, DsnvoError)
