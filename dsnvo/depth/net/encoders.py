"""DSN feature-extraction networks (encoders), written from scratch in plain PyTorch.

Every encoder maps an image ``(B, C_in, H, W)`` to five feature maps at strides
2, 4, 8, 16 and 32 (the skip connections of the DSN decoder) and exposes their
channel counts in ``.channels``.  ``H`` and ``W`` must be multiples of 32.

Encoders (paper section "Network Architecture", Table ``tab:netarch`` and the
encoder comparison Table ``tab:nets``):

``grasp``
    The modified robotic-grasp CNN of Ribeiro et al. (Fig. ``figgrasp``): four
    3x3 convolutions with {32, 164, 96, 128} filters, each followed by batch
    norm, ReLU and 2x2 max pooling (the first convolution has stride 2 instead
    of a pooling stage); flatten, FC and output layers removed.
``model1`` / ``model2`` / ``model3``
    The dense variants of Table ``tab:netarch``: initial 3x3 stride-2 conv (32
    filters), 3x3 stride-2 max pooling, four dense blocks of 6-12-18-16 /
    6-12-18-14 / 6-12-24-18 pairs of 3x3 convs with growth rate k = 6 / 16 / 24,
    separated by transition layers (3x3 conv to 96 filters + 2x2 max pooling).
    Each pair is BN-ReLU-conv3x3(2k)-BN-ReLU-conv3x3(k) ("the first convolutions
    ... are set up with 2x the current number of filters"), its output
    concatenated to the block input (theta = 1: no compression).
    Interpretation note: the paper also lists "164 filters for the dense blocks";
    an extra 164-filter entry convolution per block would give 2.2 / 5.3 / 11.6 M
    encoder parameters against the paper's t = 1 / 3 / 9 M, while the reading above
    gives 1.14 / 3.69 / 9.30 M, so the 164-filter entry convolution is not used.
``mobilenetv2-050`` / ``mobilenetv2-140``
    MobileNetV2 (Sandler et al. 2018) with width multiplier 0.5 / 1.4, inverted
    residual blocks (expansion 6, ReLU6), final 1x1 conv to 1280 (x1.4 for 1.4),
    classifier removed.
``densenet121``
    DenseNet-121 (Huang et al. 2017): growth 32, blocks 6-12-24-16, bottleneck
    1x1 (4k) + 3x3 (k), transitions with compression 0.5 and 2x2 average pooling,
    7x7 stride-2 stem; classifier removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
import torch.nn.functional as F


def _conv_bn_relu(cin: int, cout: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


# --------------------------------------------------------------------------- grasp CNN
class GraspEncoder(nn.Module):
    """Modified Ribeiro et al. grasp-detection CNN, filters {32, 164, 96, 128}."""

    def __init__(self, in_channels: int = 3, filters=(32, 164, 96, 128)):
        super().__init__()
        f1, f2, f3, f4 = filters
        self.conv1 = _conv_bn_relu(in_channels, f1, 3, stride=2)  # H/2
        self.conv2 = _conv_bn_relu(f1, f2)  # H/4 (after pool)
        self.conv3 = _conv_bn_relu(f2, f3)  # H/8
        self.conv4 = _conv_bn_relu(f3, f4)  # H/16
        self.channels = (f1, f2, f3, f4, f4)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, C_in, H, W) -> features at strides 2, 4, 8, 16, 32 with ``self.channels`` channels."""
        s2 = self.conv1(x)
        s4 = self.conv2(F.max_pool2d(s2, 2))
        s8 = self.conv3(F.max_pool2d(s4, 2))
        s16 = self.conv4(F.max_pool2d(s8, 2))
        s32 = F.max_pool2d(s16, 2)
        return [s2, s4, s8, s16, s32]


