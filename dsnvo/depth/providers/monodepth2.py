"""Monodepth2 checkpoints (Godard et al., ICCV 2019): ``--depth monodepth2:DIR``.

A Monodepth2 model folder holds ``encoder.pth`` (a ResNet-18 encoder's state dict plus the
training input ``height`` / ``width`` and ``use_stereo``) and ``depth.pth`` (its depth
decoder's). The two networks are written here in plain torch with the module structure
those state dicts are keyed by (torchvision's ResNet under ``encoder.``; the decoder's
convolutions as ``decoder.N`` in the order upconv (4, 0), (4, 1), (3, 0), ... (0, 1), then
dispconv 0..3, each a reflection-padded 3x3 convolution, ELU after the upconvs), so the
published weights load with ``strict=True``. The weights themselves are not shipped and
cannot be downloaded here: point ``DIR`` at a folder you have.

Output: the sigmoid disparity at the input resolution, mapped to depth with Monodepth2's
convention ``depth = 1 / (1/max + (1/min - 1/max) disp)`` (min 0.1 m, max 100 m), then
multiplied by ``scale``: 5.4 (its stereo scale factor, the KITTI baseline over the
training's 0.1) for a model trained with stereo (``use_stereo`` in ``encoder.pth``, or
``scale=stereo``); a monocular model's depth has no metric scale (``ref=stereo|gt`` rescales
it per frame, :class:`~dsnvo.depth.providers.ScaleAdapter`, or ``scale=S``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import CheckpointError, ConfigError
from dsnvo.core.types import DepthMap, Frame

__all__ = ["ResNet18Encoder", "DepthDecoder", "Monodepth2Provider", "STEREO_SCALE", "NUM_CH_ENC", "NUM_CH_DEC"]

#: Monodepth2's factor from its stereo training's baseline (0.1) to KITTI's (0.54 m)
STEREO_SCALE = 5.4
#: channels of the encoder's five feature maps and of the decoder's five stages
NUM_CH_ENC = (64, 64, 128, 256, 512)
NUM_CH_DEC = (16, 32, 64, 128, 256)


class _BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convolutions, a 1x1 projection when the shape changes)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
                           if stride != 1 or cin != cout else None)

    def forward(self, x):
        """x -> relu(bn2(conv2(relu(bn1(conv1 x)))) + shortcut x)."""
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + (x if self.downsample is None else self.downsample(x)))


class _ResNet18(nn.Module):
    """ResNet-18 with torchvision's attribute names (so its state dict keys match)."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        chans = (64, 128, 256, 512)
        cin = 64
        for k, c in enumerate(chans, start=1):
            stride = 1 if k == 1 else 2
            setattr(self, f"layer{k}", nn.Sequential(_BasicBlock(cin, c, stride), _BasicBlock(c, c, 1)))
            cin = c
        self.fc = nn.Linear(512, 1000)  # unused; in the published state dict


class ResNet18Encoder(nn.Module):
    """Monodepth2's encoder: ImageNet-style normalisation ``(x - 0.45) / 0.225``, then the ResNet's
    five feature maps (after conv1/bn1/relu, and after layer1..layer4)."""

    def __init__(self):
        super().__init__()
        self.encoder = _ResNet18()

    def forward(self, image):
        """(B, 3, H, W) RGB in [0, 1] -> five feature maps at 1/2 .. 1/32 of the size."""
        e = self.encoder
        x = (image - 0.45) / 0.225
        f = [e.relu(e.bn1(e.conv1(x)))]
        f.append(e.layer1(e.maxpool(f[-1])))
        f.append(e.layer2(f[-1]))
        f.append(e.layer3(f[-1]))
        f.append(e.layer4(f[-1]))
        return f


