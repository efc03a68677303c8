"""Online adaptation of the DSN (``dsn,adapt=1``) against the shipped network: depth and VO.

    python benchmarks/adapt.py [--shared $DSNVO_SHARED_DATA] [--seeds 3] [--jobs 2]
        [--spec adapt=1] [--out runs/bench/adapt] [--no-write]

Depth: the VO runs with the adapting network on frames 0-35 of the raw drive 0009; the
network it leaves in the run folder (``dsn_adapted.pt``) is evaluated against the LiDAR of
frames 36-50 of that drive (frames it never adapted on) and of ``kitti_depth_samples``
(other drives: what the adaptation costs elsewhere), next to the shipped network: AbsRel,
delta1 and the median pred/true per range bin.

VO: every shared clip (``run_cell`` of ``benchmarks/height_scale.py``, BA on, the default
camera height), ``dsn`` (the default engine), ``dsn,engine=torch`` (the engine adaptation
runs in) and ``dsn,engine=torch,<spec>`` on seeds 0..N-1: median Sim(3) ATE with its range,
median scale, median SE(3) ATE. Rewrites the ``depth_adapt`` block of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import multiprocessing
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

DRIVE = "2011_09_26/0009"
ADAPT_FRAMES = (0, 36)


def depth_rows(shared: Path, spec: str, out: str) -> list[str]:
    """The depth table's rows: shipped and adapted network on the drive's later frames and other drives."""
    from dsnvo.depth.eval.evaluate import _odometry_items, _open_reader, evaluate_provider, kitti_depth_items
    from dsnvo.depth.providers import make_provider
    from dsnvo.pipeline import build_config, run_sequence

    raw = shared / "kitti_raw"
    cfg = build_config()
    cfg.data.root, cfg.run.out, cfg.run.progress = str(raw), out, False
    cfg.depth.provider = f"dsn,engine=torch,{spec}"
    m = run_sequence(cfg, DRIVE, frames=f"{ADAPT_FRAMES[0]}:{ADAPT_FRAMES[1]}", name="adapt-depth")
    ckpt = next(Path(out).rglob("adapt-depth/dsn_adapted.pt"))
    jobs = (m.depth_adapt or {}).get("jobs", [])
    sets = [(f"0009 frames {ADAPT_FRAMES[1]}-50 (LiDAR)",
             list(_odometry_items(_open_reader(raw, DRIVE, "kitti-raw"), None, (ADAPT_FRAMES[1], None))))]
    if (shared / "kitti_depth_samples").is_dir():
        sets.append(("kitti_depth_samples (LiDAR)", list(kitti_depth_items(shared / "kitti_depth_samples"))))
    rows = []
    for label, p in (("shipped", "dsn,engine=torch"), (f"adapted on 0009 frames 0-{ADAPT_FRAMES[1] - 1} "
                                                       f"({len(jobs)} jobs)", f"dsn:{ckpt},engine=torch")):
        prov = make_provider(p, threads=2)
        for name, items in sets:
            r = evaluate_provider(prov, items, bins=True)
            bins = " / ".join(f"{b['ratio']:.2f}" for b in r["bins"])
            rows.append(f"| {name} | {label} | {r['abs_rel']:.3f} | {r['d1']:.3f} | {bins} |")
            print(rows[-1], flush=True)
    return rows


def vo_table(res: list[dict], specs: list[str]) -> list[str]:
    out = ["| clip | depth | seeds | Sim(3) ATE median (m) | range (m) | scale median | SE(3) ATE median (m) |",
           "|---|---|---|---|---|---|---|"]
    for seq in sorted({r["seq"] for r in res}):
        for d in specs:
            m = run_medians([r for r in res if r["seq"] == seq and r["depth"] == d])
            if m is None:
                out.append(f"| {seq} | `{d}` | 0 | failed | - | - | - |")
                continue
            out.append(f"| {seq} | `{d}` | {m['n']} | {m['ate']:.3f} | {m['lo']:.3f}-{m['hi']:.3f} | "
                       f"{m['scale']:.3f} | {m['se3']:.3f} |")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(SHARED))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--spec", default="adapt=1", help="the adaptation's --depth options")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "adapt"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    shared = Path(args.shared)
    if not (shared / "kitti_raw").is_dir():
        print(f"{shared}: no kitti_raw drive; nothing measured", file=sys.stderr)
        return 2
    sha, t0 = commit(), time.perf_counter()
    drows = depth_rows(shared, args.spec, args.out)
    specs = ["dsn", "dsn,engine=torch", f"dsn,engine=torch,{args.spec}"]
    jobs = [(root, seq, d, None, s, args.out) for root, seq, _ in clips(shared) for d in specs for s in range(args.seeds)]
    # spawn: the parent has run torch (its OpenMP pool would deadlock a forked child)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        res = []
        for r in ex.map(run_cell, jobs):
            res.append(r)
            print(f"{r['seq']} {r['depth']} s{r['seed']}: " + (f"Sim(3) {r['ate']:.3f} m, scale {r['scale']:.3f}, "
                                                              f"SE(3) {r['se3']:.3f} m" if r["ate"] is not None
                                                              else f"failed: {r.get('error')}"), flush=True)
    wall = time.perf_counter() - t0
    text = "\n".join([
        f"{measured_at(sha)}, "
        f"`python benchmarks/adapt.py --seeds {args.seeds} --jobs {args.jobs} --spec {args.spec}` ({wall:.0f} s).",
        "",
        "Depth (median pred/true per range bin 0-10 / 10-20 / 20-40 / 40-80 m):",
        "",
        "| LiDAR of | network | AbsRel | delta1 | pred/true per bin |", "|---|---|---|---|---|",
        *drows,
        "",
        f"VO (BA on, seeds 0..{args.seeds - 1}):",
        "",
        *vo_table(res, specs),
    ])
    print(text)
    if not args.no_write:
        write_block("depth_adapt", "benchmarks/adapt.py", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
