"""DSN inference engines: ONNX Runtime equals torch eager within 1e-3 m; the export cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.core.errors import ConfigError
from dsnvo.depth.net.checkpoint import model_meta, save_model
from dsnvo.depth.net.dsn import build_dsn
from dsnvo.depth.net.engine import make_engine, onnx_cache_dir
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
    from dsnvo.depth.net.engine import file_sha256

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


def _write_images(folder, n, seed=0):
    """``n`` small synthetic street frames (the project's renderer) as PNGs in ``folder``."""
    import cv2

    from dsnvo.data.synthetic.presets import SynthOptions
    from dsnvo.data.synthetic.render import render_frames

    folder.mkdir(parents=True, exist_ok=True)
    for i, _, left, _, _ in render_frames(SynthOptions(n_frames=n, width=256, height=96, seed=seed)):
        cv2.imwrite(str(folder / f"{i:06d}.png"), left)
    return folder


def test_openvino_int8_on_the_shipped_checkpoint_real_frame(cache, kitti06, monkeypatch):
    """NNCF int8 of the shipped DSN, default (synthetic) calibration: close to f32 on a real frame; cached."""
    pytest.importorskip("openvino")
    nncf = pytest.importorskip("nncf")
    import dsnvo.depth.net.engine as engine

    monkeypatch.setattr(engine, "CALIB_FRAMES", 6)  # a 12-frame synthetic drive instead of 64 frames: test time
    frames, cam = kitti06
    ref = make_provider("dsn,engine=onnx", threads=1)
    q = make_provider("dsn,engine=openvino-int8", threads=1)
    assert q.engine.name == "openvino-int8" and "NNCF int8" in q.engine.description
    xml = list(cache.glob("*-int8-*.xml"))
    assert len(xml) == 1 and xml[0].with_suffix(".bin").is_file()
    a, b = ref.predict(frames[0], cam), q.predict(frames[0], cam)
    ok = a.depth > 0
    rel = np.abs(b.depth[ok] / a.depth[ok] - 1)
    # measured with the 32-frame default set: median 0.7 / 0.9 %, 95th percentile 2.4 / 3.1 % over
    # every fifth frame of KITTI 06 / 07; bound 3 % / 10 % (6 calibration frames here)
    assert float(np.median(rel)) <= 0.03 and float(np.percentile(rel, 95)) <= 0.10
    assert q.has_sigma == (b.sigma is not None)

    def fail(*a, **k):
        raise AssertionError("quantised again despite the cache")

    monkeypatch.setattr(nncf, "quantize", fail)
    again = make_provider("dsn,engine=openvino-int8", threads=1)  # the cached IR: no NNCF run
    assert np.array_equal(again.predict(frames[0], cam).depth, b.depth)  # and deterministic


def test_openvino_int8_calibration_folder_keys_the_cache_and_bad_input(cache, tmp_path):
    pytest.importorskip("openvino")
    pytest.importorskip("nncf")
    from dsnvo.core.errors import DepthError
    from dsnvo.depth.net.engine import calibration_key, calibration_inputs

    torch.manual_seed(0)
    m = build_dsn("grasp", 32).eval()
    x = torch.rand(1, 3, 64, 128)
    ref = make_engine(m, (64, 128), "torch")(x)[0]
    d1 = _write_images(tmp_path / "cal1", 4)
    d2 = _write_images(tmp_path / "cal2", 4, seed=1)
    inputs = calibration_inputs((64, 128), d1)
    assert len(inputs) == 4 and inputs[0].shape == (1, 3, 64, 128) and inputs[0].dtype == np.float32
    assert 0.0 <= inputs[0].min() and inputs[0].max() <= 1.0
    e1 = make_engine(m, (64, 128), "openvino-int8", threads=1, calib=d1)
    got = e1(x)[0]
    assert got.shape == ref.shape and float(np.median(np.abs(got - ref) / ref)) < 0.05
    make_engine(m, (64, 128), "openvino-int8", threads=1, calib=d1)
    assert len(list(cache.glob("*-int8-*.xml"))) == 1  # same set: the cached IR
    assert calibration_key(d1) != calibration_key(d2) != calibration_key(None)
    make_engine(m, (64, 128), "openvino-int8", threads=1, calib=d2)
    assert len(list(cache.glob("*-int8-*.xml"))) == 2  # another set: another model
    assert not list(cache.glob("*.tmp*"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DepthError, match="empty: no images"):
        make_engine(m, (64, 128), "openvino-int8", threads=1, calib=tmp_path / "empty")
    with pytest.raises(DepthError, match="not a directory"):
        make_engine(m, (64, 128), "openvino-int8", threads=1, calib=tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "000000.png").write_bytes(b"not a png")
    with pytest.raises(DepthError, match=r"000000.png: not readable"):
        make_engine(m, (64, 128), "openvino-int8", threads=1, calib=tmp_path / "bad")
    with pytest.raises(ConfigError, match="calib= applies to engine=openvino-int8 only"):
        make_engine(m, (64, 128), "onnx", threads=1, calib=d1)
    with pytest.raises(ConfigError, match="unknown option 'calib'; valid: corners, height, lr, scale"):
        make_provider(f"stereo,calib={d1}")
