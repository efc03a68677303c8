"""The results table of README.md and BENCHMARKS.md: every shared real clip with dsnvo's defaults.

    python benchmarks/results.py [--shared $DSNVO_SHARED_DATA] [--seeds 5] [--jobs 2]
        [--out runs/bench/results] [--no-write]
    python benchmarks/results.py --preset cnn-svo     # the cnn_svo_preset block: the preset beside the defaults

Runs ``dsnvo.pipeline.run_sequence`` with the defaults on the KITTI Odometry clips under
``SHARED/kitti`` and the raw drives under ``SHARED/kitti_raw`` (ground truth from their GPS/IMU),
with ``none``, ``dsn`` (the shipped network; seeds 0..N-1) and ``stereo`` (seed 0: its first map
comes from its depth, so every seed gives the same run) where the clip has right images, BA on
and off. Per cell: the median Sim(3) ATE of the online trajectory with its range over seeds, the
median Sim(3) scale (1 = metric) and the median SE(3) ATE (no scale alignment); with BA, also the
median Sim(3) ATE and scale of ``trajectory_ba`` (every frame re-anchored on the keyframes as BA
and the scale corrections left them). The table replaces the ``results``
block of BENCHMARKS.md and of README.md and names the commit it was measured at. With
``--preset NAME`` every cell also runs under that preset (``dsnvo run --preset NAME``), the
table has a row per configuration, and the block is ``cnn_svo_preset`` (BENCHMARKS.md only).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks._doc import SHARED, commit, measured_at, run_medians, write_block  # noqa: E402
from benchmarks.height_scale import clips, run_cell  # noqa: E402

PROVIDERS = ("none", "dsn", "stereo")


def _cell(runs: list[dict], after_ba: bool = False) -> str:
    """``Sim(3) median (range) / scale / SE(3)`` of one cell's online trajectories, or (``after_ba``)
    ``Sim(3) median (range) / scale`` of their ``trajectory_ba``."""
    m = run_medians(runs, "ate_ba", "scale_ba") if after_ba else run_medians(runs)
    if m is None:
        return "failed"
    rng = f" ({m['lo']:.3f}-{m['hi']:.3f})" if m["n"] > 1 else ""
    failed = f", {len(runs) - m['n']} failed" if m["n"] < len(runs) else ""
    return f"{m['ate']:.3f}{rng} / {m['scale']:.3f}" + ("" if after_ba else f" / {m['se3']:.3f}") + failed


def table(res: list[dict]) -> str:
    """Markdown: one row per (clip, depth[, configuration]), BA on and off side by side."""
    presets = sorted({r.get("preset") for r in res}, key=lambda p: (p is not None, p or ""))
    multi = len(presets) > 1
    out = ["| clip | depth |" + (" configuration |" if multi else "") + " runs | BA on: Sim(3) ATE m (range) / scale / "
           "SE(3) ATE m | BA on, `trajectory_ba`: Sim(3) ATE m (range) / scale | BA off: Sim(3) / scale / SE(3) |",
           "|---|---|" + ("---|" if multi else "") + "---|---|---|---|"]
    for seq in sorted({r["seq"] for r in res}):
        for d in PROVIDERS:
            for p in presets:
                cell = [r for r in res if r["seq"] == seq and r["depth"] == d and r.get("preset") == p]
                on, off = [r for r in cell if r["ba"]], [r for r in cell if not r["ba"]]
                if on or off:
                    conf = f" {'`--preset ' + p + '`' if p else 'defaults'} |" if multi else ""
                    out.append(f"| {seq} | `{d}` |{conf} {len(on)} | {_cell(on)} | {_cell(on, True)} | {_cell(off)} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(SHARED))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (one thread each)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "results"))
    ap.add_argument("--preset", default=None, help="also run every cell under this preset (block cnn_svo_preset)")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    args = ap.parse_args(argv)
    todo = clips(Path(args.shared))
    if not todo:
        print(f"{args.shared}: no KITTI clip (kitti/sequences) or raw drive (kitti_raw); nothing measured", file=sys.stderr)
        return 2
    sha, t0 = commit(), time.perf_counter()
    confs = [None] + ([args.preset] if args.preset else [])
    jobs = [(root, seq, d, None, s, args.out, ba, p) for root, seq, right in todo for d in PROVIDERS
            for ba in (True, False) for p in confs
            for s in range(1 if d == "stereo" else args.seeds) if right or d != "stereo"]
    res = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        for r in ex.map(run_cell, jobs):
            res.append(r)
            tag = f"{r['seq']} {r['depth']} {r.get('preset') or 'defaults'} {'ba' if r['ba'] else 'noba'} s{r['seed']}"
            print(f"{tag}: failed: {r.get('error', 'no evaluation')}" if r["ate"] is None else
                  f"{tag}: Sim(3) {r['ate']:.3f} m, scale {r['scale']:.3f}, SE(3) {r['se3']:.3f} m", flush=True)
    wall = time.perf_counter() - t0
    text = "\n".join([
        f"{measured_at(sha)}, "
        f"`python benchmarks/results.py --seeds {args.seeds} --jobs {args.jobs}"
        f"{' --preset ' + args.preset if args.preset else ''}` ({wall:.0f} s). Defaults "
        f"(the camera-height scale on for `none` and `dsn`), `none` and `dsn` seeds 0..{args.seeds - 1}, `stereo` "
        "seed 0 (its runs do not depend on the seed). Raw drives: ground truth from their GPS/IMU. The defaults "
        "were chosen on these clips."
        + (f" `--preset {args.preset}` runs the same cells with that configuration layer (docs/design.md)."
           if args.preset else ""),
        "",
        table(res),
    ])
    print(text)
    if not args.no_write:
        if args.preset:
            write_block("cnn_svo_preset", "benchmarks/results.py", text, REPO / "BENCHMARKS.md")
        else:
            for doc in (REPO / "BENCHMARKS.md", REPO / "README.md"):
                write_block("results", "benchmarks/results.py", text, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
