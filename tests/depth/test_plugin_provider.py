"""`python:MODULE:CALLABLE` and entry-point providers: a class and a function from a user's file, a
package registered through `dsnvo.depth_providers` metadata, `dsnvo depth list`, and the checks
every provider's output gets."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError
from dsnvo.core.types import Frame
from dsnvo.depth.providers import make_provider

CAM = PinholeCamera(200.0, 200.0, 127.5, 47.5, 256, 96, 0.5)
USER = textwrap.dedent('''
    import numpy as np

    def road(rgb, camera, far="40"):
        """depth from the row: the road plane 1.65 m below, capped at far"""
        h, w = rgb.shape[:2]
        v = np.arange(h, dtype=np.float32)[:, None] - camera.cy
        d = np.where(v > 1, 1.65 * camera.fy / np.maximum(v, 1), float(far))
        return np.minimum(np.broadcast_to(d, (h, w)), float(far)).copy()

    class Const:
        name = "const-net"
        has_sigma = True
        notes = ["a constant network"]

        def __init__(self, z="12"):
            self.z = float(z)

        def predict(self, frame, camera):
            d = np.full(frame.shape, self.z, np.float32)
            return d, 0.1 * d

    class Wrong:
        def predict(self, frame, camera):
            return np.ones((3, 3), np.float32) * 10
''')


@pytest.fixture()
def user_file(tmp_path):
    f = tmp_path / "user_net.py"
    f.write_text(USER)
    return f


def _frame():
    return Frame(4, 0.4, np.full((96, 256), 100, np.uint8))


def test_function_and_class_from_a_file(user_file):
    fn = make_provider(f"python:{user_file}:road,far=30")
    d = fn.predict(_frame(), CAM).depth
    assert d.shape == (96, 256) and d[0, 0] == pytest.approx(30.0)
    assert d[95, 0] == pytest.approx(1.65 * 200.0 / (95 - 47.5), rel=1e-5)
    assert fn.metric and "far" in fn.notes[-1]
    cls = make_provider(f"python:{user_file}:Const,z=7")
    out = cls.predict(_frame(), CAM)
    assert cls.name == "const-net" and cls.has_sigma and np.allclose(out.depth, 7.0) and np.allclose(out.sigma, 0.7)


def test_module_on_the_path_and_errors(user_file, monkeypatch):
    monkeypatch.syspath_prepend(str(user_file.parent))
    p = make_provider("python:user_net:Const")
    assert np.allclose(p.predict(_frame(), CAM).depth, 12.0)
    with pytest.raises(DepthError, match="depth map is 3x3, frame 4 is 256x96"):
        make_provider("python:user_net:Wrong").predict(_frame(), CAM)
    with pytest.raises(ConfigError, match="has no attribute 'Nope'"):
        make_provider("python:user_net:Nope")
    with pytest.raises(ConfigError, match="cannot be imported"):
        make_provider("python:no_such_module_xyz:f")
    with pytest.raises(ConfigError, match="unexpected keyword"):
        make_provider("python:user_net:Const,colour=red")
    with pytest.raises(ConfigError, match="MODULE:CALLABLE"):
        make_provider("python:user_net")


def test_entry_point_provider_and_depth_list(user_file, tmp_path, monkeypatch, capsys):
    """A package registering `mynet` in dsnvo.depth_providers: `--depth mynet,z=5` works, `dsnvo run`'s
    spec check accepts it, and `dsnvo depth list` names it."""
    from dsnvo.cli import main
    from dsnvo.pipeline.sources import provider_kind, validate_provider_spec

    site = tmp_path / "site"
    dist = site / "mynet_pkg-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mynet-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[dsnvo.depth_providers]\nmynet = user_net:Const\n")
    monkeypatch.syspath_prepend(str(user_file.parent))
    monkeypatch.syspath_prepend(str(site))
    p = make_provider("mynet,z=5")
    assert np.allclose(p.predict(_frame(), CAM).depth, 5.0)
    validate_provider_spec("mynet,z=5")
    assert provider_kind("mynet") == "python"
    assert main(["depth", "list"]) == 0
    assert "mynet (user_net:Const)" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="mynet"):
        make_provider("othernet")
    sys.modules.pop("user_net", None)
