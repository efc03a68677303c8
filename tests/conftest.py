"""Shared test fixtures: location of the real data in ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    env = os.environ.get("DSNVO_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real KITTI data not found at {d} (set DSNVO_SHARED_DATA)")
    return d


@pytest.fixture(scope="session")
def kitti_root(shared_data) -> Path:
    d = shared_data / "kitti"
    if not (d / "sequences").is_dir():
        pytest.skip(f"KITTI clips not found under {d}")
    return d


@pytest.fixture(scope="session", autouse=True)
def _onnx_cache(tmp_path_factory):
    """ONNX exports of the DSN engine (dsnvo.depth.net.engine) go to a session directory, not ~/.cache."""
    old = os.environ.get("DSNVO_ONNX_CACHE")
    os.environ["DSNVO_ONNX_CACHE"] = str(tmp_path_factory.mktemp("onnx_cache"))
    yield
    if old is None:
        os.environ.pop("DSNVO_ONNX_CACHE", None)
    else:
        os.environ["DSNVO_ONNX_CACHE"] = old
