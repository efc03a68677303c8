"""DSN encoders/decoder: output shapes and ranges, parameter counts against the paper."""

from __future__ import annotations

import pytest
import torch

from dsnvo.core.errors import ConfigError
from dsnvo.depth.dsn import build_dsn, count_parameters
from dsnvo.depth.encoders import ENCODERS, PAPER_ENCODER_PARAMS, build_encoder
from dsnvo.depth.info import RATIO_TOLERANCE, depth_info_rows, format_depth_info


@pytest.mark.parametrize("name", list(ENCODERS))
def test_every_encoder_gives_metric_depth_of_input_size(name):
    torch.manual_seed(0)
    model = build_dsn(name, decoder_width=32, max_depth=80.0).eval()
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        y = model(x)
    assert y.shape == (1, 1, 64, 96)
    assert torch.isfinite(y).all()
    assert float(y.min()) > 0.0 and float(y.max()) < 80.0


@pytest.mark.parametrize("name", list(ENCODERS))
def test_encoder_strides_and_channels(name):
    enc = build_encoder(name).eval()
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, 64, 64))
    assert [f.shape[-1] for f in feats] == [32, 16, 8, 4, 2]
    assert tuple(f.shape[1] for f in feats) == tuple(enc.channels)


def test_sparse_input_and_normals_head():
    torch.manual_seed(0)
    model = build_dsn("grasp", 32, max_depth=10.0, sparse_input=True, normals=True).eval()
    x = torch.rand(2, 3, 64, 64)
    sparse = torch.zeros(2, 1, 64, 64)
    sparse[:, :, ::8, ::8] = 3.0
    with torch.no_grad():
        d, n = model(x, sparse)
        d0, _ = model(x, torch.zeros_like(sparse))
    assert d.shape == (2, 1, 64, 64) and n.shape == (2, 3, 64, 64)
    assert float(d.max()) < 10.0
    assert torch.allclose(n.norm(dim=1), torch.ones(2, 64, 64), atol=1e-4)
    assert not torch.allclose(d, d0)  # the sparse channel reaches the output


def test_bad_names_and_widths_raise_config_error():
    with pytest.raises(ConfigError, match="valid"):
        build_dsn("resnet50")
    with pytest.raises(ConfigError):
        build_dsn("model1", decoder_width=100)


@pytest.mark.parametrize("row", depth_info_rows(), ids=lambda r: f"{r['encoder']}-{r['decoder_width']}")
def test_parameter_counts_within_stated_tolerance_of_paper_table(row):
    lo, hi = RATIO_TOLERANCE
    assert lo <= row["ratio"] <= hi, row


@pytest.mark.parametrize("name", ["model1", "model2", "model3", "grasp"])
def test_encoder_only_counts_near_paper_t(name):
    n = count_parameters(build_encoder(name))
    assert abs(n / PAPER_ENCODER_PARAMS[name] - 1.0) <= 0.25, n


def test_depth_info_table_and_cli():
    from dsnvo.cli import main

    text = format_depth_info("model1")
    assert "model1" in text and "3 M" in text
    assert main(["depth", "info", "--encoder", "model1", "--decoder-width", "128"]) == 0
    assert main(["depth", "info", "--encoder", "nope"]) == 2