# --------------------------------------------------------------------------- dense Models 1-3
class _DensePair(nn.Module):
    """BN-ReLU-conv3x3(2k)-BN-ReLU-conv3x3(k); output concatenated to the input."""

    def __init__(self, cin: int, k: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.BatchNorm2d(cin),
            nn.ReLU(inplace=True),
            nn.Conv2d(cin, 2 * k, 3, padding=1, bias=False),
            nn.BatchNorm2d(2 * k),
            nn.ReLU(inplace=True),
            nn.Conv2d(2 * k, k, 3, padding=1, bias=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C + k, H, W): the input with the pair's ``k`` new channels appended."""
        return torch.cat([x, self.body(x)], 1)


def _dense_block(cin: int, k: int, n: int, pair=_DensePair) -> tuple[nn.Sequential, int]:
    layers = []
    c = cin
    for _ in range(n):
        layers.append(pair(c, k))
        c += k
    return nn.Sequential(*layers), c


class DenseModelEncoder(nn.Module):
    """Models 1/2/3 of Table netarch (growth ``k``, ``blocks`` pairs per dense block)."""

    def __init__(self, k: int, blocks: tuple[int, int, int, int], in_channels: int = 3, init: int = 32, transition: int = 96):
        super().__init__()
        self.stem = _conv_bn_relu(in_channels, init, 3, stride=2)
        self.block1, c = _dense_block(init, k, blocks[0])
        self.trans1 = _conv_bn_relu(c, transition)
        self.block2, c = _dense_block(transition, k, blocks[1])
        self.trans2 = _conv_bn_relu(c, transition)
        self.block3, c = _dense_block(transition, k, blocks[2])
        self.trans3 = _conv_bn_relu(c, transition)
        self.block4, c = _dense_block(transition, k, blocks[3])
        self.norm4 = nn.Sequential(nn.BatchNorm2d(c), nn.ReLU(inplace=True))
        self.channels = (init, transition, transition, transition, c)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, C_in, H, W) -> features at strides 2, 4, 8, 16, 32 with ``self.channels`` channels."""
        s2 = self.stem(x)
        s4 = self.trans1(self.block1(F.max_pool2d(s2, 3, stride=2, padding=1)))
        s8 = self.trans2(self.block2(F.max_pool2d(s4, 2)))
        s16 = self.trans3(self.block3(F.max_pool2d(s8, 2)))
        s32 = self.norm4(self.block4(F.max_pool2d(s16, 2)))
        return [s2, s4, s8, s16, s32]


# --------------------------------------------------------------------------- MobileNetV2
def _make_divisible(v: float, divisor: int = 8) -> int:
    new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
    if new_v < 0.9 * v:
        new_v += divisor
    return new_v


class _InvertedResidual(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, expand: int):
        super().__init__()
        hidden = int(round(cin * expand))
        layers: list[nn.Module] = []
        if expand != 1:
            layers += [nn.Conv2d(cin, hidden, 1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU6(inplace=True)]
        layers += [
            nn.Conv2d(hidden, hidden, 3, stride, 1, groups=hidden, bias=False),
            nn.BatchNorm2d(hidden),
            nn.ReLU6(inplace=True),
            nn.Conv2d(hidden, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Expand, depthwise conv, project; plus the input when shapes match (stride 1, cin == cout)."""
        y = self.body(x)
        return x + y if self.residual else y


class MobileNetV2Encoder(nn.Module):
    """MobileNetV2 feature extractor with width multiplier ``width``."""

    # (expansion t, channels c, repeats n, stride s) of Sandler et al. Table 2
    SETTINGS = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1))

    def __init__(self, width: float = 1.0, in_channels: int = 3):
        super().__init__()
        cin = _make_divisible(32 * width)
        last = _make_divisible(1280 * max(1.0, width))
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, cin, 3, 2, 1, bias=False), nn.BatchNorm2d(cin), nn.ReLU6(inplace=True)
        )
        stages: list[nn.Module] = []
        chans: list[int] = []
        for t, c, n, s in self.SETTINGS:
            cout = _make_divisible(c * width)
            blocks = []
            for i in range(n):
                blocks.append(_InvertedResidual(cin, cout, s if i == 0 else 1, t))
                cin = cout
            stages.append(nn.Sequential(*blocks))
            chans.append(cout)
        self.stages = nn.ModuleList(stages)
        self.head = nn.Sequential(nn.Conv2d(cin, last, 1, bias=False), nn.BatchNorm2d(last), nn.ReLU6(inplace=True))
        # skips: stage 0 (s2), 1 (s4), 2 (s8), 4 (s16), head (s32)
        self.channels = (chans[0], chans[1], chans[2], chans[4], last)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, C_in, H, W) -> features at strides 2, 4, 8, 16, 32 with ``self.channels`` channels."""
        x = self.stem(x)
        feats = []
        for i, st in enumerate(self.stages):
            x = st(x)
            if i in (0, 1, 2, 4):
                feats.append(x)
        feats.append(self.head(x))
        return feats


# --------------------------------------------------------------------------- DenseNet-121
class _Bottleneck(nn.Module):
    def __init__(self, cin: int, k: int, bn_size: int = 4):
        super().__init__()
        self.body = nn.Sequential(
            nn.BatchNorm2d(cin),
            nn.ReLU(inplace=True),
            nn.Conv2d(cin, bn_size * k, 1, bias=False),
            nn.BatchNorm2d(bn_size * k),
            nn.ReLU(inplace=True),
            nn.Conv2d(bn_size * k, k, 3, padding=1, bias=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C + k, H, W): the input with the bottleneck's ``k`` new channels appended."""
        return torch.cat([x, self.body(x)], 1)


