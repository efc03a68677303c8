"""The streaming API (dsnvo.VO): frame by frame it gives the trajectory `dsnvo run` writes, with
the keyframe BA and the camera-height scale, and it refuses bad input with one-line errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import dsnvo
from dsnvo.core.errors import ConfigError, DataError


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from dsnvo.data import synthetic

    root = tmp_path_factory.mktemp("api")
    cfg = replace(synthetic.PRESETS["sim00"], path="straight", n_frames=70, width=640, height=192, seed=0)
    name = synthetic.synthesize_sequence(cfg, root / "data").name
    return root, name


def test_vo_frame_by_frame_equals_run_sequence(sim):
    from dsnvo.data.kitti import KittiOdometry
    from dsnvo.pipeline import run_sequence
    from dsnvo.pipeline.config import build_config

    root, name = sim
    over = [f"data.root={root / 'data'}", "depth.provider=none", "frontend.grid_size=20", f"run.out={root / 'runs'}",
            "run.progress=false"]
    m = run_sequence(build_config(overrides=over), name, name="run")
    want = np.loadtxt(root / "runs" / name / "run" / "trajectory.kitti.txt").reshape(-1, 3, 4)
    ds = KittiOdometry(root / "data", name)
    updated = 0
    with dsnvo.VO(ds.camera, depth="none", config=build_config(overrides=over)) as vo:
        for fr in ds.iter_frames():
            r = vo.track(fr.image, fr.timestamp)
            assert r.index == fr.index and r.T_w_c.shape == (4, 4)
            updated += len(r.updated)
        got = vo.trajectory()
        assert len(vo.keyframes()) == m.keyframes and vo.map_points().shape[1] == 3
        assert vo.scale != 1.0  # no depth: the camera height set the scale
    assert updated > 0  # the frames before the scale settled got it afterwards
    assert got.shape == (70, 4, 4)
    np.testing.assert_allclose(got[:, :3, :], want, atol=1e-6)
    with pytest.raises(ConfigError, match="after close"):
        vo.track(fr.image)


def test_vo_bad_input(sim):
    from dsnvo.core.camera import PinholeCamera

    cam = PinholeCamera(300.0, 300.0, 320.0, 96.0, 640, 192)
    vo = dsnvo.VO(cam, depth="none")
    with pytest.raises(DataError, match="frame 0: image must be"):
        vo.track(np.zeros((192, 640), np.float32))
    with pytest.raises(ConfigError):
        dsnvo.VO(cam, depth="monodepth")
    with pytest.raises(ConfigError, match="PinholeCamera"):
        dsnvo.VO("kitti", depth="none")
