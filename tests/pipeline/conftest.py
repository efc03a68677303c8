"""Small synthetic sequences shared by the pipeline tests (rendered once per test run)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from dsnvo.data import synthetic


def _make(root, path: str, n: int, seed: int, **kw) -> str:
    cfg = replace(synthetic.PRESETS["sim00"], path=path, n_frames=n, width=480, height=144, seed=seed, **kw)
    seq = synthetic.synthesize_sequence(cfg, root)
    return seq.name


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory):
    """Two short sequences (straight and S-curve) in one KITTI-layout root."""
    root = tmp_path_factory.mktemp("synth")
    names = [_make(root, "straight", 40, 11), _make(root, "scurve", 40, 12)]
    return root, names
