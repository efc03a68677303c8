"""CPU inference engines for the DSN: torch eager, channels_last, ONNX Runtime and OpenVINO (f32, bf16, int8).

``make_engine(model, input_size, engine=...)`` wraps a DSN (any ``nn.Module``
mapping a ``(1, 3, H, W)`` float image in [0, 1] to depth, or to a tuple whose
first item is depth) in a callable ``engine(x) -> tuple[np.ndarray, ...]``:
every output of the network as float32 numpy arrays, in the network's order
(depth first; a later uncertainty head's sigma map would be the second item).

Engines (``dsn[:CKPT],engine=NAME`` on the command line):

``torch``
    eager PyTorch under ``torch.inference_mode`` (the reference).
``channels_last``
    eager PyTorch with the model and input in ``torch.channels_last`` memory
    format (NHWC convolutions in oneDNN).
``bf16``
    channels_last under ``torch.autocast("cpu", torch.bfloat16)`` (oneDNN uses
    AMX / AVX512-BF16 where the CPU has them). Reduced precision: errors of
    order 0.1 m, not within 1e-3 m of fp32; for speed comparisons and users who
    accept it.
``onnx``
    the network exported once with ``torch.onnx.export`` at the fixed input
    size (no dynamic axes), run by ONNX Runtime's CPU provider with all graph
    optimisations (``ORT_ENABLE_ALL``: constant folding, conv+BN / conv+activation
    fusion, layout transforms), ``intra_op_num_threads`` = the provider's thread
    setting, no thread spinning (the machine is shared with the front end).
``onnx-int8``
    the ONNX model with ONNX Runtime dynamic int8 quantisation of its weights
    (``onnxruntime.quantization.quantize_dynamic``; needs the ``onnx`` package).
    Benchmark only: not within 1e-3 m of fp32.
``openvino`` / ``openvino-bf16``
    the same ONNX export compiled by OpenVINO's CPU plugin (optional package
    ``openvino``, extra ``dsnvo[openvino]``) with ``INFERENCE_PRECISION_HINT``
    f32 or bf16 (AMX / AVX512-BF16 where the CPU has them; OpenVINO keeps
    precision-sensitive ops in f32: max error ~0.02 m on Model 1 at 352x704,
    not within 1e-3 m), ``INFERENCE_NUM_THREADS`` = the thread setting,
    ``PERFORMANCE_HINT`` LATENCY.
``openvino-int8``
    the export quantised to int8 by NNCF's post-training quantisation
    (``nncf.quantize``, preset MIXED: symmetric int8 weights per output channel,
    asymmetric activations, fast bias correction; optional package ``nncf``,
    in the ``openvino`` extra) and compiled by OpenVINO's CPU plugin (VNNI /
    AMX int8 kernels where the CPU has them). Activation ranges come from a
    calibration set of :data:`CALIB_FRAMES` images fed exactly as
    :class:`~dsnvo.depth.providers.DSNProvider` feeds frames: by default left
    frames of a synthetic street drive rendered by :mod:`dsnvo.data.synthetic`
    at KITTI's 1241x376 (no download, no real data needed), or evenly spaced
    images of a folder (``dsn,engine=openvino-int8,calib=DIR``: e.g. the
    sequence's own ``image_0``). Reduced precision: the shipped network's depth
    on every fifth frame of the real KITTI 06 / 07 clips differs from f32 by
    0.7 / 0.9 % (median, relative), 2.4 / 3.1 % (95th percentile), and is
    0.5 / 0.7 % low under 10 m (``benchmarks/depth_speed.py`` prints the first
    two). The quantised model is cached as OpenVINO IR beside the export,
    keyed by the export, the calibration set and the NNCF version.
``auto``
    ``onnx`` when ``onnxruntime`` imports and the device is the CPU, else
    ``torch``; an export / load failure falls back to ``torch`` with a note.

Exported models are cached in :func:`onnx_cache_dir` (``$DSNVO_ONNX_CACHE``,
else ``$DSNVO_CACHE/onnx``, else ``~/.cache/dsnvo/onnx``), never in the package
directory, named by the sha256 of the checkpoint file (or of the state dict
when there is no file), the input size, the opset and the torch version; files
are written atomically (temporary name + rename). A fresh export is checked
against torch on a random image (max abs difference <= ``EXPORT_TOL_M``) before
it is moved into the cache.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import os
import time
import warnings
from pathlib import Path

import numpy as np

ENGINES = ("auto", "torch", "channels_last", "bf16", "onnx", "onnx-int8", "openvino", "openvino-bf16", "openvino-int8")
OPSET = 17
#: a fresh ONNX export must match torch within this many metres
EXPORT_TOL_M = 1e-3
#: images in the int8 calibration set (NNCF's ``subset_size``)
CALIB_FRAMES = 32
#: bump when the default (synthetic) calibration set changes: it keys the int8 cache
CALIB_VERSION = 2
#: image files a calibration folder may hold
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff")


def onnx_cache_dir() -> Path:
    """``$DSNVO_ONNX_CACHE``, else ``$DSNVO_CACHE/onnx``, else ``~/.cache/dsnvo/onnx``."""
    if os.environ.get("DSNVO_ONNX_CACHE"):
        return Path(os.environ["DSNVO_ONNX_CACHE"])
    if os.environ.get("DSNVO_CACHE"):
        return Path(os.environ["DSNVO_CACHE"]) / "onnx"
    return Path.home() / ".cache" / "dsnvo" / "onnx"


def file_sha256(path) -> str:
    """Hex SHA-256 of the file at ``path`` (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def state_sha256(model) -> str:
    """sha256 over the model's state dict (names, shapes and bytes), for models without a file."""
    h = hashlib.sha256()
    for k, v in model.state_dict().items():
        t = v.detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def onnxruntime_available() -> bool:
    """True when ``onnxruntime`` can be imported."""
    try:
        import onnxruntime  # noqa: F401
    except Exception:
        return False
    return True


def _outputs_tuple(out) -> tuple:
    return tuple(out) if isinstance(out, (tuple, list)) else (out,)


class TorchEngine:
    """Eager PyTorch (optionally channels_last)."""

    def __init__(self, model, device: str = "cpu", channels_last: bool = False, bf16: bool = False):
        import torch

        self._torch = torch
        self.model = model.eval()
        self.device = device
        self.bf16 = bool(bf16)
        self.channels_last = bool(channels_last) or self.bf16
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)  # in place: the module's own weights
        self.name = "bf16" if self.bf16 else ("channels_last" if self.channels_last else "torch")
        self.description = (f"torch {torch.__version__} eager" + (", channels_last" if self.channels_last else "")
                            + (", bfloat16 autocast" if self.bf16 else ""))

    def __call__(self, x) -> tuple[np.ndarray, ...]:
        torch = self._torch
        if not isinstance(x, torch.Tensor):
            x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
        x = x.to(self.device)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            out = self.model(x)
        return tuple(o.float().cpu().numpy() for o in _outputs_tuple(out))


