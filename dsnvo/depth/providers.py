"""Depth providers: one interface, many sources of per-frame depth.

``make_provider(spec)`` parses the ``--depth`` option:

=====================================================  ===========================================
``dsn[:CHECKPOINT][,engine=E]``                         the DSN (default: the shipped checkpoint
                                                        ``dsnvo/depth/weights/dsn_default.pt``);
                                                        E = auto|torch|channels_last|bf16|onnx|
                                                        onnx-int8|openvino|openvino-bf16
                                                        (``dsnvo.depth.engine``; auto: ONNX Runtime)
``torchscript:FILE[,output=depth|inverse|disparity]``   any network exported to TorchScript
``        [,scale=S][,size=HxW][,ref=stereo|gt]``
``folder:DIR[,ref=stereo|gt]``                          precomputed maps ``DIR/NNNNNN.npy`` (metres,
                                                        float) or ``DIR/NNNNNN.png`` (uint16, m*256)
``stereo[,scale=S]``                                    OpenCV StereoSGBM on the right image
                                                        (S < 1: on images downscaled by S)
``gt``                                                  the dataset's ground-truth depth
``none``                                                no depth prior (returns ``None``)
=====================================================  ===========================================

Every provider returns a :class:`~dsnvo.core.types.DepthMap` in metres at the
frame's resolution. NaN, inf and negative pixels are set to 0 (invalid), never an
error. A map of the wrong size, or one whose values look like millimetres or
inverse depth (:func:`check_depth_units`), raises :class:`DepthError` naming the
provider.

Scale: a provider is ``metric`` when its output is in metres by construction
(``dsn``, ``stereo``, ``gt``, ``torchscript`` with ``output=depth`` or an explicit
``scale``). Inverse depth or disparity with no ``scale`` and no camera baseline
has an unknown scale: with ``ref=stereo|gt`` it is wrapped in an explicit
:class:`ScaleAdapter` (per-frame median ratio against the metric reference);
without a reference it is reported ``metric=False`` and its ``notes`` say the
scale is unknown. The chosen treatment is always written to ``.notes``.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError, DepthError
from dsnvo.core.types import DepthMap, Frame

from .calibration import apply_range_calibration

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "weights" / "dsn_default.pt"
PROVIDER_NAMES = ("dsn[:CHECKPOINT]", "torchscript:FILE", "folder:DIR", "stereo", "gt", "none")
#: the ``KIND`` part of ``KIND[:ARG]`` specs
PROVIDER_KINDS = ("dsn", "torchscript", "folder", "stereo", "gt", "none")


@runtime_checkable
class DepthProvider(Protocol):
    """Per-frame depth source.

    Attributes: ``name`` (str, as on the command line), ``metric`` (output in
    metres with a known scale), ``has_sigma`` (DepthMap.sigma is filled),
    ``notes`` (list of one-line strings on scale / intrinsics treatment, shown in
    run logs and depth-eval output).
    """

    name: str
    metric: bool
    has_sigma: bool
    notes: list[str]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap | None:
        """Depth of ``frame`` (metres, the frame's resolution), or None for ``none``."""
        ...


# --------------------------------------------------------------------------- checks
def sanitize_depth(depth: np.ndarray) -> np.ndarray:
    """float32 copy with NaN / inf / negative pixels set to 0 (invalid)."""
    d = np.array(depth, dtype=np.float32, copy=True)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def check_depth_units(depth, provider_name: str, row_trend: bool = True) -> None:
    """Raise DepthError when ``depth`` ((H, W) array or DepthMap) does not look like metres.

    * median of valid pixels > 500: probably millimetres (or m*256 PNG units read raw);
    * median < 0.2: probably inverse depth (1/m) or normalised disparity;
    * ``row_trend``: for a forward-looking camera, depth decreases towards the
      bottom rows (the ground comes closer). If the median of the bottom fifth is
      more than twice that of the band at 40-60 % height, the values *grow* with
      the row the way inverse depth / disparity do.
    """
    d = np.asarray(depth.depth if isinstance(depth, DepthMap) else depth)
    v = d[np.isfinite(d) & (d > 0)]
    if v.size < 16:
        return
    med = float(np.median(v))
    if med > 500:
        raise DepthError(f"depth provider {provider_name}: median depth {med:.1f} looks like millimetres, not metres")
    if med < 0.2:
        raise DepthError(f"depth provider {provider_name}: median depth {med:.3f} looks like inverse depth, not metres")
    if row_trend and d.ndim == 2 and d.shape[0] >= 10:
        h = d.shape[0]

        def band(a, b):
            x = d[int(a * h) : int(b * h)]
            x = x[np.isfinite(x) & (x > 0)]
            return float(np.median(x)) if x.size >= 8 else float("nan")

        mid, bottom = band(0.4, 0.6), band(0.8, 1.0)
        if np.isfinite(mid) and np.isfinite(bottom) and bottom > 2.0 * mid:
            raise DepthError(
                f"depth provider {provider_name}: values grow towards the bottom rows (median {mid:.2f} at mid height, "
                f"{bottom:.2f} at the bottom), like inverse depth or disparity, not metric depth"
            )


def _check_size(depth: np.ndarray, frame: Frame, provider_name: str) -> None:
    if depth.shape != tuple(frame.shape):
        raise DepthError(
            f"depth provider {provider_name}: depth map is {depth.shape[1]}x{depth.shape[0]}, frame {frame.index} is "
            f"{frame.shape[1]}x{frame.shape[0]}"
        )


def frame_rgb(frame: Frame) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a frame: ``frame.color`` or the grey image replicated."""
    if frame.color is not None:
        return np.asarray(frame.color)
    g = np.asarray(frame.image)
    return np.repeat(g[..., None], 3, axis=2)


def _set_threads(threads):
    if threads:
        import torch

        torch.set_num_threads(int(threads))


# --------------------------------------------------------------------------- simple providers
class NoneProvider:
    """No depth prior: the front end initialises seeds with its default range."""

    name = "none"
    metric = False
    has_sigma = False
    notes = ["no depth prior"]

    def predict(self, frame: Frame, camera: PinholeCamera) -> None:
        return None


class GTProvider:
    """The dataset's ground-truth depth (``frame.depth_gt``)."""

    name = "gt"
    metric = True
    has_sigma = False
    notes = ["ground-truth depth of the dataset"]

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        if frame.depth_gt is None:
            raise DepthError(f"depth provider gt: the dataset has no ground-truth depth (frame {frame.index})")
        d = sanitize_depth(frame.depth_gt.depth)
        _check_size(d, frame, self.name)
        sig = frame.depth_gt.sigma
        return DepthMap(d, None if sig is None else sanitize_depth(sig))


class StereoProvider:
    """Semi-global block matching (Hirschmueller 2008, OpenCV StereoSGBM) on the right image.

    ``depth = fx * baseline / disparity`` (metres). Only confident pixels are kept
    (the others are 0 = invalid), so the map can serve as pseudo ground truth:

    * SGBM's own uniqueness test (``uniqueness`` %) and speckle filter;
    * a left-right consistency check (``lr_check``): the disparity of the right
      image (SGBM on the mirrored pair) must agree within ``max_lr_diff`` px;
    * a texture test: the mean absolute horizontal gradient over the block must
      be at least ``min_texture`` grey levels (flat road / sky are ambiguous);
    * a range cut: disparity >= ``min_disparity_px`` (depth <= fx b / that);
      ``max_depth`` (metres) tightens it further when given.

    ``sigma = depth^2 / (fx b) * sigma_disp``: first-order propagation of a
    ``sigma_disp`` px disparity error, so far points weigh less. SGBM's
    disparity is sub-pixel (1/16 px, parabolic fit of the matching cost).
    ``last_kept`` is the fraction of pixels kept on the last frame.
    """

    name = "stereo"
    metric = True
    has_sigma = True

    def __init__(self, num_disparities: int = 128, block_size: int = 5, sigma_disp: float = 0.5, min_disparity_px: float = 3.0,
                 lr_check: bool = True, max_lr_diff: float = 1.0, min_texture: float = 2.0, uniqueness: int = 10,
                 max_depth: float | None = None, downscale: float = 1.0):
        import cv2

        # downscale < 1 (``stereo,scale=0.5``): SGBM on images resized by this factor with
        # num_disparities scaled alike; the disparity is resized back and divided by the factor
        # (benchmarks/stereo_speed.py)
        self.downscale = float(downscale)
        if not 0.1 <= self.downscale <= 1.0:
            raise ConfigError(f"stereo scale must be in [0.1, 1], got {downscale}")
        if self.downscale < 1.0:
            num_disparities = max(16, int(round(num_disparities * self.downscale / 16)) * 16)
        self.num_disparities = int(num_disparities)
        self.block_size = int(block_size)
        self.sigma_disp = float(sigma_disp)
        self.min_disparity_px = float(min_disparity_px)
        self.lr_check = bool(lr_check)
        self.max_lr_diff = float(max_lr_diff)
        self.min_texture = float(min_texture)
        self.max_depth = max_depth
        self.last_kept: float | None = None
        cn = 1
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=self.num_disparities,
            blockSize=block_size,
            P1=8 * cn * block_size**2,
            P2=32 * cn * block_size**2,
            disp12MaxDiff=1,
            uniquenessRatio=int(uniqueness),
            speckleWindowSize=100,
            speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )
        checks = ["left-right check" if self.lr_check else "no left-right check", f"texture >= {self.min_texture:g}",
                  f"disparity >= {self.min_disparity_px:g} px"] + ([f"depth <= {max_depth:g} m"] if max_depth else [])
        self.notes = [f"OpenCV StereoSGBM ({self.num_disparities} disparities, block {block_size}; {', '.join(checks)}), "
                      "depth = fx*b/disparity"]
        if self.downscale < 1.0:
            self.notes[0] += f", at {self.downscale:g}x resolution, disparity resized back"

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """(H, W) float32 disparity in pixels (<= 0 where unmatched)."""
        if self.downscale < 1.0:
            return self._disparity_downscaled(left, right)
        return self._sgbm.compute(np.ascontiguousarray(left), np.ascontiguousarray(right)).astype(np.float32) / 16.0

    def _disparity_downscaled(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        import cv2

        h, w = left.shape[:2]
        sw, sh = max(16, int(round(w * self.downscale))), max(16, int(round(h * self.downscale)))
        small = [cv2.resize(np.ascontiguousarray(im), (sw, sh), interpolation=cv2.INTER_AREA) for im in (left, right)]
        d = self._sgbm.compute(small[0], small[1]).astype(np.float32) / 16.0
        up = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) * (w / sw)
        # no value interpolated with an unmatched neighbour: the nearest low-res pixel must be matched too
        ok = cv2.resize((d > 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        up[~ok] = 0.0
        return up

    def confident_disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Disparity with every filter of the class docstring applied (0 = rejected)."""
        import cv2

        disp = self.disparity(left, right)
        ok = disp >= self.min_disparity_px
        if self.lr_check:
            disp_r = self.disparity(left=right[:, ::-1], right=left[:, ::-1])[:, ::-1]
            h, w = disp.shape
            cols = np.arange(w, dtype=np.float32)[None, :] - disp
            xr = np.clip(np.rint(cols), 0, w - 1).astype(np.int64)
            rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
            dr = disp_r[rows, xr]
            # the mirrored pass cannot match the right image's last num_disparities
            # columns (no search range there): those pixels are left unchecked
            checkable = xr < w - self.num_disparities / self.downscale
            ok &= (cols >= 0) & (~checkable | (np.abs(disp - dr) <= self.max_lr_diff))
        if self.min_texture > 0:
            gx = np.abs(cv2.Sobel(left, cv2.CV_32F, 1, 0, ksize=3)) / 4.0
            ok &= cv2.blur(gx, (self.block_size, self.block_size)) >= self.min_texture
        return np.where(ok, disp, 0.0).astype(np.float32)

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        if camera is None or not camera.baseline > 0:
            raise DepthError("depth provider stereo: the camera has no stereo baseline (monocular sequence?)")
        if frame.right is None:
            raise DepthError(f"depth provider stereo: frame {frame.index} has no right image")
        left, right = _grey(frame.image), _grey(frame.right)
        if left.shape != right.shape:
            raise DepthError(
                f"depth provider stereo: left image {left.shape[1]}x{left.shape[0]} and right image "
                f"{right.shape[1]}x{right.shape[0]} differ in size (frame {frame.index})"
            )
        disp = self.confident_disparity(left, right)
        fb = camera.fx * camera.baseline
        ok = disp > 0
        if self.max_depth:
            ok &= disp >= fb / float(self.max_depth)
        depth = np.zeros_like(disp)
        depth[ok] = fb / disp[ok]
        sigma = np.zeros_like(disp)
        sigma[ok] = depth[ok] ** 2 / fb * self.sigma_disp
        self.last_kept = float(ok.mean())
        return DepthMap(depth, sigma)


def _grey(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3:
        import cv2

        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


class FolderProvider:
    """Precomputed depth maps ``DIR/NNNNNN.npy`` (float metres) or ``DIR/NNNNNN.png`` (uint16, m*256).

    ``NNNNNN`` is the zero-padded frame index; ``.npy`` is preferred when both
    exist. This is how Monodepth2 or any other network's outputs come in: save
    metric depth per frame (or set ``ref=`` for maps of unknown scale).
    """

    has_sigma = False

    def __init__(self, directory, metric: bool = True):
        self.dir = Path(directory)
        if not self.dir.is_dir():
            raise DepthError(f"depth provider folder: {self.dir}: no such directory")
        self.name = f"folder:{self.dir}"
        self.metric = metric
        self.notes = [f"precomputed depth maps from {self.dir} (.npy metres or 16-bit PNG m*256)"]

    def path_for(self, index: int) -> Path | None:
        for ext in (".npy", ".png"):
            p = self.dir / f"{index:06d}{ext}"
            if p.is_file():
                return p
        return None

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        p = self.path_for(frame.index)
        if p is None:
            raise DepthError(f"depth provider folder: {self.dir / f'{frame.index:06d}.npy'} (or .png) not found")
        try:
            if p.suffix == ".npy":
                d = np.load(p, allow_pickle=False)
            else:
                import cv2

                raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                    raise ValueError("expected a single-channel 16-bit PNG")
                d = raw.astype(np.float32) / 256.0
        except Exception as exc:
            raise DepthError(f"depth provider folder: {p}: unreadable depth map ({exc})") from None
        d = np.squeeze(np.asarray(d))
        if d.ndim != 2:
            raise DepthError(f"depth provider folder: {p}: expected a 2-D depth map, got shape {d.shape}")
        d = sanitize_depth(d)
        _check_size(d, frame, self.name)
        if self.metric:
            check_depth_units(d, self.name)
        return DepthMap(d)


# --------------------------------------------------------------------------- networks
def _round32(x: int) -> int:
    return max(32, int(x) // 32 * 32)


def _to_tensor(rgb: np.ndarray, size_hw):
    import cv2
    import torch

    h, w = size_hw
    if rgb.shape[:2] != (h, w):
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0


def _resize_depth(d: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    if d.shape == (height, width):
        return d
    return cv2.resize(d, (width, height), interpolation=cv2.INTER_LINEAR)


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
    """

    metric = True

    def __init__(self, checkpoint=None, device: str = "cpu", threads=None, engine: str = "auto", sparse: str | None = None,
                 _loaded=None):
        import torch

        from .checkpoint import load_checkpoint
        from .dsn import DepthAndUncertainty
        from .engine import make_engine

        _set_threads(threads)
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
            + ("" if not self.meta.get("sparse_input") else
               f"; sparse input {'from ' + str(self.sparse_dir.dir) if self.sparse_dir else 'none (zeros, on request)'}")
        ]
        self._torch = torch
        # Inference engine (dsnvo.depth.engine): engine(x) -> tuple of all network outputs as numpy, depth first.
        if _loaded is not None:
            engine = "torch"  # an in-memory model under training: no export
        net = DepthAndUncertainty(self.model).eval() if self.has_sigma else self.model
        self.engine = make_engine(net, self.input_size, engine, threads=threads, device=device,
                                  checkpoint=None if _loaded is not None else self.checkpoint, notes=self.notes)
        self.notes.append(f"engine {self.engine.name}: {self.engine.description}")

    @classmethod
    def from_model(cls, model, meta: dict, name: str = "dsn(training)") -> "DSNProvider":
        """A provider around an in-memory model (validation during training)."""
        p = cls(None, device=str(next(model.parameters()).device), engine="torch", sparse="none", _loaded=(model, dict(meta)))
        p.name = name
        return p

    def focal_factor(self, camera: PinholeCamera | None) -> float:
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
        rgb = frame_rgb(frame)
        if self.grey_input and frame.color is not None:
            rgb = np.repeat(_grey(frame.color)[..., None], 3, axis=2)  # the net was trained on grey images
        x = _to_tensor(rgb, self.input_size)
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
        depth = sanitize_depth(_resize_depth(d, w, h))
        sigma = None
        if log_b is not None:
            b = np.exp(log_b)
            sigma = sanitize_depth(np.sqrt(2.0) * _resize_depth(b, w, h) * depth)
        return DepthMap(depth, sigma)


def trained_overlap(provider, root, seq: str, frames: tuple[int, int] | None = None) -> str | None:
    """Warning text when ``provider`` (or the network inside an adapter) was trained
    on frames of sequence ``seq``: the checkpoint's ``meta["trained_on"]`` names the
    sequence directory (resolved) and frame range. Same directory -> "trained on";
    same sequence name elsewhere -> "possibly the same recording"."""
    inner = provider
    while hasattr(inner, "inner"):
        inner = inner.inner
    meta = getattr(inner, "meta", None)
    if not meta or not meta.get("trained_on"):
        return None
    here = (Path(root) / "sequences" / seq).resolve() if seq != "kitti-depth" else Path(root).resolve()
    for t in meta["trained_on"]:
        a, b = t.get("frames", [0, 0])
        lo, hi = frames if frames else (0, 10**9)
        if max(a, lo) >= min(b, hi):
            continue
        where = Path(t["seq_dir"]) if t.get("seq_dir") else (
            Path(t["root"]) / "sequences" / t["seq"] if t.get("seq") != "kitti-depth" else Path(t["root"]))
        if where.resolve() == here:
            return f"the network was trained on frames {a}-{b - 1} of {here}: these results are not held-out"
        if t.get("seq") == seq:
            return (f"the network was trained on frames {a}-{b - 1} of a sequence named {seq} ({where}): "
                    "if it is the same recording, these results are not held-out")
    return None


class TorchScriptProvider:
    """Any network exported with ``torch.jit.trace``/``script``: ``net(image) -> map``.

    The network gets (1, 3, h, w) float RGB in [0, 1], ``(h, w)`` = ``size`` or the
    frame size rounded down to a multiple of 32, and must return a map of that
    same ``h x w`` ((1,1,h,w), (1,h,w) or (h,w); a tuple's first item is used).
    Conversion to metres by ``output``:

    * ``depth``: ``z = scale * out`` (``scale`` default 1);
    * ``inverse``: ``z = scale / out`` (scale required for metric output);
    * ``disparity``: ``z = scale / out``, ``scale`` default ``fx_in * baseline``
      (disparity in pixels of the network input, ``fx_in`` the focal length of the
      camera resized to ``w``) when the camera has a baseline.

    Missing scale -> unknown scale (see the module docstring).
    """

    has_sigma = False

    def __init__(self, path, output: str = "depth", scale: float | None = None, size=None, device="cpu", threads=None):
        import torch

        from dsnvo.core.errors import CheckpointError

        _set_threads(threads)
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
        self.output = output
        self.scale = scale
        self.size = size
        self.device = device
        self.name = f"torchscript:{self.path}"
        self.metric = output == "depth" or scale is not None or output == "disparity"
        how = {"depth": "z = scale*out", "inverse": "z = scale/out", "disparity": "z = scale/out"}[output]
        sc = f"scale={scale:g}" if scale is not None else ("scale=fx_in*baseline" if output == "disparity" else ("scale=1" if output == "depth" else "scale unknown"))
        self.notes = [f"TorchScript {self.path.name}, output={output} ({how}, {sc})"]
        self._torch = torch

    def _scale(self, camera, w_in) -> float | None:
        if self.scale is not None:
            return float(self.scale)
        if self.output == "depth":
            return 1.0
        if self.output == "disparity":
            if camera is None or not camera.baseline > 0:
                raise DepthError(f"depth provider {self.name}: disparity output needs scale=fx*baseline or a stereo camera")
            return camera.fx * (w_in / camera.width) * camera.baseline
        return None

    def raw(self, frame: Frame):
        h, w = frame.shape
        size = self.size or (_round32(h), _round32(w))
        x = _to_tensor(frame_rgb(frame), size).to(self.device)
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
        out, size = self.raw(frame)
        scale = self._scale(camera, size[1])
        s = 1.0 if scale is None else scale
        with np.errstate(divide="ignore", invalid="ignore"):
            d = s * out if self.output == "depth" else np.where(out > 0, s / out, 0.0)
        d = sanitize_depth(d)
        h, w = frame.shape
        d = sanitize_depth(_resize_depth(d, w, h))
        if scale is not None:
            check_depth_units(d, self.name)
        return DepthMap(d)


class ScaleAdapter:
    """Explicit per-frame scale for a provider of unknown scale.

    ``s = median(ref / pred)`` over pixels valid in both maps (the reference must
    be metric, e.g. ``stereo`` or ``gt``); the output is ``s * pred``. The last
    scale is in ``.last_scale``; ``notes`` states the adaptation.
    """

    has_sigma = False
    metric = True

    def __init__(self, inner: DepthProvider, reference: DepthProvider, min_pixels: int = 100):
        if not reference.metric:
            raise ConfigError(f"scale reference {reference.name} is not metric")
        self.inner, self.reference, self.min_pixels = inner, reference, int(min_pixels)
        self.name = f"{inner.name}+scale({reference.name})"
        self.notes = list(inner.notes) + [f"scale unknown -> explicit per-frame median ratio against {reference.name}"]
        self.last_scale: float | None = None

    def predict(self, frame: Frame, camera: PinholeCamera) -> DepthMap:
        d = self.inner.predict(frame, camera)
        r = self.reference.predict(frame, camera)
        ok = d.valid() & r.valid()
        if ok.sum() < self.min_pixels:
            raise DepthError(f"depth provider {self.name}: only {int(ok.sum())} pixels to fit the scale on frame {frame.index}")
        s = float(np.median(r.depth[ok] / d.depth[ok]))
        self.last_scale = s
        return DepthMap(d.depth * s)


# --------------------------------------------------------------------------- factory
def _parse_options(text: str, allowed: set[str], spec: str) -> tuple[str, dict]:
    parts = text.split(",")
    head, opts = parts[0], {}
    for p in parts[1:]:
        if "=" not in p:
            raise ConfigError(f"depth provider {spec!r}: option {p!r} must be KEY=VALUE")
        k, v = p.split("=", 1)
        if k not in allowed:
            raise ConfigError(f"depth provider {spec!r}: unknown option {k!r}; valid: {', '.join(sorted(allowed))}")
        opts[k] = v
    return head, opts


def _check_baseline(camera) -> None:
    if camera is not None and not camera.baseline > 0:
        raise DepthError("depth provider stereo: the camera has no stereo baseline (monocular sequence?)")


def _float_option(o: dict, key: str, spec: str, what: str = "a number") -> float:
    try:
        return float(o[key])
    except ValueError:
        raise ConfigError(f"depth provider {spec!r}: {key} must be {what}, got {o[key]!r}") from None


def _with_options(head: str, opts: str, spec: str, *, camera, device, threads, camera_height):
    """``dsn[:CKPT],KEY=V,...`` / ``stereo,...`` / ``gt,...``. Options:

    * ``scale=height`` (+ ``height=H``): the camera-height scale adapter (any of the three);
    * ``scale=S`` (a number, stereo only): SGBM on images downscaled by S;
    * ``engine=E`` and ``sparse=DIR|none``: dsn only.
    """
    _, o = _parse_options("x," + opts, {"scale", "height", "sparse", "engine"}, spec)
    kind, _, rest = head.partition(":")
    for key in ("sparse", "engine"):
        if key in o and kind != "dsn":
            raise ConfigError(f"depth provider {spec!r}: {key}= applies to dsn only")
    height_scale = o.get("scale") == "height"
    if "height" in o and not height_scale:
        raise ConfigError(f"depth provider {spec!r}: height= needs scale=height")
    if kind == "dsn":
        inner = DSNProvider(rest or None, device=device, threads=threads, engine=o.get("engine", "auto"),
                            sparse=o.get("sparse"))
    elif kind == "stereo" and "scale" in o and not height_scale:
        _check_baseline(camera)
        return StereoProvider(downscale=_float_option(o, "scale", spec, "a number or 'height'"))
    else:
        inner = make_provider(head, camera=camera, device=device, threads=threads)
    if "scale" not in o:
        return inner
    if not height_scale:
        raise ConfigError(f"depth provider {spec!r}: scale must be 'height' here, got {o['scale']!r}")
    h = _float_option(o, "height", spec, "a number of metres") if "height" in o else camera_height
    if h is None:
        raise ConfigError(f"depth provider {spec!r}: scale=height needs depth.camera_height (or height=H in the spec)")
    from .height import CameraHeightScale

    return CameraHeightScale(inner, h)


def split_depth_specs(text: str) -> list[str]:
    """``"dsn,scale=height,none,stereo"`` -> ``["dsn,scale=height", "none", "stereo"]``:
    comma-separated provider specs, where ``KEY=VALUE`` parts belong to the spec before them."""
    out: list[str] = []
    for part in (p.strip() for p in (text or "").split(",")):
        if not part:
            continue
        if "=" in part and out:
            out[-1] += "," + part
        else:
            out.append(part)
    return out


def _reference(name: str | None, spec: str):
    if name is None:
        return None
    if name == "stereo":
        return StereoProvider()
    if name == "gt":
        return GTProvider()
    raise ConfigError(f"depth provider {spec!r}: ref must be stereo or gt, got {name!r}")


def make_provider(spec: str, *, camera: PinholeCamera | None = None, device: str = "cpu", threads=None,
                  camera_height: float | None = None) -> DepthProvider:
    """Build the provider named by ``spec`` (see the module docstring).

    ``camera_height`` (m, config ``depth.camera_height``) is what ``scale=height``
    rescales to; ``height=H`` in the spec overrides it.
    """
    spec = (spec or "").strip()
    head, _, opts = spec.partition(",")
    if head.partition(":")[0] in ("dsn", "stereo", "gt") and opts:
        return _with_options(head, opts, spec, camera=camera, device=device, threads=threads, camera_height=camera_height)
    kind, _, rest = spec.partition(":")
    if spec == "none":
        return NoneProvider()
    if spec == "gt":
        return GTProvider()
    if spec == "stereo":  # with options (scale=S, scale=height): _with_options
        _check_baseline(camera)
        return StereoProvider()
    if kind == "dsn":
        return DSNProvider(rest or None, device=device, threads=threads)
    if kind == "torchscript" and rest:
        path, o = _parse_options(rest, {"output", "scale", "size", "ref"}, spec)
        scale = _float_option(o, "scale", spec) if "scale" in o else None
        size = None
        if "size" in o:
            m = re.fullmatch(r"(\d+)x(\d+)", o["size"])
            if not m:
                raise ConfigError(f"depth provider {spec!r}: size must be HxW, got {o['size']!r}")
            size = (int(m.group(1)), int(m.group(2)))
        p = TorchScriptProvider(path, o.get("output", "depth"), scale, size, device, threads)
        ref = _reference(o.get("ref"), spec)
        if ref is not None:
            return ScaleAdapter(p, ref)
        if not p.metric:
            p.notes.append("scale unknown and no ref= given: depth is relative (metric=False)")
        return p
    if kind == "folder" and rest:
        path, o = _parse_options(rest, {"ref"}, spec)
        ref = _reference(o.get("ref"), spec)
        p = FolderProvider(path, metric=ref is None)
        return ScaleAdapter(p, ref) if ref is not None else p
    raise ConfigError(f"unknown depth provider {spec!r}; valid: {', '.join(PROVIDER_NAMES)}")
