"""The kernel warm-up before the frame loop calls every numba kernel and changes no result."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from dsnvo.core.types import DepthMap, Frame
from dsnvo.frontend import warmup
from dsnvo.frontend.options import FrontendOptions
from dsnvo.frontend.vo import SemiDirectVO

KERNELS = ("half_sample", "sample_bilinear", "align_features_kernel", "update_seed_group", "align_level",
           "pose_normal_equations")


def _poses(street, n=12):
    vo = SemiDirectVO(street.camera, FrontendOptions(grid_size=20))
    return np.stack([vo.process(Frame(i, 0.1 * i, street.images[i]), DepthMap(street.depths[i])).T_w_c for i in range(n)])


def test_warm_up_calls_every_kernel_in_a_fresh_process():
    code = ("from dsnvo.frontend.warmup import warm_up; from dsnvo.frontend import kernels as K; "
            f"warm_up(); print([k for k in {KERNELS!r} if not getattr(K, k).signatures])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"  # no kernel left uncalled


def test_warm_up_leaves_runs_unchanged(street, monkeypatch):
    before = _poses(street)
    monkeypatch.setattr(warmup, "_DONE", False)
    assert warmup.warm_up() > 0.0 and warmup.warm_up() == 0.0  # once per process
    assert np.array_equal(_poses(street), before)