class DenseNet121Encoder(nn.Module):
    """DenseNet-121 (growth 32, blocks 6-12-24-16, compression 0.5)."""

    def __init__(self, in_channels: int = 3, k: int = 32, blocks=(6, 12, 24, 16), init: int = 64):
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, init, 7, 2, 3, bias=False), nn.BatchNorm2d(init), nn.ReLU(inplace=True)
        )
        c = init
        self.blocks = nn.ModuleList()
        self.transitions = nn.ModuleList()
        chans = [init]
        for i, n in enumerate(blocks):
            blk, c = _dense_block(c, k, n, pair=_Bottleneck)
            self.blocks.append(blk)
            if i < len(blocks) - 1:
                self.transitions.append(
                    nn.Sequential(nn.BatchNorm2d(c), nn.ReLU(inplace=True), nn.Conv2d(c, c // 2, 1, bias=False), nn.AvgPool2d(2))
                )
                c //= 2
                chans.append(c)
        self.norm5 = nn.Sequential(nn.BatchNorm2d(c), nn.ReLU(inplace=True))
        # s2 stem (64), s4 pool0 (64), s8 transition1 (128), s16 transition2 (256), s32 norm5 (1024)
        self.channels = (init, init, chans[1], chans[2], c)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, C_in, H, W) -> features at strides 2, 4, 8, 16, 32 with ``self.channels`` channels."""
        s2 = self.stem(x)
        x = F.max_pool2d(s2, 3, 2, 1)
        s4 = x
        x = self.transitions[0](self.blocks[0](x))
        s8 = x
        x = self.transitions[1](self.blocks[1](x))
        s16 = x
        x = self.transitions[2](self.blocks[2](x))
        s32 = self.norm5(self.blocks[3](x))
        return [s2, s4, s8, s16, s32]


# --------------------------------------------------------------------------- table
@dataclass(frozen=True)
class EncoderSpec:
    """One encoder of the paper's Table tab:nets.

    ``paper_params`` maps decoder width (the table's "Features" column) to the
    paper's total DSN size in parameters; ``default_width`` is the width used
    when none is given.
    """

    name: str
    label: str
    paper_params: dict
    default_width: int = 256


ENCODERS: dict[str, EncoderSpec] = {
    "grasp": EncoderSpec("grasp", "Fig. figgrasp CNN", {256: 3_000_000}),
    "model1": EncoderSpec("model1", "Model 1 (k=6)", {256: 3_000_000}),
    "model2": EncoderSpec("model2", "Model 2 (k=16)", {256: 6_000_000}),
    "model3": EncoderSpec("model3", "Model 3 (k=24)", {256: 12_000_000}),
    "mobilenetv2-050": EncoderSpec("mobilenetv2-050", "MobileNetV2-50", {128: 2_000_000, 256: 5_000_000}, 128),
    "mobilenetv2-140": EncoderSpec("mobilenetv2-140", "MobileNetV2-140", {256: 10_000_000, 512: 20_000_000}),
    "densenet121": EncoderSpec("densenet121", "DenseNet-121", {256: 12_000_000}),
}

#: encoder-only parameter counts given in the paper's text / Table netarch (t)
PAPER_ENCODER_PARAMS = {"grasp": 300_000, "model1": 1_000_000, "model2": 3_000_000, "model3": 9_000_000}


def build_encoder(name: str, in_channels: int = 3) -> nn.Module:
    """Encoder by name (see :data:`ENCODERS`); unknown names raise ``ConfigError``."""
    from dsnvo.core.errors import ConfigError

    if name == "grasp":
        return GraspEncoder(in_channels)
    if name == "model1":
        return DenseModelEncoder(6, (6, 12, 18, 16), in_channels)
    if name == "model2":
        return DenseModelEncoder(16, (6, 12, 18, 14), in_channels)
    if name == "model3":
        return DenseModelEncoder(24, (6, 12, 24, 18), in_channels)
    if name == "mobilenetv2-050":
        return MobileNetV2Encoder(0.5, in_channels)
    if name == "mobilenetv2-140":
        return MobileNetV2Encoder(1.4, in_channels)
    if name == "densenet121":
        return DenseNet121Encoder(in_channels)
    raise ConfigError(f"unknown encoder {name!r}; valid: {', '.join(ENCODERS)}")
