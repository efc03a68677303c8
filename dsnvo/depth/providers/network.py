"""Depth providers around a network: the DSN from a dsnvo checkpoint, any TorchScript module."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame

from ..net.calibration import apply_range_calibration
from .base import (
    DEFAULT_CHECKPOINT,
    resize_depth,
    round32,
    set_threads,
    to_tensor,
    check_depth_units,
    network_rgb,
    sanitize_depth,
)
from .simple import FolderProvider


@functools.lru_cache(maxsize=8)
def _feather(h: int, w: int, f: float) -> np.ndarray:
    """(h, w) blend weight of a zoomed crop: 0 at its edge, rising linearly to 1 over ``f`` of its
    size (computed once per crop size; read-only)."""
    yy, xx = np.mgrid[0:h, 0:w]
    a = np.clip(np.minimum.reduce([xx / (f * w), (w - 1 - xx) / (f * w), yy / (f * h), (h - 1 - yy) / (f * h)]), 0.0, 1.0)
    a.setflags(write=False)
    return a


class DSNProvider:
    """The DSN from a dsnvo checkpoint.

    Input: the frame's RGB (or grey replicated; always grey when the checkpoint's
    ``input_mode`` is ``grey``) resized to the checkpoint's ``input_size``
    (INTER_AREA); output resized back to the frame (bilinear).

    Intrinsics: a monocular network infers depth from apparent size, so for a
    camera whose focal length (in pixels of the *network input*) ``f_in`` differs
    from the training camera's ``f_train`` (checkpoint ``meta["fx_px"]``) the
    predicted depth is multiplied by ``f_in / f_train`` (an object of size ``S``
    at depth ``Z`` spans ``f S / Z`` pixels). ``f_in = sqrt(fx' fy')`` of the
    camera resized to the input size. Without ``fx_px`` in the checkpoint no
    correction is applied and ``notes`` says so.

    Uncertainty: a checkpoint with an uncertainty head (``meta["uncertainty"]``)
    fills ``DepthMap.sigma = sqrt(2) b depth`` (the standard deviation of a
    Laplace log-depth error of scale ``b``, to first order) and ``has_sigma``.

    Sparse input (depth completion, ``meta["sparse_input"]``): such a model needs
    sparse depth at inference. ``sparse=DIR`` reads one map per frame from a
    folder (as :class:`FolderProvider`; 0 = no sample); ``sparse=none`` runs it
    on an all-zero sparse channel on purpose. Without either, building the
    provider raises :class:`DepthError` instead of feeding zeros silently.

    Zoomed centre crops (``zoom``): at 320x96 a car 50 m ahead is a few pixels
    wide and the network's far depth is short on drives it did not see. With
    ``zoom=(z1, z2, ...)`` the network also runs on the centre crop of ``1/z`` the
    image size around the principal point (its row and column kept at the same
    relative place, as the training's focal-consistent zoom augmentation does),
    through the same focal-length correction (the crop's camera has ``z`` times the
    focal length at the input size, so its depth is metric as it stands); each
    crop's depth and sigma replace the previous estimate inside it, blended in log
    space over a border of ``ZOOM_FEATHER`` of the crop size (pixels invalid in either
    keep the outer estimate). Each zoom costs one more inference; the crops need the
    camera (its principal point): ``predict(frame, None)`` gives the whole image only.
    Measured with the shipped network (``benchmarks/depth_quality.py``,
    ``dsnvo/depth/weights/README.md``).

    Parameters
    ----------
    checkpoint : str or Path, optional
        dsnvo checkpoint (default: the shipped ``DEFAULT_CHECKPOINT``).
    device : str
        Torch device.
    threads : int, optional
        Torch CPU threads.
    engine : str
        Inference engine (:func:`dsnvo.depth.net.engine.make_engine`: auto, torch,
        channels_last, bf16, onnx, onnx-int8, openvino, openvino-bf16, openvino-int8).
    calib : str or Path, optional
        Folder of images calibrating ``engine="openvino-int8"`` (default: a
        synthetic drive; :func:`dsnvo.depth.net.engine.calibration_inputs`).
    sparse : str, optional
        ``DIR`` of sparse maps or ``"none"``, for sparse-input checkpoints only.
    zoom : tuple of float
        Zoom factors (> 1, increasing) of the centre crops; empty: the whole image only.
    """

    metric = True
    #: border of a zoomed crop (fraction of its width / height) over which it blends into the estimate around it
    ZOOM_FEATHER = 0.08

    def __init__(self, checkpoint=None, device: str = "cpu", threads=None, engine: str = "auto", sparse: str | None = None,
                 zoom: tuple = (), calib=None, _loaded=None):
        import torch

        from ..net.checkpoint import load_checkpoint
        from ..net.dsn import DepthAndUncertainty
        from ..net.engine import make_engine

        set_threads(threads)
        self.checkpoint = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        self.model, self.meta = _loaded if _loaded is not None else load_checkpoint(self.checkpoint, device)
        self.device = device
        self.input_size = tuple(int(x) for x in self.meta["input_size"])
        self.f_train = self.meta.get("fx_px")
        self.grey_input = self.meta.get("input_mode") == "grey"
        self.has_sigma = bool(self.meta.get("uncertainty", False))
        self.name = "dsn" if checkpoint is None else f"dsn:{self.checkpoint}"
        self.sparse_dir = None
        if self.meta.get("sparse_input"):
            if sparse is None:
                raise DepthError(
                    f"depth provider {self.name}: {self.checkpoint.name} was trained with sparse depth input; "
                    "give it sparse maps (dsn:CKPT,sparse=DIR) or run it without on purpose (sparse=none)")
            self.sparse_dir = None if sparse == "none" else FolderProvider(sparse)
        elif sparse not in (None, "none"):
            raise DepthError(f"depth provider {self.name}: {self.checkpoint.name} takes no sparse input (sparse={sparse})")
        self.zoom = tuple(float(z) for z in zoom)
        if any(not z > 1.0 for z in self.zoom) or list(self.zoom) != sorted(set(self.zoom)):
            raise DepthError(f"depth provider {self.name}: zoom factors must be > 1 and increasing, got {zoom}")
        if self.zoom and self.meta.get("sparse_input"):
            raise DepthError(f"depth provider {self.name}: zoom= does not apply to a sparse-input checkpoint")
        fl = (
            f"depth scaled by f_in/{self.f_train:.1f}px for the camera's focal length"
            if self.f_train
            else "no focal-length correction (checkpoint has no fx_px)"
        )
        self.notes = [
            f"DSN {self.meta['encoder']} (decoder {self.meta['decoder_width']}) from {self.checkpoint.name}, "
            f"input {self.input_size[1]}x{self.input_size[0]}; {fl}"
            + ("; per-pixel sigma from the uncertainty head" if self.has_sigma else "")
            + ("; range calibration from its training frames" if self.meta.get("calibration") else "")
            + (f"; zoomed centre crops x{', x'.join(f'{z:g}' for z in self.zoom)}" if self.zoom else "")
            + ("" if not self.meta.get("sparse_input") else
               f"; sparse input {'from ' + str(self.sparse_dir.dir) if self.sparse_dir else 'none (zeros, on request)'}")
        ]
        self._torch = torch
        # Inference engine (dsnvo.depth.net.engine): engine(x) -> tuple of all network outputs as numpy, depth first.
        if _loaded is not None:
            engine = "torch"  # an in-memory model under training: no export
        net = DepthAndUncertainty(self.model).eval() if self.has_sigma else self.model
        self.engine = make_engine(net, self.input_size, engine, threads=threads, device=device,
                                  checkpoint=None if _loaded is not None else self.checkpoint, notes=self.notes,
                                  calib=calib, grey=self.grey_input)
        self.notes.append(f"engine {self.engine.name}: {self.engine.description}")

    @classmethod
    def from_model(cls, model, meta: dict, name: str = "dsn(training)") -> "DSNProvider":
        """A provider around an in-memory model (validation during training)."""
        p = cls(None, device=str(next(model.parameters()).device), engine="torch", sparse="none", _loaded=(model, dict(meta)))
        p.name = name
        return p

    def focal_factor(self, camera: PinholeCamera | None) -> float:
        """``f_in / f_train`` for ``camera`` (see the class docstring); 1 without ``fx_px`` or camera."""
        if not self.f_train or camera is None:
            return 1.0
        c = camera.resized(self.input_size[1], self.input_size[0])
        return float(np.sqrt(c.fx * c.fy) / self.f_train)

    def _sparse(self, frame: Frame):
        if self.sparse_dir is None:
            return None
        import cv2

        d = self.sparse_dir.predict(frame, None).depth
        h, w = self.input_size
        # nearest-neighbour keeps samples as samples (no interpolation between them)
        return self._torch.from_numpy(cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST))[None, None].to(self.device)

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` (the network's prediction at the frame's resolution).

        Parameters
        ----------
        frame : Frame
            The frame; its RGB (or grey) image is the input.
        camera : PinholeCamera
            Its focal length corrects the depth (class docstring); may be None.

        Returns
        -------
        DepthMap
            Depth, metres (range-calibrated when the checkpoint says so), and
            sigma when the checkpoint has an uncertainty head.
        """
        dm = self._predict_image(frame, camera)
        if self.zoom and camera is not None:
            for z in self.zoom:
                dm = self._blend_zoomed(dm, frame, camera, z)
        return dm

    def _blend_zoomed(self, dm: DepthMap, frame: Frame, camera: PinholeCamera, z: float) -> DepthMap:
        """``dm`` with the depth (and sigma) of the centre crop zoomed by ``z`` blended in (class docstring)."""
        H, W = frame.shape
        w, h = max(int(round(W / z)), 8), max(int(round(H / z)), 8)
        x0 = int(np.clip(round(camera.cx - camera.cx / z), 0, W - w))
        y0 = int(np.clip(round(camera.cy - camera.cy / z), 0, H - h))
        win = (slice(y0, y0 + h), slice(x0, x0 + w))

        def crop(img):
            return None if img is None else np.ascontiguousarray(img[win])

        sub = Frame(frame.index, frame.timestamp, crop(frame.image), None, crop(frame.color))
        zd = self._predict_image(sub, camera.cropped(x0, y0, w, h))
        a = _feather(h, w, self.ZOOM_FEATHER)

        def blend(outer, inner):
            out = outer.copy()
            o, i = outer[win], inner
            ok = (o > 0) & (i > 0)
            mix = np.where(ok, np.exp(a * np.log(np.where(ok, i, 1.0)) + (1 - a) * np.log(np.where(ok, o, 1.0))), o)
            out[win] = mix.astype(outer.dtype)
            return out

        sigma = None if dm.sigma is None or zd.sigma is None else blend(dm.sigma, zd.sigma)
        return DepthMap(blend(dm.depth, zd.depth), sigma)

    def _predict_image(self, frame: Frame, camera: PinholeCamera | None) -> DepthMap:
        """The network on the whole of ``frame`` (no zoomed crops)."""
        x = to_tensor(network_rgb(frame, self.grey_input), self.input_size)
        if self.meta.get("sparse_input"):  # two inputs: eager torch (the engines take the image only)
            with self._torch.no_grad():
                o = self.model(x.to(self.device), self._sparse(frame), return_all=True)
            raw = o["depth"][0, 0].float().cpu().numpy()
            log_b = None if o["log_b"] is None else o["log_b"][0, 0].float().cpu().numpy()
        else:
            outs = self.engine(x)
            raw = outs[0][0, 0]
            log_b = outs[1][0, 0] if self.has_sigma else None
        f = self.focal_factor(camera)
        d = apply_range_calibration(raw, self.meta.get("calibration")) * f
        h, w = frame.shape
        depth = sanitize_depth(resize_depth(d, w, h))
        sigma = None
        if log_b is not None:
            b = np.exp(log_b)
            sigma = sanitize_depth(np.sqrt(2.0) * resize_depth(b, w, h) * depth)
        return DepthMap(depth, sigma)


def output_note(output: str, scale: float | None) -> str:
    """How a network output becomes metres, for the provider's notes: ``output=... (z = ..., scale=...)``."""
    how = {"depth": "z = scale*out", "inverse": "z = scale/out", "disparity": "z = scale/out"}[output]
    sc = (f"scale={scale:g}" if scale is not None else
          {"depth": "scale=1", "disparity": "scale=fx_in*baseline", "inverse": "scale unknown"}[output])
    return f"output={output} ({how}, {sc})"


def output_scale(output: str, scale: float | None, camera, w_in: int, name: str) -> float | None:
    """The factor of a network output's conversion to metres (:class:`TorchScriptProvider`): ``scale``
    when given; 1 for depth; ``fx_in * baseline`` for disparity (``w_in``: the network input's width);
    None (unknown) for inverse depth. DepthError for disparity without a baseline."""
    if scale is not None:
        return float(scale)
    if output == "depth":
        return 1.0
    if output == "disparity":
        if camera is None or not camera.baseline > 0:
            raise DepthError(f"depth provider {name}: disparity output needs scale=fx*baseline or a stereo camera")
        return camera.fx * (w_in / camera.width) * camera.baseline
    return None


class TorchScriptProvider:
    """Any network exported with ``torch.jit.trace``/``script``: ``net(image) -> map``.

    The network gets (1, 3, h, w) float RGB in [0, 1] (``input_mode="grey"``: the grey
    image in the three channels), ``(h, w)`` = ``size`` or the
    frame size rounded down to a multiple of 32, and must return a map of that
    same ``h x w`` ((1,1,h,w), (1,h,w) or (h,w); a tuple's first item is used).
    Conversion to metres by ``output``:

    * ``depth``: ``z = scale * out`` (``scale`` default 1);
    * ``inverse``: ``z = scale / out`` (scale required for metric output);
    * ``disparity``: ``z = scale / out``, ``scale`` default ``fx_in * baseline``
      (disparity in pixels of the network input, ``fx_in`` the focal length of the
      camera resized to ``w``) when the camera has a baseline.

    Missing scale -> unknown scale (see :mod:`dsnvo.depth.providers`).

    Parameters
    ----------
    path : str or Path
        The TorchScript file.
    output : str
        ``"depth"``, ``"inverse"`` or ``"disparity"``.
    scale : float, optional
        See above.
    size : (int, int), optional
        Network input ``(h, w)``, pixels.
    device : str
        Torch device.
    threads : int, optional
        Torch CPU threads.
    input_mode : str
        ``"rgb"`` or ``"grey"``.
    """

    has_sigma = False

    def __init__(self, path, output: str = "depth", scale: float | None = None, size=None, device="cpu", threads=None,
                 input_mode: str = "rgb"):
        import torch

        from dsnvo.core.errors import CheckpointError

        set_threads(threads)
        self.path = Path(path)
        if not self.path.is_file():
            raise CheckpointError(f"{self.path}: TorchScript file not found")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript is deprecated upstream, still supported
                self.net = torch.jit.load(str(self.path), map_location=device).eval()
        except Exception as exc:
            first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
            raise CheckpointError(f"{self.path}: not a loadable TorchScript module ({first})") from None
        if output not in ("depth", "inverse", "disparity"):
            raise ConfigError(f"torchscript output must be depth, inverse or disparity, got {output!r}")
        if input_mode not in ("rgb", "grey"):
            raise ConfigError(f"torchscript input must be rgb or grey, got {input_mode!r}")
        self.output = output
        self.scale = scale
        self.size = size
        self.grey_input = input_mode == "grey"
        self.device = device
        self.name = f"torchscript:{self.path}"
        self.metric = output == "depth" or scale is not None or output == "disparity"
        self.notes = [f"TorchScript {self.path.name}, {output_note(output, scale)}"]
        self._torch = torch

    def _scale(self, camera, w_in) -> float | None:
        return output_scale(self.output, self.scale, camera, w_in, self.name)

    def raw(self, frame: Frame):
        """The network's output on ``frame`` before conversion: ``(map (h, w), (h, w))``.

        Raises
        ------
        DepthError
            When the output's shape differs from the input size.
        """
        h, w = frame.shape
        size = self.size or (round32(h), round32(w))
        x = to_tensor(network_rgb(frame, self.grey_input), size).to(self.device)
        with self._torch.no_grad():
            out = self.net(x)
        if isinstance(out, (tuple, list)):
            out = out[0]
        out = out.float().cpu().numpy()
        out = np.squeeze(out)
        if out.shape != tuple(size):
            raise DepthError(f"depth provider {self.name}: network output shape {out.shape} != input size {tuple(size)}")
        return out, size

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        """Depth of ``frame`` (the network's output converted by ``output`` and ``scale``).

        Parameters
        ----------
        frame : Frame
            The frame.
        camera : PinholeCamera
            Needed for ``output=disparity`` without ``scale`` (``fx``, ``baseline``).

        Returns
        -------
        DepthMap
            Depth at the frame's resolution: metres, or relative when the scale
            is unknown (``metric=False``).
        """
        out, size = self.raw(frame)
        scale = self._scale(camera, size[1])
        s = 1.0 if scale is None else scale
        with np.errstate(divide="ignore", invalid="ignore"):
            d = s * out if self.output == "depth" else np.where(out > 0, s / out, 0.0)
        d = sanitize_depth(d)
        h, w = frame.shape
        d = sanitize_depth(resize_depth(d, w, h))
        if scale is not None:
            check_depth_units(d, self.name)
        return DepthMap(d)
