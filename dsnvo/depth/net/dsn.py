"""DenseSIDENet (DSN): encoder + BTS-style decoder with Dense ASPP (paper Fig. fig28).

Decoder (paper section "Network Architecture"), for decoder width ``W``:

* ``up5`` / ``up4``: upconvolution blocks (nearest 2x upsampling + 3x3 conv +
  batch norm + ELU) to ``W`` and ``W/2`` filters, each followed by concatenation
  with the encoder skip of the same stride and a 3x3 conv: they replace the last
  pooling stages, so the decoder works from stride 8 on;
* Dense ASPP (Yang et al. 2018, as in Lee et al. 2019) at stride 8 with dilation
  rates 3, 6, 12, 18, 24: each layer sees the concatenation of the input and all
  previous layers (BN-ELU-1x1 conv to ``W/2``, BN-ELU-3x3 dilated conv to
  ``W/4``), fused by a 3x3 conv to ``W/2``;
* ``up3``, ``up2``, ``up1``: upconvolution blocks halving the width
  (``W/4, W/8, W/16``) with skip concatenation at strides 4 and 2;
* output: 3x3 conv to one channel, mapped to metres by ``output``:
  ``"sigmoid"`` (the paper's BTS-style ``sigmoid * max_depth``) or ``"log"``
  (``min_depth * (max_depth / min_depth) ** sigmoid``: equal resolution per
  *relative* depth step, so 60 m is represented as finely as 6 m);
* optional uncertainty head (``uncertainty=True``): a 3x3 conv to the log of
  the Laplace scale ``b`` of the log-depth error, trained with the Laplacian
  negative log-likelihood (:func:`dsnvo.depth.train.losses.laplace_nll`); the depth
  standard deviation is ``sigma = sqrt(2) * b * depth`` (first order).

The first upconvolution block has ``W = 256`` filters by default (the paper's
"initialized with only 256 filters which are decreased by a fraction of 2").
The optional sparse-depth input (paper "Depth Completion Pipeline") is a fourth
input channel holding the sparse depth divided by ``max_depth`` (0 = no sample).
The optional surface-normals head is :class:`dsnvo.depth.net.normals.NormalsHead`.
"""

from __future__ import annotations

import math

import torch
from torch import nn
import torch.nn.functional as F

from .encoders import ENCODERS, build_encoder


class UpConv(nn.Module):
    """Nearest 2x upsampling + 3x3 conv + batch norm + ELU (paper's upconvolution block)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, cin, H, W) -> (B, cout, 2H, 2W)."""
        x = F.interpolate(x, scale_factor=2.0, mode="nearest")
        return F.elu(self.bn(self.conv(x)))


def _conv_elu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.ELU(inplace=True))