class OnnxEngine:
    """ONNX Runtime (an ``InferenceSession``) on an exported (cached) model of fixed input shape."""

    def __init__(self, path, threads: int | None = None, int8: bool = False):
        import onnxruntime as ort

        self.path = Path(path)
        so = ort.SessionOptions()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.intra_op_num_threads = int(threads) if threads else 0  # 0: ONNX Runtime's default (physical cores)
        so.inter_op_num_threads = 1
        # Worker threads spinning between calls would steal the CPU from the front end.
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.input_shape = tuple(self.session.get_inputs()[0].shape)
        self.name = "onnx-int8" if int8 else "onnx"
        self.description = (
            f"ONNX Runtime {ort.__version__} CPU ({'int8 dynamic' if int8 else 'fp32'}, ORT_ENABLE_ALL, "
            f"{so.intra_op_num_threads or 'default'} intra-op threads), {self.path}"
        )

    def __call__(self, x) -> tuple[np.ndarray, ...]:
        if not isinstance(x, np.ndarray):
            x = x.detach().cpu().numpy()
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.shape != self.input_shape:
            from dsnvo.core.errors import DepthError

            raise DepthError(f"ONNX engine {self.path.name}: input shape {x.shape} != exported {self.input_shape}")
        return tuple(np.asarray(o, dtype=np.float32) for o in self.session.run(None, {self.input_name: x}))


