"""What each of dsnvo's departures from CNN-SVO is worth: the defaults with one CNN-SVO behaviour put back.

    python benchmarks/deviations.py [--shared $DSNVO_SHARED_DATA] [--seeds 5] [--jobs 2]
        [--depth dsn] [--out runs/bench/deviations] [--no-write]

For every shared real clip, ``dsn`` (the paper's row) with dsnvo's defaults and with each
deviation of ``docs/design.md``'s "What is whose" table switched back to what CNN-SVO does
(the options of ``dsnvo/configs/cnn-svo.toml``, one group at a time), BA on and off, seeds
0..N-1. Per cell the median Sim(3) ATE over the seeds and, beside it, the median Sim(3) scale;
the last column is the whole ``--preset cnn-svo``. Rewrites the ``deviations`` block of
BENCHMARKS.md (its reading is linked from the design notes).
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

#: (name, what CNN-SVO does, --set overrides that put it back); "preset" is the whole preset
DEVIATIONS = [
    ("defaults", "dsnvo's defaults", []),
    ("first map", "every corner of the first frame at its network depth", ["frontend.first_map=depth"]),
    ("seed start", "inverse-depth sigma mu / 6 (not the network's sigma)", ["frontend.seed_rule=cnn"]),
    ("epipolar search", "mu +- 1 sigma, no ratio test, no length cap",
     ["frontend.seed_search_sigmas=1.0", "frontend.seed_match_ratio=1.0", "frontend.seed_max_epi_length=100000.0"]),
    ("outlier density", "the C++ draw of a depth in metres (its expected value)", ["frontend.seed_outlier_model=cnnsvo"]),
    ("seed lifetime", "3 keyframes; the 5 previous keyframes update every seed",
     ["frontend.seed_max_kf_age=3", "frontend.n_backward_keyframes=5", "frontend.backward_seeds=all"]),
    ("seed budget", "every seed in view updated every frame", ["frontend.seed_max_per_frame=1000000"]),
    ("tracking failure", "fewer than 50 inliers", ["frontend.quality_min_tracked=50", "frontend.quality_min_good=50"]),
    ("features", "Shi-Tomasi score 30 over 4 levels, 30 px cells, 200 features",
     ["frontend.corner_score=shi_tomasi", "frontend.corner_min_score=30.0", "frontend.corner_n_levels=4",
      "frontend.grid_size=30", "frontend.max_features=200"]),
    ("reference patches", "sampled from the pyramid level of the point's feature", ["frontend.ref_patch_level=feature"]),
    ("keyframes", "distance 1 % or at most 100 tracked", ["frontend.kf_min_dist=0.01", "frontend.kf_min_tracked=101"]),
    ("BA", "5 core keyframes, no depth terms, 10 iterations",
     ["backend.window=5", "backend.depth_priors=false", "backend.ba.max_iterations=10"]),
    ("scale", "the network's (no camera height)", ["frontend.camera_height=0"]),
    ("preset", "all of the above (`--preset cnn-svo`)", None),
]


def table(res: list[dict]) -> str:
    """Markdown: a row per deviation, a column per (clip, BA on / off): median Sim(3) ATE m (median scale)."""
    seqs = sorted({r["seq"] for r in res})
    head = "| deviation put back | CNN-SVO does | " + " | ".join(f"{s} BA on | {s} BA off" for s in seqs) + " |"
    out = [head, "|---|---|" + "---|---|" * len(seqs)]
    for name, what, _ in DEVIATIONS:
        cells = []
        for s in seqs:
            for ba in (True, False):
                m = run_medians([r for r in res if (r["seq"], r["name"], r["ba"]) == (s, name, ba)])
                cells.append("failed" if m is None else f"{m['ate']:.3f} ({m['scale']:.2f})")
        out.append(f"| {name} | {what} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(SHARED))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--depth", default="dsn")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "deviations"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    todo = clips(Path(args.shared))
    if not todo:
        print(f"{args.shared}: no KITTI clip or raw drive; nothing measured", file=sys.stderr)
        return 2
    sha, t0 = commit(), time.perf_counter()
    # one output folder per deviation: run_cell names its runs by depth, BA and seed
    cells = [(name, (root, seq, args.depth, None, s, f"{args.out}/{name.replace(' ', '_')}", ba,
                     "cnn-svo" if sets is None else None, sets or []))
             for root, seq, _ in todo for name, _, sets in DEVIATIONS for ba in (True, False) for s in range(args.seeds)]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        res = []
        for (name, _), r in zip(cells, ex.map(run_cell, [job for _, job in cells])):
            r["name"] = name
            res.append(r)
            print(f"{r['seq']} {r['name']} {'ba' if r['ba'] else 'noba'} s{r['seed']}: "
                  + (f"{r['ate']:.3f} m, scale {r['scale']:.3f}" if r["ate"] is not None else f"failed: {r.get('error')}"),
                  flush=True)
    wall = time.perf_counter() - t0
    text = "\n".join([
        f"{measured_at(sha)}, "
        f"`python benchmarks/deviations.py --seeds {args.seeds} --jobs {args.jobs} --depth {args.depth}` ({wall:.0f} s). "
        f"`{args.depth}`, seeds 0..{args.seeds - 1}; each cell the median Sim(3) ATE (m) and, in brackets, the median "
        "Sim(3) scale (1 = metric). Raw drives: ground truth from their GPS/IMU.",
        "",
        table(res),
    ])
    print(text)
    if not args.no_write:
        write_block("deviations", "benchmarks/deviations.py", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
