"""CPU inference engines for the DSN: torch eager, channels_last, and ONNX Runtime.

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

import hashlib
import os
import time
import warnings
from pathlib import Path

import numpy as np

ENGINES = ("auto", "torch", "channels_last", "bf16", "onnx", "onnx-int8", "openvino", "openvino-bf16")
OPSET = 17
#: a fresh ONNX export must match torch within this many metres
EXPORT_TOL_M = 1e-3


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
    """ONNX Runtime session on an exported (cached) model of fixed input shape."""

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
    """OpenVINO CPU plugin on the cached ONNX export (f32 or bf16 inference precision)."""

    def __init__(self, path, threads: int | None = None, bf16: bool = False):
        import openvino as ov

        self.path = Path(path)
        cfg = {"INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32", "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            cfg["INFERENCE_NUM_THREADS"] = int(threads)
        self.compiled = ov.Core().compile_model(str(self.path), "CPU", cfg)
        self.request = self.compiled.create_infer_request()
        self.input_shape = tuple(int(d) for d in self.compiled.input(0).shape)
        self.name = "openvino-bf16" if bf16 else "openvino"
        self.description = f"OpenVINO {ov.__version__} CPU ({cfg['INFERENCE_PRECISION_HINT']}, {threads or 'default'} threads), {self.path}"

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
                checkpoint=None, cache_dir=None, notes: list | None = None):
    """The engine named ``engine`` (see the module docstring) for ``model`` at ``input_size`` (H, W).

    ``checkpoint``: the model's file (its sha256 keys the ONNX cache). With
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
        except Exception as exc:  # export or session failure: torch still works
            if notes is not None:
                notes.append(f"ONNX engine unavailable ({type(exc).__name__}: {str(exc)[:100]}); using torch")
            return TorchEngine(model, device)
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
    if engine.startswith("openvino"):
        eng = OpenVinoEngine(path, threads, bf16=engine == "openvino-bf16")
    else:
        eng = OnnxEngine(path, threads, int8=engine == "onnx-int8")
    eng.setup_s = time.perf_counter() - t
    return eng
