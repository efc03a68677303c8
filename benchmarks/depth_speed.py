"""DSN speed benchmark: parameters and frames/s of every encoder (paper Table tab:nets sizes).

    OMP_NUM_THREADS=2 python benchmarks/depth_speed.py [--height 352 --width 704] [--threads 2]
        [--encoders model1,grasp] [--repeats 5] [--device cpu|cuda|all] [--json out.json]

Each encoder is built with its paper decoder width (256, 128 for MobileNetV2-50),
random weights, eval mode, batch 1, float32, under ``torch.inference_mode``;
after ``--warmup`` runs, the median of ``--repeats`` timed forward passes gives
frames/s. CUDA is measured too when available (``--device all``), with
synchronisation around each pass. The paper's goal for this project: Model 1
>= 10 fps at 352x704 on the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time


def bench(name: str, width: int | None, height: int, w: int, device: str, repeats: int, warmup: int) -> dict:
    import torch

    from dsnvo.depth.dsn import build_dsn, count_parameters

    model = build_dsn(name, width).eval().to(device)
    x = torch.rand(1, 3, height, w, device=device)
    times = []
    with torch.inference_mode():
        for i in range(warmup + repeats):
            if device == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            model(x)
            if device == "cuda":
                torch.cuda.synchronize()
            if i >= warmup:
                times.append(time.perf_counter() - t)
    med = statistics.median(times)
    return {
        "encoder": name,
        "decoder_width": model.decoder_width,
        "params": count_parameters(model),
        "device": device,
        "ms": med * 1e3,
        "fps": 1.0 / med,
    }


def main(argv=None) -> int:
    import torch

    from dsnvo.depth.encoders import ENCODERS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=352)
    ap.add_argument("--width", type=int, default=704)
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    ap.add_argument("--encoders", default=",".join(ENCODERS))
    ap.add_argument("--decoder-width", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--device", choices=["cpu", "cuda", "all"], default="all")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    devices = ["cpu"] if a.device == "cpu" else ([] if a.device == "cuda" else ["cpu"])
    if a.device in ("cuda", "all") and torch.cuda.is_available():
        devices.append("cuda")
    rows = []
    print(f"DSN forward pass, {a.width}x{a.height}, batch 1, float32, {a.threads} CPU threads, torch {torch.__version__}")
    print(f"{'encoder':<17} {'width':>5} {'params':>9} {'device':>6} {'ms':>9} {'fps':>7}")
    for dev in devices:
        for name in a.encoders.split(","):
            r = bench(name, a.decoder_width, a.height, a.width, dev, a.repeats, a.warmup)
            rows.append(r)
            print(f"{r['encoder']:<17} {r['decoder_width']:>5} {r['params'] / 1e6:>7.2f} M {dev:>6} {r['ms']:>9.1f} {r['fps']:>7.2f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"height": a.height, "width": a.width, "threads": a.threads, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
