"""The ``--depth`` grammar (dsnvo.depth.providers.spec.DepthSpec): one parser for the factory, the
pipeline's questions (right images, LiDAR, network or sensor) and the run folders' names."""

from __future__ import annotations

import pytest

from dsnvo.core.errors import ConfigError
from dsnvo.depth.providers.spec import DepthSpec


@pytest.mark.parametrize("text, kind, arg, opts", [
    ("dsn", "dsn", "", {}),
    ("dsn:/x/model.pt,engine=torch,zoom=1.4+2", "dsn", "/x/model.pt", {"engine": "torch", "zoom": "1.4+2"}),
    ("python:my.mod:Net,size=640", "python", "my.mod:Net", {"size": "640"}),
    ("torchscript:C:/nets/a.pt,output=inverse", "torchscript", "C:/nets/a.pt", {"output": "inverse"}),
    ("stereo,corners=0,lr=0", "stereo", "", {"corners": "0", "lr": "0"}),
    ("  none ", "none", "", {}),
])
def test_parse(text, kind, arg, opts):
    s = DepthSpec.parse(text)
    assert (s.kind, s.arg, s.opts) == (kind, arg, opts)


def test_what_a_spec_needs_and_is():
    assert DepthSpec.parse("stereo").needs_right and not DepthSpec.parse("dsn").needs_right
    assert DepthSpec.parse("folder:/maps/stereo_cache").needs_right is False  # a path is not a stereo source
    assert DepthSpec.parse("folder:/m,ref=stereo").needs_right
    assert DepthSpec.parse("monodepth2:/m,scale=stereo").needs_right
    assert DepthSpec.parse("lidar,fill=3").needs_lidar and DepthSpec.parse("gt").needs_lidar
    assert DepthSpec.parse("onnx:/n.onnx").is_network and not DepthSpec.parse("stereo").is_network
    assert DepthSpec.parse("gt").is_metric_sensor and not DepthSpec.parse("dsn").is_metric_sensor


def test_labels_name_run_folders():
    assert DepthSpec.parse("dsn:/x/m.pt").label == "dsn-m"
    assert DepthSpec.parse("dsn,adapt=1,adapt_steps=8").label == "dsn-adapt_1-adapt_steps_8"
    assert DepthSpec.parse("python:a.b:C,k=v w").label == "python-a-k_v_w"


@pytest.mark.parametrize("text, msg", [
    ("nonet", "unknown depth provider 'nonet'; valid: dsn"),
    ("dsn,engine", "option 'engine' must be KEY=VALUE"),
    ("dsn,=3", "option '=3' must be KEY=VALUE"),
])
def test_malformed_specs_are_config_errors(text, msg):
    with pytest.raises(ConfigError, match=msg):
        DepthSpec.parse(text)


def test_checked_names_the_first_unknown_option():
    with pytest.raises(ConfigError, match="unknown option 'b'; valid: a"):
        DepthSpec.parse("stereo,a=1,b=2").checked({"a"})
    with pytest.raises(ConfigError, match="unknown option 'x'; valid: none"):
        DepthSpec.parse("gt,x=1").checked(set())


@pytest.mark.parametrize("text, msg", [
    ("torchscript", "torchscript needs torchscript:FILE"),
    ("none:x", "none takes no none:ARG"),
    ("none,x=1", "unknown option 'x'"),
])
def test_factory_errors_from_the_spec(text, msg):
    from dsnvo.depth.providers import make_provider

    with pytest.raises(ConfigError, match=msg):
        make_provider(text)
