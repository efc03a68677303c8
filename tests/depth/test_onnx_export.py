"""`dsnvo depth export` and the `onnx:` provider: the shipped DSN round trip (depth, sigma, focal
correction from the model's metadata), the calibration inside the graph against the numpy one,
a foreign ONNX network with options instead of metadata, and bad files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import CheckpointError, ConfigError
from dsnvo.core.types import Frame
from dsnvo.depth.net.calibration import apply_range_calibration
from dsnvo.depth.net.export import ExportedDSN, export_network
from dsnvo.depth.providers import make_provider

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

# a KITTI-like camera at 1242 x 375 (its focal length differs from the training camera's)
CAM = PinholeCamera(718.856, 718.856, 607.19, 185.22, 1242, 375, 0.537)


def _frame(seed=0, h=375, w=1242):
    rng = np.random.default_rng(seed)
    img = cv_smooth(rng.integers(0, 255, (h, w), dtype=np.uint8))
    return Frame(3, 0.3, img)


def cv_smooth(img):
    import cv2

    return cv2.GaussianBlur(img, (9, 9), 3)


@pytest.fixture(scope="module")
def shipped_onnx(tmp_path_factory):
    path, info = export_network(None, "onnx", tmp_path_factory.mktemp("exp") / "dsn.onnx")
    return path, info


def test_shipped_dsn_through_onnx_equals_dsn(shipped_onnx):
    """The exported shipped DSN run by `onnx:FILE` (no option: the metadata say grey input, metric
    depth, the training focal length) gives the `dsn` provider's depth and sigma."""
    path, info = shipped_onnx
    assert info["check_max_abs_m"] < 1e-3 and info["dsnvo.input"] in ("grey", "rgb") and "dsnvo.fx_px" in info
    frame = _frame()
    a = make_provider("dsn").predict(frame, CAM)
    p = make_provider(f"onnx:{path}")
    assert p.metric and p.has_sigma and "f_in/" in p.notes[0]
    b = p.predict(frame, CAM)
    ok = a.depth > 0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(b.depth[ok], a.depth[ok], rtol=1e-3)
    np.testing.assert_allclose(b.sigma[ok], a.sigma[ok], rtol=1e-3)
    # the focal-length correction comes from the metadata: without a camera, depth at the training focal length
    c = p.predict(frame, None)
    f = make_provider("dsn").focal_factor(CAM)
    assert abs(f - 1.0) > 1e-3
    np.testing.assert_allclose(c.depth[ok] * f, a.depth[ok], rtol=1e-3)


def test_calibration_inside_the_graph_matches_numpy():
    """The hinge form of the range calibration equals apply_range_calibration, inside and beyond the knots."""
    cal = {"log_pred": list(np.log([3.0, 8.0, 20.0, 45.0])), "log_true": list(np.log([3.2, 8.0, 24.0, 70.0]))}

    class Const(torch.nn.Module):
        def forward(self, x):
            return x[:, :1] * 100.0  # depth = 100 x the red channel

    m = ExportedDSN(Const(), cal, has_sigma=False)
    x = torch.linspace(0.0, 1.0, 400).view(1, 1, 20, 20).repeat(1, 3, 1, 1)
    got = m(x)[0, 0].numpy()
    want = apply_range_calibration(x[0, 0].numpy() * 100.0, cal)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert got[0, 0] == 0.0  # invalid depth stays invalid


def test_foreign_onnx_network_with_options(tmp_path):
    """An ONNX network without dsnvo metadata and a free input size: inverse depth with scale=,
    size= for the input, and the unknown-scale note without a scale."""

    class Inv(torch.nn.Module):
        def forward(self, x):
            return torch.full_like(x[:, :1], 0.25)  # inverse depth 0.25 everywhere

    f = tmp_path / "inv.onnx"
    torch.onnx.export(Inv(), (torch.rand(1, 3, 64, 128),), str(f), input_names=["x"], output_names=["out"],
                      dynamic_axes={"x": {2: "h", 3: "w"}, "out": {2: "h", 3: "w"}}, dynamo=False)
    frame = Frame(0, 0.0, np.full((96, 256), 128, np.uint8))
    p = make_provider(f"onnx:{f},output=inverse,scale=5,size=128x64")
    assert p.size_hw == (64, 128) and not p.has_sigma
    d = p.predict(frame, None).depth
    assert d.shape == (96, 256) and np.allclose(d, 20.0)
    rel = make_provider(f"onnx:{f},output=inverse")
    assert rel.metric is False and "scale unknown" in " ".join(rel.notes)
    with pytest.raises(ConfigError, match="unknown option"):
        make_provider(f"onnx:{f},sise=1x1")
    with pytest.raises(ConfigError, match="size must be WxH"):
        make_provider(f"onnx:{f},size=big")


def test_bad_onnx_files_are_one_line_errors(tmp_path):
    with pytest.raises(CheckpointError, match="missing.onnx: ONNX file not found"):
        make_provider(f"onnx:{tmp_path / 'missing.onnx'}")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(CheckpointError, match="bad.onnx: not a loadable ONNX model"):
        make_provider(f"onnx:{bad}")


def test_torchscript_export_runs_with_grey_input(tmp_path):
    """--format torchscript: the same network through `torchscript:FILE,input=grey` (no focal metadata
    there: the depth is the training camera's, i.e. dsn's divided by its focal factor)."""
    path, info = export_network(None, "torchscript", tmp_path / "dsn.ts")
    w, h = info["dsnvo.size"].split("x")
    frame = _frame(1)
    a = make_provider("dsn")
    b = make_provider(f"torchscript:{path},size={h}x{w},input={info['dsnvo.input']}").predict(frame, CAM)
    da = a.predict(frame, CAM).depth
    ok = da > 0
    np.testing.assert_allclose(b.depth[ok] * a.focal_factor(CAM), da[ok], rtol=1e-3)


def test_exported_dsn_gives_the_same_trajectory(shipped_onnx, tmp_path):
    """`dsnvo run` with `onnx:` on the exported shipped DSN and with `dsn`: the same poses."""
    from dataclasses import replace

    from dsnvo.data import synthetic
    from dsnvo.pipeline import run_sequence
    from dsnvo.pipeline.config import build_config

    path, _ = shipped_onnx
    cfg_s = replace(synthetic.PRESETS["sim05"], n_frames=30, width=640, height=192, seed=0)
    name = synthetic.synthesize_sequence(cfg_s, tmp_path / "data").name
    P = {}
    for spec in ("dsn", f"onnx:{path}"):
        cfg = build_config(overrides=[f"data.root={tmp_path / 'data'}", f"depth.provider={spec}",
                                      f"run.out={tmp_path / 'runs'}", "run.progress=false"])
        run_sequence(cfg, name, name=spec.split(":")[0])
        P[spec] = np.loadtxt(tmp_path / "runs" / name / spec.split(":")[0] / "trajectory.kitti.txt")
    a, b = P.values()
    assert a.shape == b.shape and np.abs(a - b).max() < 1e-3
