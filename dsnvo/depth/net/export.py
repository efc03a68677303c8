"""``dsnvo depth export``: a dsnvo checkpoint as a self-contained ONNX or TorchScript network.

The exported network takes what any depth network of the ``onnx:`` / ``torchscript:``
providers takes, a (1, 3, H, W) float RGB image in [0, 1] at the checkpoint's input
size, and returns depth in metres for the training camera's focal length, with the
checkpoint's range calibration inside the graph. With an uncertainty head it also
returns ``sigma_rel``, the one-sigma relative to the depth (the DSN provider's ``sqrt(2) b``;
the provider multiplies it by the depth after resizing both, as ``dsn`` does). The ONNX file
carries what the ``onnx:`` provider needs as metadata (``dsnvo.input``: rgb or grey,
``dsnvo.output``: depth, ``dsnvo.fx_px``: the training focal length in input pixels,
for the same focal-length correction as ``dsn``), so ``onnx:FILE`` gives the shipped
DSN's depth with no option.

The calibration (a piecewise-linear map in log depth with slope 1 beyond its end
knots, :func:`~dsnvo.depth.net.calibration.apply_range_calibration`) is written as a sum of
hinges, ``y0 + (l - x0) + sum_k dslope_k relu(l - x_k)``, which every exporter and
runtime supports.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from dsnvo.core.errors import ConfigError

__all__ = ["EXPORT_FORMATS", "ExportedDSN", "export_network"]

#: ``dsnvo depth export --format`` choices
EXPORT_FORMATS = ("onnx", "torchscript")


def _hinges(cal: dict | None) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(knots x_k, slope changes at them, x0, y0) of the calibration in log depth; identity for None."""
    if not cal:
        return np.zeros(0), np.zeros(0), 0.0, 0.0
    x = np.asarray(cal["log_pred"], np.float64)
    y = np.asarray(cal["log_true"], np.float64)
    seg = np.diff(y) / np.diff(x)
    slopes = np.concatenate([[1.0], seg, [1.0]])  # before x0, between the knots, after the last
    return x, np.diff(slopes), float(x[0]), float(y[0])


class ExportedDSN(torch.nn.Module):
    """``image (1, 3, H, W) RGB [0, 1] -> depth (1, 1, H, W) m [, sigma_rel]``: the network, its range
    calibration and (with an uncertainty head) its relative sigma (sigma / depth), as the ``dsn``
    provider computes them before the focal-length correction and the resize to the frame."""

    def __init__(self, net, calibration: dict | None, has_sigma: bool):
        super().__init__()
        self.net = net.eval()
        self.has_sigma = bool(has_sigma)
        xk, dk, x0, y0 = _hinges(calibration)
        self.calibrated = len(xk) > 0
        self.register_buffer("xk", torch.tensor(xk, dtype=torch.float32).view(-1, 1, 1, 1))
        self.register_buffer("dk", torch.tensor(dk, dtype=torch.float32).view(-1, 1, 1, 1))
        self.offset = y0 - x0

    def forward(self, image):
        """(1, 3, H, W) RGB in [0, 1] -> depth (1, 1, H, W) metres, and sigma / depth with an uncertainty head."""
        out = self.net(image)
        depth, log_b = (out[0], out[1]) if self.has_sigma else (out, None)
        if self.calibrated:
            ok = depth > 0
            ld = torch.log(torch.clamp(depth, min=1e-6))
            lt = ld + self.offset + (self.dk * torch.relu(ld - self.xk)).sum(0, keepdim=True)
            depth = torch.where(ok, torch.exp(lt), torch.zeros_like(depth))
        if log_b is None:
            return depth
        return depth, 1.4142135623730951 * torch.exp(log_b)  # sigma / depth


def export_network(checkpoint=None, fmt: str = "onnx", out=None) -> tuple[Path, dict]:
    """Write the DSN of ``checkpoint`` (default: the shipped one) as ``fmt`` to ``out``.

    Returns ``(path, meta)``; ``meta`` is what the ONNX file's metadata says (input mode,
    output, focal length, input size, outputs). The export is checked against the
    ``dsn`` provider's computation on a random image (max difference, metres, in
    ``meta["check_max_abs_m"]``).
    """
    from .checkpoint import load_checkpoint
    from .dsn import DepthAndUncertainty
    from .engine import OPSET
    from ..providers.base import DEFAULT_CHECKPOINT

    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    if not out:
        raise ConfigError("--out FILE is required")
    ckpt = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    model, meta = load_checkpoint(ckpt, "cpu")
    if meta.get("sparse_input"):
        raise ConfigError(f"{ckpt}: a sparse-input checkpoint takes two inputs; export takes single-image networks")
    has_sigma = bool(meta.get("uncertainty", False))
    net = DepthAndUncertainty(model) if has_sigma else model
    wrapped = ExportedDSN(net, meta.get("calibration"), has_sigma).eval()
    h, w = (int(v) for v in meta["input_size"])
    x = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        ref = wrapped(x)
    ref = ref if isinstance(ref, tuple) else (ref,)
    info = {"dsnvo.input": "grey" if meta.get("input_mode") == "grey" else "rgb", "dsnvo.output": "depth",
            "dsnvo.size": f"{w}x{h}", "dsnvo.outputs": "depth,sigma_rel" if has_sigma else "depth",
            "dsnvo.checkpoint": ckpt.name}
    if meta.get("fx_px"):
        info["dsnvo.fx_px"] = f"{float(meta['fx_px']):.6f}"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            if fmt == "onnx":
                import onnx

                names = ["depth", "sigma_rel"] if has_sigma else ["depth"]
                torch.onnx.export(wrapped, (x,), str(tmp), input_names=["image"], output_names=names,
                                  opset_version=OPSET, do_constant_folding=True, dynamo=False)
                m = onnx.load(str(tmp))
                for k, v in info.items():
                    p = m.metadata_props.add()
                    p.key, p.value = k, v
                onnx.save(m, str(tmp))
                import onnxruntime as ort

                got = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"]).run(None, {"image": x.numpy()})
            else:
                ts = torch.jit.trace(wrapped, (x,), check_trace=False)
                torch.jit.save(ts, str(tmp), _extra_files={"dsnvo.json": json.dumps(info)})
                got = torch.jit.load(str(tmp))(x)
                got = [g.numpy() for g in (got if isinstance(got, tuple) else (got,))]
        err = max(float(np.abs(np.asarray(g) - r.numpy()).max()) for g, r in zip(got, ref))
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    info["check_max_abs_m"] = err
    return out, info