class OpenVinoEngine:
    """OpenVINO CPU plugin on the cached ONNX export (f32 / bf16) or on its int8 IR (``int8``)."""

    def __init__(self, path, threads: int | None = None, bf16: bool = False, int8: bool = False):
        import openvino as ov

        self.path = Path(path)
        # int8: the quantised layers run int8 whatever the hint; the rest stays f32 (bf16 measured slower)
        cfg = {"INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32", "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            cfg["INFERENCE_NUM_THREADS"] = int(threads)
        self.compiled = ov.Core().compile_model(str(self.path), "CPU", cfg)
        self.request = self.compiled.create_infer_request()
        self.input_shape = tuple(int(d) for d in self.compiled.input(0).shape)
        self.name = "openvino-int8" if int8 else ("openvino-bf16" if bf16 else "openvino")
        prec = "NNCF int8" if int8 else cfg["INFERENCE_PRECISION_HINT"]
        self.description = f"OpenVINO {ov.__version__} CPU ({prec}, {threads or 'default'} threads), {self.path}"

    def __call__(self, x) -> tuple[np.ndarray, ...]:
        if not isinstance(x, np.ndarray):
            x = x.detach().cpu().numpy()
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.shape != self.input_shape:
            from dsnvo.core.errors import DepthError

            raise DepthError(f"OpenVINO engine {self.path.name}: input shape {x.shape} != exported {self.input_shape}")
        res = self.request.infer({0: x})
        return tuple(np.array(res[o], dtype=np.float32) for o in self.compiled.outputs)


def export_onnx(model, path, input_size, check: bool = True) -> Path:
    """Export ``model`` at the fixed ``input_size`` (H, W) to ``path`` (atomic); return the path.

    With ``check``, the export is run once in ONNX Runtime and compared with torch
    on a random image; a difference above ``EXPORT_TOL_M`` raises RuntimeError.
    """
    import torch

    h, w = int(input_size[0]), int(input_size[1])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    model = model.eval()
    x = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        ref = _outputs_tuple(model(x))
    names = ["depth"] + [f"out{i}" for i in range(1, len(ref))]
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            # The TorchScript-based exporter (dynamo=False): no onnxscript needed, fixed shapes.
            torch.onnx.export(model, (x,), str(tmp), input_names=["image"], output_names=names,
                              opset_version=OPSET, do_constant_folding=True, dynamo=False)
        if check:
            got = OnnxEngine(tmp, threads=1)(x.numpy())
            err = max(float(np.abs(g - r.float().numpy()).max()) for g, r in zip(got, ref))
            if not err <= EXPORT_TOL_M:
                raise RuntimeError(f"ONNX export of {path.name} differs from torch by {err:.2e} (> {EXPORT_TOL_M})")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _quantize_int8(src: Path, dst: Path) -> Path:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    tmp = dst.with_name(f"{dst.name}.{os.getpid()}.tmp")
    try:
        quantize_dynamic(str(src), str(tmp), weight_type=QuantType.QInt8)
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return dst


def _image_files(calib) -> list[Path]:
    """The images of the calibration folder ``calib`` (sorted); DepthError when there is none."""
    from dsnvo.core.errors import DepthError

    d = Path(calib)
    if not d.is_dir():
        raise DepthError(f"int8 calibration folder {d}: not a directory")
    files = sorted(f for f in d.iterdir() if f.suffix.lower() in IMAGE_EXTS and f.is_file())
    if not files:
        raise DepthError(f"int8 calibration folder {d}: no images ({', '.join(IMAGE_EXTS)})")
    idx = np.unique(np.linspace(0, len(files) - 1, min(CALIB_FRAMES, len(files))).round().astype(int))
    return [files[i] for i in idx]


def calibration_key(calib=None, grey: bool = False) -> str:
    """A short hex key naming the int8 calibration set (cheap: renders and decodes nothing).

    ``calib`` None: the synthetic drive (:data:`CALIB_VERSION`); a folder: the
    sha256 of the bytes of the images :func:`calibration_inputs` would use.
    """
    h = hashlib.sha256(f"n={CALIB_FRAMES} grey={bool(grey)}".encode())
    if calib is None:
        h.update(f"synthetic v{CALIB_VERSION}".encode())
    else:
        for f in _image_files(calib):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def _synthetic_frames(n: int) -> tuple[np.ndarray, ...]:
    """``n`` grey 1241x376 frames, every second one of a synthetic street drive with turns (rendered once per process).

    3 m between frames: the set spans ~380 m of street and several headings. On the
    shipped network this set and a real KITTI drive (r26a) gave the same errors of
    the int8 depth on 06 / 07 (median 0.7 / 0.9 %), an s-curve drive slightly larger
    ones (0.8 / 1.1 %).
    """
    from dsnvo.data.synthetic.presets import SynthOptions
    from dsnvo.data.synthetic.render import render_frames

    cfg = SynthOptions(path="turns", n_frames=2 * n, width=1241, height=376, speed=3.0, seed=2, tree_prob=0.7,
                      car_prob=0.5)
    return tuple(left for i, _, left, _, _ in render_frames(cfg) if i % 2 == 0)


def calibration_inputs(input_size, calib=None, grey: bool = False) -> list[np.ndarray]:
    """The int8 calibration set: (1, 3, H, W) float32 network inputs in [0, 1].

    ``calib`` None: every second left frame of a 64-frame synthetic street drive
    with turns at 1241x376 (:func:`_synthetic_frames`; grey, replicated to three
    channels, as KITTI's grey frames reach the network); else up to
    :data:`CALIB_FRAMES` evenly spaced images of the folder ``calib``, colour
    unless ``grey`` (a grey-input network:
    :class:`~dsnvo.depth.providers.DSNProvider` feeds those grey).
    Both resized to ``input_size`` (INTER_AREA) like the provider's frames.
    """
    import cv2

    from dsnvo.core.errors import DepthError
    from ..providers.base import to_tensor

    if calib is None:
        return [to_tensor(np.repeat(g[..., None], 3, axis=2), input_size).numpy() for g in _synthetic_frames(CALIB_FRAMES)]
    out = []
    for f in _image_files(calib):
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise DepthError(f"int8 calibration image {f}: not readable as an image")
        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if grey:
            rgb = np.repeat(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)[..., None], 3, axis=2)
        out.append(to_tensor(rgb, input_size).numpy())
    return out


