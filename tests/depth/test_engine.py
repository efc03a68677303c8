"""DSN inference engines: ONNX Runtime equals torch eager within 1e-3 m; the export cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.core.errors import ConfigError
from dsnvo.depth.checkpoint import model_meta, save_model
from dsnvo.depth.dsn import build_dsn
from dsnvo.depth.engine import make_engine, onnx_cache_dir
from dsnvo.depth.providers import DEFAULT_CHECKPOINT, DSNProvider, make_provider

ort = pytest.importorskip("onnxruntime")


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "onnx"
    monkeypatch.setenv("DSNVO_ONNX_CACHE", str(d))
    return d


def test_onnx_provider_equals_torch_on_the_shipped_checkpoint_real_frame(cache, kitti06):
    """The shipped DSN on a real KITTI frame: ONNX Runtime depth == torch depth within 1e-3 m."""
    frames, cam = kitti06
    pt = make_provider("dsn,engine=torch", threads=1)
    ox = make_provider("dsn,engine=onnx", threads=1)
    assert pt.engine.name == "torch" and ox.engine.name == "onnx"
    exported = list(cache.glob("*.onnx"))
    from dsnvo.depth.engine import file_sha256

    key = file_sha256(DEFAULT_CHECKPOINT)[:16]  # the cache is keyed by the checkpoint's sha256
    assert len(exported) == 1 and key in exported[0].name and "96x320" in exported[0].name
    for fr in frames[:2]:
        pa, pb = pt.predict(fr, cam), ox.predict(fr, cam)
        a, b = pa.depth, pb.depth
        assert a.shape == b.shape == fr.shape
        # measured at de806b1: max |torch - onnx| 4.0e-5 / 5.7e-5 m (depth), 2.9e-5 / 3.4e-5 m (sigma)
        # on frames 0 / 1; the engine's stated contract is 1e-3 m, asserted here; the measured
        # value gives 17x headroom for other CPUs' fp32 kernels
        assert float(np.abs(a - b).max()) <= 1e-3
        if pt.has_sigma:  # the uncertainty head goes through the engine too
            assert float(np.abs(pa.sigma - pb.sigma).max()) <= 1e-3
        assert abs(float(np.median(a)) - 17.0) <= 1.5  # measured 17.07 / 16.78 m at de806b1; bound +-1.5 m
    # a second provider reuses the cached file (no new export)
    mtime = exported[0].stat().st_mtime_ns
    DSNProvider(None, threads=1, engine="onnx")
    assert list(cache.glob("*.onnx")) == exported and exported[0].stat().st_mtime_ns == mtime


def test_engines_agree_on_a_model_with_two_outputs_and_cache_is_keyed(cache, tmp_path):
    """Any output tuple (e.g. depth + sigma) comes back in order; different weights -> different cache files."""

    class TwoHead(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = build_dsn("grasp", 32)

        def forward(self, x):
            d = self.net(x)
            return d, 0.1 * d + 1.0

    torch.manual_seed(0)
    m = TwoHead().eval()
    x = torch.rand(1, 3, 64, 128)
    ref = make_engine(m, (64, 128), "torch")(x)
    for name in ("channels_last", "onnx"):
        got = make_engine(m, (64, 128), name, threads=1)(x)
        assert len(got) == 2
        for g, r in zip(got, ref):
            assert g.shape == r.shape == (1, 1, 64, 128)
            assert float(np.abs(g - r).max()) <= 1e-3
    assert len(list(cache.glob("*.onnx"))) == 1
    torch.manual_seed(1)
    make_engine(TwoHead().eval(), (64, 128), "onnx", threads=1)
    make_engine(m, (32, 128), "onnx", threads=1)  # another input size
    assert len(list(cache.glob("*.onnx"))) == 3


def test_checkpoint_file_provider_auto_engine_and_options(cache, tmp_path):
    torch.manual_seed(3)
    model = build_dsn("grasp", 32, max_depth=80.0).eval()
    path = save_model(tmp_path / "tiny.pt", model, model_meta(model, (64, 192), command="test", seed=3, fx_px=100.0))
    p = make_provider(f"dsn:{path}", threads=1)  # auto -> onnx when onnxruntime imports
    assert p.engine.name == "onnx" and any("engine onnx" in n for n in p.notes)
    q = make_provider(f"dsn:{path},engine=torch", threads=1)
    assert q.engine.name == "torch" and q.checkpoint == path
    rng = np.random.default_rng(0)
    from dsnvo.core.types import Frame

    fr = Frame(0, 0.0, rng.integers(0, 255, (100, 300), dtype=np.uint8))
    assert np.abs(p.predict(fr, None).depth - q.predict(fr, None).depth).max() <= 1e-3
    with pytest.raises(ConfigError):
        make_provider(f"dsn:{path},engine=tensorrt")
    with pytest.raises(ConfigError):
        make_provider("dsn,threads=2")


def test_cache_dir_is_never_the_package(monkeypatch, tmp_path):
    monkeypatch.delenv("DSNVO_ONNX_CACHE", raising=False)
    monkeypatch.setenv("DSNVO_CACHE", str(tmp_path))
    assert onnx_cache_dir() == tmp_path / "onnx"
    monkeypatch.delenv("DSNVO_CACHE")
    d = onnx_cache_dir()
    assert DEFAULT_CHECKPOINT.parent not in (d, *d.parents) and d.parts[-2:] == ("dsnvo", "onnx")


def test_openvino_f32_equals_torch_and_bf16_is_close(cache):
    pytest.importorskip("openvino")
    torch.manual_seed(0)
    m = build_dsn("grasp", 32).eval()
    x = torch.rand(1, 3, 64, 128)
    ref = make_engine(m, (64, 128), "torch")(x)[0]
    f32 = make_engine(m, (64, 128), "openvino", threads=1)
    assert f32.name == "openvino" and float(np.abs(f32(x)[0] - ref).max()) <= 1e-3
    bf = make_engine(m, (64, 128), "openvino-bf16", threads=1)(x)[0]
    assert float(np.median(np.abs(bf - ref) / ref)) < 0.01