class DenseASPP(nn.Module):
    """Densely connected atrous spatial pyramid pooling, dilations (3, 6, 12, 18, 24)."""

    def __init__(self, cin: int, width: int, rates=(3, 6, 12, 18, 24)):
        super().__init__()
        mid, grow = max(width // 2, 8), max(width // 4, 4)
        self.layers = nn.ModuleList()
        c = cin
        for r in rates:
            self.layers.append(
                nn.Sequential(
                    nn.BatchNorm2d(c),
                    nn.ELU(inplace=True),
                    nn.Conv2d(c, mid, 1, bias=False),
                    nn.BatchNorm2d(mid),
                    nn.ELU(inplace=True),
                    nn.Conv2d(mid, grow, 3, padding=r, dilation=r, bias=False),
                )
            )
            c += grow
        self.fuse = _conv_elu(c, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, cin, H, W) -> (B, width, H, W): each dilated layer sees the input and all previous layers' outputs."""
        feats = x
        for layer in self.layers:
            feats = torch.cat([feats, layer(feats)], 1)
        return self.fuse(feats)


class Decoder(nn.Module):
    """DSN decoder for encoder skip channels ``skips`` (strides 2..32) and width ``width``."""

    def __init__(self, skips: tuple[int, int, int, int, int], width: int = 256):
        super().__init__()
        c2, c4, c8, c16, c32 = skips
        w = width
        self.up5 = UpConv(c32, w)
        self.conv5 = _conv_elu(w + c16, w)
        self.up4 = UpConv(w, w // 2)
        self.conv4 = _conv_elu(w // 2 + c8, w // 2)
        self.daspp = DenseASPP(w // 2, w // 2)
        self.up3 = UpConv(w // 2, w // 4)
        self.conv3 = _conv_elu(w // 4 + c4, w // 4)
        self.up2 = UpConv(w // 4, w // 8)
        self.conv2 = _conv_elu(w // 8 + c2, w // 8)
        self.up1 = UpConv(w // 8, w // 16)
        self.conv1 = _conv_elu(w // 16, w // 16)
        self.out_channels = w // 16

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        """Encoder features at strides 2, 4, 8, 16, 32 -> (B, width / 16, H, W) decoder features at full resolution.

        Parameters
        ----------
        feats : list of torch.Tensor
            Five (B, C_s, H / s, W / s) maps with the channels ``skips`` given to the constructor.
        """
        s2, s4, s8, s16, s32 = feats
        x = self.conv5(torch.cat([self.up5(s32), s16], 1))
        x = self.conv4(torch.cat([self.up4(x), s8], 1))
        x = self.daspp(x)
        x = self.conv3(torch.cat([self.up3(x), s4], 1))
        x = self.conv2(torch.cat([self.up2(x), s2], 1))
        return self.conv1(self.up1(x))


class DSN(nn.Module):
    """DenseSIDENet.

    ``forward(image, sparse=None, intrinsics=None)``:

    * ``image``: (B, 3, H, W) float RGB in [0, 1], H and W multiples of 32;
    * ``sparse``: (B, 1, H, W) sparse depth in metres (0 = none), required when
      built with ``sparse_input=True``;
    * ``intrinsics``: (B, 4) ``fx, fy, cx, cy`` in pixels of the input image,
      used by the normals head only (default: ``fx = fy = 0.58 W``, centred).

    Returns depth (B, 1, H, W) in metres in ``(0, max_depth)``; with
    ``normals=True`` a tuple ``(depth, normals)`` with unit normals (B, 3, H, W)
    in the camera frame. :meth:`forward_all` returns a dict with ``depth``,
    ``log_b`` (uncertainty head, else None) and ``normals`` (else None).
    """

    OUTPUTS = ("sigmoid", "log")

    def __init__(self, encoder: str, decoder_width: int, max_depth: float = 80.0, sparse_input: bool = False, normals: bool = False,
                 output: str = "sigmoid", min_depth: float = 0.5, uncertainty: bool = False):
        super().__init__()
        self.encoder_name = encoder
        self.decoder_width = int(decoder_width)
        self.max_depth = float(max_depth)
        self.min_depth = float(min_depth)
        self.output = str(output)
        self.sparse_input = bool(sparse_input)
        self.with_normals = bool(normals)
        self.with_uncertainty = bool(uncertainty)
        self.encoder = build_encoder(encoder, 4 if sparse_input else 3)
        self.decoder = Decoder(self.encoder.channels, self.decoder_width)
        self.head = nn.Conv2d(self.decoder.out_channels, 1, 3, padding=1)
        self.sigma_head = nn.Conv2d(self.decoder.out_channels, 1, 3, padding=1) if uncertainty else None
        self.normals_head = None
        if normals:
            from .normals import NormalsHead

            self.normals_head = NormalsHead(self.decoder.out_channels)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def config(self) -> dict:
        """Constructor arguments (encoder, decoder width, depth range, heads, output mapping) as the dict stored in checkpoints."""
        return {
            "encoder": self.encoder_name,
            "decoder_width": self.decoder_width,
            "max_depth": self.max_depth,
            "sparse_input": self.sparse_input,
            "normals": self.with_normals,
            "output": self.output,
            "min_depth": self.min_depth,
            "uncertainty": self.with_uncertainty,
        }

    def to_depth(self, logits: torch.Tensor) -> torch.Tensor:
        """Head output -> metres (see ``output`` in the module docstring)."""
        if self.output == "log":
            lo, hi = math.log(self.min_depth), math.log(self.max_depth)
            return torch.exp(lo + torch.sigmoid(logits) * (hi - lo))
        return torch.sigmoid(logits) * self.max_depth

    def forward_all(self, image: torch.Tensor, sparse: torch.Tensor | None = None, intrinsics: torch.Tensor | None = None) -> dict:
        """Every output of the network.

        Parameters
        ----------
        image : torch.Tensor
            (B, 3, H, W) float RGB in [0, 1], H and W multiples of 32.
        sparse : torch.Tensor, optional
            (B, 1, H, W) sparse depth in metres (0 = no sample); zeros when the network takes sparse input and
            none is given, ignored otherwise.
        intrinsics : torch.Tensor, optional
            (B, 4) ``fx, fy, cx, cy`` in px of the normals head (default: KITTI-like).

        Returns
        -------
        dict
            ``depth`` (B, 1, H, W) metres; ``log_b`` (B, 1, H, W) log Laplace scale of the log-depth error or None
            without an uncertainty head; ``normals`` (B, 3, H, W) unit normals or None without a normals head.
        """
        x = (image - self.mean) / self.std
        if self.sparse_input:
            if sparse is None:
                sparse = torch.zeros_like(image[:, :1])
            x = torch.cat([x, sparse / self.max_depth], 1)
        feats = self.encoder(x)
        dec = self.decoder(feats)
        depth = self.to_depth(self.head(dec))
        log_b = None if self.sigma_head is None else self.sigma_head(dec).clamp(-8.0, 4.0)
        normals = None if self.normals_head is None else self.normals_head(dec, depth, image, intrinsics)
        return {"depth": depth, "log_b": log_b, "normals": normals}

    def forward(self, image: torch.Tensor, sparse: torch.Tensor | None = None, intrinsics: torch.Tensor | None = None,
                return_all: bool = False):
        """Depth (and normals) of a batch; arguments as :meth:`forward_all`.

        Returns
        -------
        torch.Tensor or tuple or dict
            (B, 1, H, W) depth in metres; ``(depth, normals)`` with a normals head; the dict of
            :meth:`forward_all` with ``return_all``.
        """
        out = self.forward_all(image, sparse, intrinsics)
        if return_all:
            return out
        if out["normals"] is None:
            return out["depth"]
        return out["depth"], out["normals"]


class DepthAndUncertainty(nn.Module):
    """``x -> (depth, log_b)`` of a DSN with an uncertainty head: the single-input,
    tuple-output form the inference engines (:mod:`dsnvo.depth.net.engine`) export and run."""

    def __init__(self, dsn: DSN):
        super().__init__()
        self.dsn = dsn

    def forward(self, image: torch.Tensor):
        """(B, 3, H, W) RGB in [0, 1] -> ``(depth, log_b)``, each (B, 1, H, W): metres and log Laplace scale."""
        out = self.dsn(image, return_all=True)
        return out["depth"], out["log_b"]


def build_dsn(
    encoder: str, decoder_width: int | None = None, max_depth: float = 80.0, sparse_input: bool = False, normals: bool = False,
    output: str = "sigmoid", min_depth: float = 0.5, uncertainty: bool = False,
) -> DSN:
    """Build a DSN with the named encoder (see :data:`dsnvo.depth.net.encoders.ENCODERS`).

    ``decoder_width`` defaults to the encoder's width in the paper's Table tab:nets
    (256, or 128 for MobileNetV2-50); it must be a multiple of 16.
    """
    from dsnvo.core.errors import ConfigError

    if encoder not in ENCODERS:
        raise ConfigError(f"unknown encoder {encoder!r}; valid: {', '.join(ENCODERS)}")
    width = ENCODERS[encoder].default_width if decoder_width is None else int(decoder_width)
    if width < 16 or width % 16:
        raise ConfigError(f"decoder width must be a positive multiple of 16, got {width}")
    if not max_depth > 0:
        raise ConfigError(f"max_depth must be > 0, got {max_depth}")
    if output not in DSN.OUTPUTS:
        raise ConfigError(f"unknown DSN output {output!r}; valid: {', '.join(DSN.OUTPUTS)}")
    if output == "log" and not 0 < min_depth < max_depth:
        raise ConfigError(f"min_depth must lie in (0, max_depth), got {min_depth}")
    return DSN(encoder, width, max_depth, sparse_input, normals, output, min_depth, uncertainty)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