class _Conv3x3(nn.Module):
    """Reflection-padded 3x3 convolution (``.conv``)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(cin, cout, 3)

    def forward(self, x):
        """x -> conv(pad x)."""
        return self.conv(self.pad(x))


class _ConvBlock(nn.Module):
    """A :class:`_Conv3x3` followed by ELU (``.conv.conv``)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = _Conv3x3(cin, cout)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        """x -> elu(conv x)."""
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Monodepth2's depth decoder with skips; ``forward`` returns the scale-0 sigmoid disparity."""

    def __init__(self, num_ch_enc=NUM_CH_ENC, scales=(0, 1, 2, 3)):
        super().__init__()
        self.scales = tuple(scales)
        self.index: dict[tuple, int] = {}
        mods = []
        for i in range(4, -1, -1):
            cin = num_ch_enc[-1] if i == 4 else NUM_CH_DEC[i + 1]
            self.index[("upconv", i, 0)] = len(mods)
            mods.append(_ConvBlock(cin, NUM_CH_DEC[i]))
            cin = NUM_CH_DEC[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.index[("upconv", i, 1)] = len(mods)
            mods.append(_ConvBlock(cin, NUM_CH_DEC[i]))
        for s in self.scales:
            self.index[("dispconv", s)] = len(mods)
            mods.append(_Conv3x3(NUM_CH_DEC[s], 1))
        self.decoder = nn.ModuleList(mods)

    def forward(self, features):
        """The encoder's five feature maps -> (B, 1, H, W) disparity in (0, 1) at the input size."""
        x = features[-1]
        disp = None
        for i in range(4, -1, -1):
            x = self.decoder[self.index[("upconv", i, 0)]](x)
            x = [F.interpolate(x, scale_factor=2, mode="nearest")]
            if i > 0:
                x.append(features[i - 1])
            x = self.decoder[self.index[("upconv", i, 1)]](torch.cat(x, 1))
            if i == 0:
                disp = torch.sigmoid(self.decoder[self.index[("dispconv", 0)]](x))
        return disp


def disp_to_depth(disp: np.ndarray, min_depth: float = 0.1, max_depth: float = 100.0) -> np.ndarray:
    """Monodepth2's sigmoid disparity -> depth (its training units): ``1 / (1/max + (1/min - 1/max) disp)``."""
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (lo + (hi - lo) * np.asarray(disp, np.float64))


def _load(path: Path, what: str) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path}: {what} not found (a Monodepth2 folder holds encoder.pth and depth.pth)")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a loadable state dict ({first})") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: not a state dict")
    return obj


class Monodepth2Provider:
    """``monodepth2:DIR`` (module docstring).

    Parameters
    ----------
    folder : the folder with ``encoder.pth`` and ``depth.pth``. scale : depth factor, "stereo"
    (5.4) or None (5.4 when ``encoder.pth`` says ``use_stereo``, else unknown: relative depth).
    min_depth, max_depth : the disparity convention's bounds, metres. threads : torch CPU threads.
    """

    has_sigma = False

    def __init__(self, folder, scale=None, min_depth: float = 0.1, max_depth: float = 100.0, threads=None):
        from .base import set_threads

        set_threads(threads)
        self.dir = Path(folder)
        enc = _load(self.dir / "encoder.pth", "encoder.pth")
        dec = _load(self.dir / "depth.pth", "depth.pth")
        self.encoder, self.decoder = ResNet18Encoder().eval(), DepthDecoder().eval()
        want = self.encoder.state_dict()
        try:
            self.encoder.load_state_dict({k: v for k, v in enc.items() if k in want}, strict=True)
            self.decoder.load_state_dict(dec, strict=True)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0][:160]
            raise CheckpointError(f"{self.dir}: not a Monodepth2 ResNet-18 model ({first})") from None
        self.size = (int(enc.get("height", 192)), int(enc.get("width", 640)))
        stereo_trained = bool(enc.get("use_stereo", False))
        if scale == "stereo" or (scale is None and stereo_trained):
            self.scale = STEREO_SCALE
        elif scale is None:
            self.scale = None
        else:
            self.scale = float(scale)
        if not 0 < min_depth < max_depth:
            raise ConfigError(f"monodepth2: min depth {min_depth} and max depth {max_depth} must satisfy 0 < min < max")
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.metric = self.scale is not None
        self.grey_input = False  # trained on colour
        self.name = f"monodepth2:{self.dir}"
        sc = (f"x{self.scale:g}" + (" (stereo-trained)" if stereo_trained and self.scale == STEREO_SCALE else "")
              if self.scale is not None else "scale unknown (monocular model)")
        self.notes = [f"Monodepth2 ResNet-18 from {self.dir}, input {self.size[1]}x{self.size[0]}, disparity -> depth "
                      f"in [{self.min_depth:g}, {self.max_depth:g}] m, {sc}; no focal-length correction"]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` at its resolution (metres when ``metric``; ``camera`` is not used)."""
        from .base import resize_depth, to_tensor, check_depth_units, frame_rgb, sanitize_depth

        x = to_tensor(frame_rgb(frame), self.size)
        with torch.inference_mode():
            disp = self.decoder(self.encoder(x))[0, 0].numpy()
        d = disp_to_depth(disp, self.min_depth, self.max_depth) * (self.scale or 1.0)
        h, w = frame.shape
        d = sanitize_depth(resize_depth(d.astype(np.float32), w, h))
        if self.metric:
            check_depth_units(d, self.name)
        return DepthMap(d)
