"""Real-clip VO table of BENCHMARKS.md, regenerated at the current commit (``make bench``).

    python benchmarks/real_clips.py [--kitti $DSNVO_SHARED_DATA/kitti] [--seeds 5] [--out runs/bench/real]
        [--benchmarks BENCHMARKS.md | --no-write]

Runs ``dsnvo.pipeline.run_sequence`` (BA on) on every clip of the KITTI tree with
``none``, ``dsn`` (its two-view first map; seeds from the network's sigma,
``seed_rule = provider``), ``dsn`` with CNN-SVO's seed rule (sigma = mu / 6,
``seed_rule = cnn``: the uncertainty head's seed-rule comparison), ``dsn`` with its
first map from the depth and ``dsn`` with standby two-view maps (seeds 0..N-1: the two-view initialisations
depend on the seed through RANSAC; ``first_map=depth`` does not, its runs are identical)
and ``stereo`` (matched at the corners, the default, and dense SGBM: ``corners=0``) where the
clip has right images (seed 0), and
reports per cell the median Sim(3) ATE with its range over
seeds, the median scale, WEAK frames and new maps. The table replaces the
``real_clips`` block of BENCHMARKS.md (:mod:`benchmarks._doc`) and names the commit
it was measured at (``+dirty`` when the tree had uncommitted changes), so the file
never shows figures of other code without saying so.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from benchmarks._doc import SHARED, commit, measured_at, weak_fraction, write_block  # noqa: E402
from dsnvo.pipeline import PipelineOptions, run_sequence  # noqa: E402


# (label, provider, frontend overrides): the rows of the table
CELLS = (
    ("none", "none", {}),
    ("dsn", "dsn", {}),
    ("dsn, seed_rule=cnn", "dsn", {"seed_rule": "cnn"}),
    ("dsn, first_map=depth", "dsn", {"first_map": "depth"}),
    ("dsn, standby_with_depth=always", "dsn", {"standby_with_depth": "always"}),
    ("stereo", "stereo", {}),
    ("stereo,corners=0", "stereo,corners=0", {}),
)


def run_cell(kitti: Path, seq: str, depth: str, seed: int, out: Path, frontend: dict | None = None,
             label: str | None = None) -> dict:
    """One BA-on run; its Sim(3) ATE (m), scale, WEAK fraction and new maps."""
    cfg = PipelineOptions()
    cfg.data.root = str(kitti)
    cfg.run.out = str(out)
    cfg.run.seed = seed
    cfg.run.progress = False
    cfg.depth.provider = depth
    for k, v in (frontend or {}).items():
        setattr(cfg.frontend, k, v)
    name = f"{re.sub(r'[^A-Za-z0-9_.+]+', '-', label or depth).strip('-')}-s{seed}"  # a path in the spec: one folder
    m = run_sequence(cfg, seq, name=name)
    ev = m.eval
    return {"ate": ev.ate_rmse if ev else None, "scale": ev.ate_scale if ev else None,
            "weak": weak_fraction(out / seq / name), "new_maps": m.new_maps}


def table(rows: list[tuple[str, str, list[dict]]]) -> str:
    """Markdown: one row per (clip, depth) with the median and range over its seeds."""
    out = ["| clip | depth | runs (seeds) | Sim(3) ATE median (m) | range (m) | scale median | WEAK median | new maps |",
           "|---|---|---|---|---|---|---|---|"]
    for seq, depth, runs in rows:
        ate = [r["ate"] for r in runs if r["ate"] is not None]
        sc = [r["scale"] for r in runs if r["scale"] is not None]
        med = f"{np.median(ate):.3f}" if ate else "-"
        rng = f"{min(ate):.3f}-{max(ate):.3f}" if len(ate) > 1 else "-"
        scale = f"{np.median(sc):.3f}" if sc else "-"
        weak = f"{100 * np.median([r['weak'] for r in runs]):.1f} %"
        maps = ",".join(str(r["new_maps"]) for r in runs)
        out.append(f"| {seq} | {depth} | {len(runs)} | {med} | {rng} | {scale} | {weak} | {maps} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default=str(SHARED / "kitti"))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "real"))
    ap.add_argument("--benchmarks", default=str(REPO / "BENCHMARKS.md"), help="file whose real_clips block is rewritten")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    args = ap.parse_args(argv)
    kitti = Path(args.kitti)
    if not (kitti / "sequences").is_dir():
        print(f"{kitti}: no KITTI sequences/ folder; nothing measured", file=sys.stderr)
        return 2
    sha, t0 = commit(), time.perf_counter()
    rows = []
    for seq in sorted(p.name for p in (kitti / "sequences").iterdir() if p.is_dir()):
        stereo = (kitti / "sequences" / seq / "image_1").is_dir()
        for label, depth, fe in CELLS:
            seeds = (1 if stereo else 0) if depth.startswith("stereo") else args.seeds
            runs = [run_cell(kitti, seq, depth, s, Path(args.out), fe, label) for s in range(seeds)]
            if runs:
                rows.append((seq, label, runs))
                print(f"{seq} {label}: " + " ".join(f"{r['ate']:.3f}" for r in runs if r["ate"] is not None),
                      flush=True)
    wall = time.perf_counter() - t0
    text = "\n".join([
        f"{measured_at(sha)}, "
        f"`python benchmarks/real_clips.py --seeds {args.seeds}` ({wall:.0f} s). BA on; "
        "`none` and `dsn` rows over seeds 0..N-1 (the seed reaches the two-view RANSAC of `none`, of `dsn`'s "
        "two-view first map (`frontend.first_map`, default `learned`) and of the standby; `dsn, first_map=depth` "
        "is seed-independent), `stereo` seed 0.",
        "",
        table(rows),
    ])
    print(text)
    if not args.no_write:
        write_block("real_clips", "benchmarks/real_clips.py", text, Path(args.benchmarks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
