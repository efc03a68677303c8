"""DSN speed benchmark: parameters and frames/s of every encoder and inference engine.

    OMP_NUM_THREADS=2 python benchmarks/depth_speed.py [--height 352 --width 704] [--threads 2]
        [--encoders model1,grasp] [--engines torch,channels_last,onnx] [--repeats 5]
        [--no-shipped] [--device cpu|cuda|all] [--json out.json]

Each encoder is built with its paper decoder width (256, 128 for MobileNetV2-50),
random weights (seed 0), eval mode, batch 1, float32 input; after ``--warmup``
runs, the median of ``--repeats`` timed forward passes gives frames/s. Engines
(``dsnvo.depth.net.engine``):

* ``torch``: eager under ``torch.inference_mode`` (the reference);
* ``channels_last``: eager, model and input in NHWC memory format;
* ``torch-int8``: ``torch.ao.quantization.quantize_dynamic`` (int8 dynamic
  quantisation; it only quantises ``nn.Linear`` / recurrent layers, and the DSN
  has none, so it is the eager model: listed to show that);
* ``bf16``: channels_last under bfloat16 autocast (AMX / AVX512-BF16 in oneDNN);
* ``onnx``: ONNX Runtime fp32, fixed shape, ORT_ENABLE_ALL, ``--threads`` intra-op;
* ``onnx-int8``: ONNX Runtime on the export with dynamic int8 weights
  (``onnxruntime.quantization.quantize_dynamic``; needs ``onnx``);
* ``openvino`` / ``openvino-bf16``: OpenVINO's CPU plugin on the same export,
  f32 / bf16 inference precision (needs ``openvino``);
* ``openvino-int8``: the export quantised by NNCF (post-training, calibrated on
  the default synthetic drive) on OpenVINO's int8 kernels (needs ``nncf``); the
  one-off quantisation is not timed.

``max|d|`` is the largest depth difference (m) to torch eager on the same input,
``rel50`` / ``rel95`` the median / 95th percentile of ``|d / d_torch - 1|``.
Then the shipped checkpoint (``dsnvo/depth/weights/dsn_default.pt``) at its own
input size (320x96) with every engine, timed on a real KITTI 07 frame when
``$DSNVO_SHARED_DATA`` has one (else a random image); its differences are over every
fifth frame of the real 06 and 07 clips (43 frames) when present. CUDA (torch eager) is measured
too when available (``--device all``). The paper's goal: Model 1 >= 10 fps at
352x704 on the CPU; this project's: >= 8 fps, the shipped model >= 60 fps.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

#: the folder of real KITTI clips (``$DSNVO_SHARED_DATA``, as in benchmarks/_doc.py)
SHARED = Path(os.environ.get("DSNVO_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")

REPO = Path(__file__).resolve().parents[1]
ENGINES = ("torch", "channels_last", "torch-int8", "bf16", "onnx", "onnx-int8", "openvino", "openvino-bf16",
           "openvino-int8")


def _engine(model, name: str, size, threads: int, checkpoint=None, cache_dir=None):
    import copy

    import torch

    from dsnvo.depth.net.engine import TorchEngine, make_engine

    if name == "torch-int8":
        q = torch.ao.quantization.quantize_dynamic(copy.deepcopy(model), {torch.nn.Linear}, dtype=torch.qint8)
        return TorchEngine(q)
    # channels_last / bf16 convert the module in place: give them a copy
    m = copy.deepcopy(model) if name in ("channels_last", "bf16") else model
    return make_engine(m, size, name, threads=threads, checkpoint=checkpoint, cache_dir=cache_dir)


def _time(fn, x, repeats: int, warmup: int, sync=None) -> float:
    times = []
    for i in range(warmup + repeats):
        if sync:
            sync()
        t = time.perf_counter()
        fn(x)
        if sync:
            sync()
        if i >= warmup:
            times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench(name: str, width: int | None, height: int, w: int, device: str, repeats: int, warmup: int,
          engines=("torch",), threads: int = 2, cache_dir=None) -> list[dict]:
    import torch

    from dsnvo.depth.net.dsn import build_dsn, count_parameters

    torch.manual_seed(0)
    model = build_dsn(name, width).eval().to(device)
    x = torch.rand(1, 3, height, w, generator=torch.Generator().manual_seed(1)).to(device)
    rows = []
    if device == "cuda":
        with torch.inference_mode():
            med = _time(model, x, repeats, warmup, torch.cuda.synchronize)
        return [_row(name, model, count_parameters(model), device, "torch", med, None)]
    with torch.inference_mode():
        ref = model(x).float().numpy()
    for eng_name in engines:
        try:
            eng = _engine(model, eng_name, (height, w), threads, cache_dir=cache_dir)
        except Exception as exc:  # e.g. onnx-int8 without the onnx package
            print(f"  {name} {eng_name}: unavailable ({type(exc).__name__}: {str(exc)[:80]})", flush=True)
            continue
        out = eng(x)[0]
        med = _time(eng, x, repeats, warmup)
        rows.append(_row(name, model, count_parameters(model), device, eng_name, med, [(out, ref)]))
    return rows


def _row(name, model, params, device, engine, med, pairs) -> dict:
    """One table row; ``pairs``: (engine depth, torch depth) of every compared input (None: the reference itself)."""
    pairs = pairs or [(np.ones(1), np.ones(1))]
    rel = np.concatenate([np.abs(o / np.maximum(r, 1e-6) - 1).ravel() for o, r in pairs])
    return {"encoder": name, "decoder_width": model.decoder_width, "params": params, "device": device,
            "engine": engine, "ms": med * 1e3, "fps": 1.0 / med,
            "max_abs_diff_m": max(float(np.abs(o - r).max()) for o, r in pairs),
            "rel50": float(np.median(rel)), "rel95": float(np.percentile(rel, 95)), "compared": len(pairs)}


def _print(r: dict, size: str) -> None:
    print(f"{r['encoder']:<17} {r['decoder_width']:>5} {r['params'] / 1e6:>7.2f} M {size:>8} {r['device']:>6} "
          f"{r['engine']:>13} {r['ms']:>9.1f} {r['fps']:>7.2f} {r['max_abs_diff_m']:>9.1e} "
          f"{100 * r['rel50']:>6.2f}% {100 * r['rel95']:>6.2f}%", flush=True)


def shipped(engines, threads: int, repeats: int, warmup: int) -> list[dict]:
    """The shipped checkpoint at its own input size, fed like DSNProvider does (real frame when present)."""
    import cv2
    import torch

    from dsnvo.depth.net.checkpoint import load_checkpoint
    from dsnvo.depth.net.dsn import count_parameters
    from dsnvo.depth.providers import DEFAULT_CHECKPOINT, to_tensor

    model, meta = load_checkpoint(DEFAULT_CHECKPOINT)
    h, w = (int(v) for v in meta["input_size"])
    seqs = SHARED / "kitti" / "sequences"
    files = sorted((seqs / "06" / "image_0").glob("*.png"))[::5] + sorted((seqs / "07" / "image_0").glob("*.png"))[::5]
    first = seqs / "07" / "image_0" / "000000.png"
    if first.is_file():
        files = [first] + [f for f in files if f != first]
    xs = [to_tensor(np.repeat(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)[..., None], 3, axis=2), (h, w)) for f in files]
    if not xs:
        xs = [torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(1))]
    with torch.inference_mode():
        refs = [model(x).float().numpy() for x in xs]
    rows = []
    for eng_name in engines:
        try:
            eng = _engine(model, eng_name, (h, w), threads, checkpoint=DEFAULT_CHECKPOINT)
        except Exception as exc:
            print(f"  shipped {eng_name}: unavailable ({type(exc).__name__}: {str(exc)[:80]})", flush=True)
            continue
        pairs = [(eng(x)[0], r) for x, r in zip(xs, refs)]
        med = _time(eng, xs[0], repeats, warmup)
        r = _row(f"shipped:{meta['encoder']}", model, count_parameters(model), "cpu", eng_name, med, pairs)
        rows.append(r)
        _print(r, f"{w}x{h}")
    print(f"(shipped: differences over {len(xs)} {'real KITTI 06 / 07 frames' if files else 'random image'})")
    return rows


def main(argv=None) -> int:
    import torch

    from dsnvo.depth.net.encoders import ENCODERS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=352)
    ap.add_argument("--width", type=int, default=704)
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    ap.add_argument("--encoders", default=",".join(ENCODERS))
    ap.add_argument("--engines", default=",".join(ENGINES))
    ap.add_argument("--decoder-width", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--no-shipped", action="store_true", help="skip the shipped checkpoint at its own size")
    ap.add_argument("--device", choices=["cpu", "cuda", "all"], default="all")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    engines = [e for e in a.engines.split(",") if e]
    devices = ["cpu"] if a.device == "cpu" else ([] if a.device == "cuda" else ["cpu"])
    if a.device in ("cuda", "all") and torch.cuda.is_available():
        devices.append("cuda")
    rows = []
    print(f"DSN forward pass, batch 1, {a.threads} CPU threads, torch {torch.__version__}, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'encoder':<17} {'width':>5} {'params':>9} {'input':>8} {'device':>6} {'engine':>13} {'ms':>9} {'fps':>7} "
          f"{'max|d| m':>9} {'rel50':>7} {'rel95':>7}")
    size = f"{a.width}x{a.height}"
    with tempfile.TemporaryDirectory(prefix="dsnvo-onnx-bench-") as cache:  # random-weight exports: not kept
        for dev in devices:
            for name in a.encoders.split(","):
                for r in bench(name, a.decoder_width, a.height, a.width, dev, a.repeats, a.warmup,
                               engines, a.threads, cache):
                    rows.append(r)
                    _print(r, size)
    if not a.no_shipped:
        rows += shipped(engines, a.threads, max(a.repeats, 20), max(a.warmup, 3))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"height": a.height, "width": a.width, "threads": a.threads, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