def quantized_openvino(onnx_path, input_size, calib=None, grey: bool = False) -> Path:
    """Path of the int8 OpenVINO IR (``.xml`` + ``.bin``) of the export ``onnx_path``, quantising on first use.

    NNCF post-training quantisation (preset MIXED) calibrated on
    :func:`calibration_inputs`; cached beside the export under a name keyed by the
    calibration set and the NNCF version, written atomically (``.bin`` first, the
    ``.xml`` last: an ``.xml`` on disk means a complete model).
    """
    from importlib.metadata import PackageNotFoundError, version

    from dsnvo.core.errors import ConfigError

    try:
        nncf_version = version("nncf")
    except PackageNotFoundError:
        raise ConfigError("DSN engine openvino-int8 needs nncf (pip install nncf, or the dsnvo[openvino] extra)") from None
    onnx_path = Path(onnx_path)
    key = hashlib.sha256(f"{calibration_key(calib, grey)} nncf{nncf_version} mixed".encode()).hexdigest()[:16]
    xml = onnx_path.with_name(f"{onnx_path.stem}-int8-{key}.xml")
    if xml.is_file() and xml.with_suffix(".bin").is_file():
        return xml
    import nncf
    import openvino as ov

    data = calibration_inputs(input_size, calib, grey)
    with contextlib.redirect_stdout(io.StringIO()):  # NNCF's progress bar stays out of runs' and benchmarks' output
        q = nncf.quantize(ov.Core().read_model(str(onnx_path)), nncf.Dataset(data), subset_size=len(data),
                          preset=nncf.QuantizationPreset.MIXED)
    tmp = xml.with_name(f"{xml.stem}.{os.getpid()}.tmp.xml")
    try:
        ov.save_model(q, str(tmp), compress_to_fp16=False)  # the f32 layers stay f32
        os.replace(tmp.with_suffix(".bin"), xml.with_suffix(".bin"))
        os.replace(tmp, xml)
    finally:
        for f in (tmp, tmp.with_suffix(".bin")):
            if f.exists():
                f.unlink()
    return xml


