"""``onnx:FILE``: any depth network exported to ONNX, run by ONNX Runtime on the CPU.

The input is the model's first input, (1, 3, H, W) float: the frame's RGB (``input=rgb``)
or its grey image replicated to three channels (``input=grey``), resized to H x W
(INTER_AREA), in [0, 1] and then ``(x - mean) / std`` per channel when the model says so.
H x W comes from the model's input shape when it is fixed, else from ``size=WxH``, else
the frame size rounded down to a multiple of 32. The first output is the map
(``output=depth|inverse|disparity``, converted to metres as by ``torchscript:``, with
``scale=S``); an output named ``sigma`` is taken as its per-pixel standard deviation in
the same units; one named ``sigma_rel`` as its standard deviation relative to the depth
(resized, then multiplied by the depth: what ``dsnvo depth export`` writes).

What the model says about itself comes from its metadata (``dsnvo depth export`` writes
them): ``dsnvo.input`` (rgb|grey), ``dsnvo.output``, ``dsnvo.scale``, ``dsnvo.mean`` /
``dsnvo.std`` (three comma-separated numbers) and ``dsnvo.fx_px``, the focal length (in
pixels of the network input) of the camera it was trained on: depth is then multiplied by
``f_in / fx_px`` for the camera at hand, as for ``dsn``. Options in the spec override
the metadata.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import CheckpointError, ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame

from .base import resize_depth, round32, check_depth_units, network_rgb, sanitize_depth
from .network import output_note, output_scale

#: options of ``onnx:FILE,KEY=VALUE...``
ONNX_OPTIONS = {"input", "size", "output", "scale", "ref"}


def _triple(text: str, what: str, path) -> np.ndarray:
    try:
        v = np.array([float(t) for t in str(text).split(",")], np.float32)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,):
        raise CheckpointError(f"{path}: metadata {what} must be three numbers, got {text!r}")
    return v


class OnnxProvider:
    """A depth network in an ONNX file (module docstring).

    Parameters
    ----------
    path : the ``.onnx`` file. input : "rgb" or "grey" (None: the metadata's, else rgb).
    size : (w, h) network input when the model's shape is not fixed. output : "depth", "inverse"
    or "disparity" (None: the metadata's, else depth). scale : the factor of the conversion
    (None: the metadata's; see :class:`~.network.TorchScriptProvider`). threads : ONNX Runtime
    intra-op threads (None: its default).
    """

    def __init__(self, path, *, input: str | None = None, size: tuple[int, int] | None = None,
                 output: str | None = None, scale: float | None = None, threads: int | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise CheckpointError(f"{self.path}: ONNX file not found")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads) if threads else 0
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        except Exception as exc:
            first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
            raise CheckpointError(f"{self.path}: not a loadable ONNX model ({first})") from None
        meta = dict(self.session.get_modelmeta().custom_metadata_map or {})
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        shape = list(inp.shape)
        if len(shape) != 4 or shape[1] not in (3, "3"):
            raise CheckpointError(f"{self.path}: first input {inp.name} has shape {shape}; expected (1, 3, H, W)")
        fixed = isinstance(shape[2], int) and isinstance(shape[3], int) and shape[2] > 0 and shape[3] > 0
        self.size_hw = (int(shape[2]), int(shape[3])) if fixed else (None if size is None else (size[1], size[0]))
        if fixed and size is not None and tuple(size) != (shape[3], shape[2]):
            raise ConfigError(f"onnx:{self.path}: size={size[0]}x{size[1]} but the model's input is fixed at "
                              f"{shape[3]}x{shape[2]}")
        self.input_mode = input or meta.get("dsnvo.input", "rgb")
        self.output = output or meta.get("dsnvo.output", "depth")
        if self.input_mode not in ("rgb", "grey"):
            raise ConfigError(f"onnx:{self.path}: input must be rgb or grey, got {self.input_mode!r}")
        if self.output not in ("depth", "inverse", "disparity"):
            raise ConfigError(f"onnx:{self.path}: output must be depth, inverse or disparity, got {self.output!r}")
        if scale is None and "dsnvo.scale" in meta:
            scale = float(meta["dsnvo.scale"])
        self.scale = scale
        self.mean = _triple(meta["dsnvo.mean"], "dsnvo.mean", self.path) if "dsnvo.mean" in meta else None
        self.std = _triple(meta["dsnvo.std"], "dsnvo.std", self.path) if "dsnvo.std" in meta else None
        self.f_train = float(meta["dsnvo.fx_px"]) if "dsnvo.fx_px" in meta else None
        outs = [o.name for o in self.session.get_outputs()]
        self.sigma_rel = "sigma" not in outs and "sigma_rel" in outs
        self.sigma_index = outs.index("sigma") if "sigma" in outs else outs.index("sigma_rel") if self.sigma_rel else None
        self.has_sigma = self.sigma_index is not None
        self.grey_input = self.input_mode == "grey"
        self.name = f"onnx:{self.path}"
        self.metric = self.output in ("depth", "disparity") or scale is not None
        size_txt = (f"input {self.size_hw[1]}x{self.size_hw[0]}" if self.size_hw else "input: frame size rounded to 32")
        self.notes = [f"ONNX {self.path.name} ({ort.__version__} CPU), {self.input_mode} {size_txt}, "
                      f"{output_note(self.output, scale)}"
                      + (f"; depth scaled by f_in/{self.f_train:.1f}px for the camera's focal length" if self.f_train else "")
                      + (f"; per-pixel sigma from its '{'sigma_rel' if self.sigma_rel else 'sigma'}' output"
                         if self.has_sigma else "")
                      + ("; input normalised by the model's mean/std" if self.mean is not None else "")]

    def _input(self, frame: Frame) -> tuple[np.ndarray, tuple[int, int]]:
        import cv2

        h, w = frame.shape
        size = self.size_hw or (round32(h), round32(w))
        rgb = network_rgb(frame, self.grey_input)
        if rgb.shape[:2] != size:
            rgb = cv2.resize(rgb, (size[1], size[0]), interpolation=cv2.INTER_AREA)
        x = rgb.astype(np.float32) / 255.0
        if self.mean is not None:
            x = x - self.mean
        if self.std is not None:
            x = x / self.std
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None]), size

    def focal_factor(self, camera: PinholeCamera | None, size_hw) -> float:
        """``f_in / fx_px`` for ``camera`` at the input size (1 without ``dsnvo.fx_px`` or camera)."""
        if not self.f_train or camera is None:
            return 1.0
        c = camera.resized(size_hw[1], size_hw[0])
        return float(np.sqrt(c.fx * c.fy) / self.f_train)

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth (and sigma, with a ``sigma`` output) of ``frame`` at its resolution: metres, or
        relative when the scale is unknown (``metric=False``)."""
        x, size = self._input(frame)
        outs = self.session.run(None, {self.input_name: x})
        out = np.squeeze(np.asarray(outs[0], np.float32))
        if out.shape != tuple(size):
            raise DepthError(f"depth provider {self.name}: network output shape {out.shape} != input size {tuple(size)}")
        scale = output_scale(self.output, self.scale, camera, size[1], self.name)
        s = (1.0 if scale is None else scale) * self.focal_factor(camera, size)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = s * out if self.output == "depth" else np.where(out > 0, s / out, 0.0)
        h, w = frame.shape
        d = sanitize_depth(resize_depth(sanitize_depth(d), w, h))
        if scale is not None:
            check_depth_units(d, self.name)
        sigma = None
        if self.sigma_index is not None and self.output == "depth":
            sg = np.squeeze(np.asarray(outs[self.sigma_index], np.float32))
            if self.sigma_rel:  # relative: resized, then times the (resized) depth
                sigma = sanitize_depth(resize_depth(sanitize_depth(sg), w, h) * d)
            else:
                sigma = sanitize_depth(resize_depth(sanitize_depth(sg * s), w, h))
        return DepthMap(d, sigma)
