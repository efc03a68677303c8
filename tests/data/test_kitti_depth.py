"""KITTI Depth PNG format and the real annotated samples."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dsnvo.core.errors import DataError
from dsnvo.data.kitti_depth import KittiDepthSamples, read_depth_png, write_depth_png


def test_depth_png_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    d = rng.uniform(0.5, 200.0, (17, 29)).astype(np.float32)
    d[0, 0], d[1, 1], d[2, 2], d[3, 3] = 0.0, np.nan, -1.0, 300.0  # invalid / out of range -> 0
    p = tmp_path / "d.png"
    write_depth_png(p, d)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    back = read_depth_png(p)
    ok = np.isfinite(d) & (d > 0) & (d < 255.99)
    assert np.max(np.abs(back.depth[ok] - d[ok])) <= 0.5 / 256 + 1e-6
    assert not back.valid()[~ok].any()
    assert back.valid()[ok].all()


def test_wrong_dtype_rejected(tmp_path):
    p = tmp_path / "d8.png"
    cv2.imwrite(str(p), np.ones((4, 4), np.uint8))
    with pytest.raises(DataError, match=r"d8\.png.*uint16"):
        read_depth_png(p)
    with pytest.raises(DataError, match="nope.png"):
        read_depth_png(tmp_path / "nope.png")


def test_real_samples(shared_data):
    root = shared_data / "kitti_depth_samples"
    if not root.is_dir():
        pytest.skip(f"no KITTI depth samples at {root}")
    ds = KittiDepthSamples(root)
    ann = {
        e["rgb"].rsplit("/", 1)[-1][:-4]: e["cam_in"] for e in json.loads((root / "test_annotations.json").read_text())["files"]
    }
    assert len(ds) == 3
    names = []
    for name, rgb, depth, cam in ds:
        names.append(name)
        assert rgb.ndim == 3 and rgb.shape[:2] == depth.shape == (cam.height, cam.width)
        assert [cam.fx, cam.fy, cam.cx, cam.cy] == ann[name]
        v = depth.valid()
        assert 0.01 < v.mean() < 0.5  # sparse LiDAR
        assert 1.0 < np.median(depth.depth[v]) < 80.0
        raw = cv2.imread(str(root / "depth" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_allclose(depth.depth, raw / 256.0, rtol=1e-6)
    assert names == sorted(ann)