def cached_onnx(model, input_size, key: str | None = None, cache_dir=None, int8: bool = False) -> Path:
    """Path of the cached ONNX export of ``model`` at ``input_size``, exporting on first use.

    ``key``: the checkpoint's sha256 (default: sha256 of the state dict).
    """
    import torch

    key = key or state_sha256(model)
    h, w = int(input_size[0]), int(input_size[1])
    root = Path(cache_dir) if cache_dir is not None else onnx_cache_dir()
    tv = torch.__version__.split("+")[0]
    path = root / f"dsn-{key[:16]}-{h}x{w}-op{OPSET}-torch{tv}.onnx"
    if not path.is_file():
        export_onnx(model, path, (h, w))
    if int8:
        q = path.with_name(path.stem + "-int8dyn.onnx")
        if not q.is_file():
            _quantize_int8(path, q)
        return q
    return path


def make_engine(model, input_size, engine: str = "auto", *, threads: int | None = None, device: str = "cpu",
                checkpoint=None, cache_dir=None, notes: list | None = None, calib=None, grey: bool = False):
    """The engine named ``engine`` (see the module docstring) for ``model`` at ``input_size`` (H, W).

    ``checkpoint``: the model's file (its sha256 keys the ONNX cache). ``calib``
    (a folder of images) and ``grey`` (a grey-input network): the int8
    engine's calibration set (:func:`calibration_inputs`). With
    ``engine="auto"`` a failure to export or load the ONNX model falls back to
    torch and appends the reason to ``notes``.
    """
    from dsnvo.core.errors import ConfigError

    if engine not in ENGINES:
        raise ConfigError(f"DSN engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "auto":
        if device != "cpu" or not onnxruntime_available():
            return TorchEngine(model, device)
        try:
            return make_engine(model, input_size, "onnx", threads=threads, device=device, checkpoint=checkpoint,
                               cache_dir=cache_dir)
        except Exception as exc:  # export or InferenceSession failure: torch still works
            if notes is not None:
                notes.append(f"ONNX engine unavailable ({type(exc).__name__}: {str(exc)[:100]}); using torch")
            return TorchEngine(model, device)
    if calib is not None and engine != "openvino-int8":
        raise ConfigError(f"DSN engine {engine}: calib= applies to engine=openvino-int8 only")
    if engine in ("torch", "channels_last", "bf16"):
        return TorchEngine(model, device, channels_last=engine == "channels_last", bf16=engine == "bf16")
    if device != "cpu":
        raise ConfigError(f"DSN engine {engine} runs on the CPU only (device {device!r})")
    if not onnxruntime_available():  # the export is checked with ONNX Runtime, also for OpenVINO
        raise ConfigError(f"DSN engine {engine} needs onnxruntime (pip install onnxruntime)")
    if engine.startswith("openvino"):
        try:
            import openvino  # noqa: F401
        except Exception:
            raise ConfigError(f"DSN engine {engine} needs openvino (pip install openvino)") from None
    if not threads:
        import torch

        threads = torch.get_num_threads()  # same thread count as the torch engine would use
    key = file_sha256(checkpoint) if checkpoint is not None else None
    t = time.perf_counter()
    path = cached_onnx(model, input_size, key, cache_dir, int8=engine == "onnx-int8")
    if engine == "openvino-int8":
        path = quantized_openvino(path, input_size, calib, grey)
    if engine.startswith("openvino"):
        eng = OpenVinoEngine(path, threads, bf16=engine == "openvino-bf16", int8=engine == "openvino-int8")
    else:
        eng = OnnxEngine(path, threads, int8=engine == "onnx-int8")
    eng.setup_s = time.perf_counter() - t
    return eng
