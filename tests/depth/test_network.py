"""DSN encoders/decoder: output shapes and ranges, exact parameter counts (the paper's beside them)."""

from __future__ import annotations

import pytest
import torch

from dsnvo.core.errors import ConfigError
from dsnvo.depth.net.dsn import build_dsn, count_parameters
from dsnvo.depth.net.encoders import ENCODERS, PAPER_ENCODER_PARAMS, build_encoder
from dsnvo.depth.net.info import depth_info_rows, format_depth_info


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


# Exact trainable-parameter counts of our DSNs, measured at de806b1 (they depend only on the
# architecture in dsnvo.depth.net.dsn / dsnvo.depth.net.encoders, and on torchvision's MobileNetV2 and
# DenseNet-121 definitions). Pinned exactly instead of a ratio band fitted around them: any change
# to a layer shows up here and must update this table (and dsnvo.depth.net.info's docstring).
#
# Why they are not the paper's Table tab:nets figures: the paper gives totals rounded to whole
# millions and does not publish the decoder's layer widths; our decoder (two upconv+concat+conv
# stages, Dense ASPP with W/2 bottleneck and W/4 growth, three halving upconv stages) is one
# reading of Fig. fig28. For small encoders the decoder dominates (Model 1: 1.16 M encoder +
# 2.51 M decoder = 3.66 M vs the paper's 3 M; MobileNetV2-50 at W=128: 0.69 M + 1.96 M = 2.65 M
# vs 2 M), for large ones the encoder does and we land within 10 % of the paper.
#   (encoder, decoder width): (ours total, paper total)
DSN_PARAMS = {
    ("grasp", 256): (2_771_737, 3_000_000),
    ("model1", 256): (3_662_585, 3_000_000),
    ("model2", 256): (6_515_569, 6_000_000),
    ("model3", 256): (12_619_409, 12_000_000),
    ("mobilenetv2-050", 128): (2_650_041, 2_000_000),
    ("mobilenetv2-050", 256): (5_443_761, 5_000_000),
    ("mobilenetv2-140", 256): (10_504_945, 10_000_000),
    ("mobilenetv2-140", 512): (20_019_553, 20_000_000),
    ("densenet121", 256): (11_772_145, 12_000_000),
}
# Encoder alone against the paper's t (Table tab:netarch: 0.3 / 1 / 3 / 9 M). The paper's text
# (k, theta and the filter distribution 32 / 164 / 96 / 128, "first convolutions of the dense
# blocks 2x the current filters") does not fix every layer width, so t is not reproducible
# exactly: Model 2 has 3.72 M here against t = 3 M, the others round to the paper's figure.
ENCODER_PARAMS = {"grasp": 301_224, "model1": 1_157_512, "model2": 3_715_584, "model3": 9_340_192}


ROWS = depth_info_rows()


def test_every_dsn_row_is_pinned():
    assert {(r["encoder"], r["decoder_width"]) for r in ROWS} == set(DSN_PARAMS)


@pytest.mark.parametrize("row", ROWS, ids=lambda r: f"{r['encoder']}-{r['decoder_width']}")
def test_parameter_counts_pinned_with_paper_table_alongside(row):
    key = (row["encoder"], row["decoder_width"])
    assert key in DSN_PARAMS, f"new DSN row {key}: measure it and add it to DSN_PARAMS"
    ours, paper = DSN_PARAMS[key]
    assert row["params"] == ours, row
    assert row["paper_params"] == paper, row  # the figure dsnvo depth info prints beside ours


@pytest.mark.parametrize("name", ["model1", "model2", "model3", "grasp"])
def test_encoder_only_counts_pinned(name):
    n = count_parameters(build_encoder(name))
    assert n == ENCODER_PARAMS[name], n
    assert row_paper_t(name) == PAPER_ENCODER_PARAMS[name]


def row_paper_t(name: str) -> int:
    """The paper's t (Table tab:netarch; the grasp network: 0.3 M in the text)."""
    return {"grasp": 300_000, "model1": 1_000_000, "model2": 3_000_000, "model3": 9_000_000}[name]


def test_depth_info_table_and_cli():
    from dsnvo.cli import main

    text = format_depth_info("model1")
    assert "model1" in text and "3 M" in text
    assert main(["depth", "info", "--encoder", "model1", "--decoder-width", "128"]) == 0
    assert main(["depth", "info", "--encoder", "nope"]) == 2
