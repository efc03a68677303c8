"""Option sweep on the shared real clips: named variants of ``--set`` overrides, side by side.

    python benchmarks/sweep.py --depth stereo --seeds 1 \\
        defaults: gauge1:backend.ba.n_gauge_kfs=1,frontend.ba_prior_mode=keyframe \\
        [--clips 06,2011_09_26_drive_0009_sync] [--shared $DSNVO_SHARED_DATA] [--preset cnn-svo]
        [--no-ba] [--jobs 2] [--out runs/bench/sweep]

Each positional argument is a variant ``NAME:KEY=VALUE,KEY=VALUE`` (``NAME:`` alone: the
defaults). Every variant runs ``dsnvo.pipeline.run_sequence`` on every shared clip (KITTI
Odometry clips and raw drives, as ``benchmarks/height_scale.py`` finds them; ``stereo`` only
where there are right images; ``--shared`` may point at any folder with a ``kitti/sequences``
or ``kitti_raw`` tree, a synthetic one written by ``dsnvo data synth`` included) with seeds
0..N-1, and prints per variant and clip the median Sim(3) ATE with its range, the median Sim(3)
scale and the median SE(3) ATE, the median Sim(3) ATE of ``trajectory_ba``, and the wall time. It writes no block: it is for choosing a
default, whose measured figures then go where the option is documented.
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

from benchmarks._doc import SHARED, commit, run_medians  # noqa: E402
from benchmarks.height_scale import clips, run_cell  # noqa: E402
from dsnvo.core.errors import DsnvoError  # noqa: E402
from dsnvo.pipeline.config import build_config  # noqa: E402
from dsnvo.pipeline.sources import depth_spec  # noqa: E402


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``NAME:K=V,K=V`` -> (NAME, ["K=V", "K=V"]); SystemExit with the argument on a malformed one."""
    name, sep, sets = text.partition(":")
    overrides = [s for s in sets.split(",") if s]
    if not sep or not name or any("=" not in s for s in overrides):
        raise SystemExit(f"sweep.py: variant {text!r}: expected NAME:KEY=VALUE,KEY=VALUE (or NAME: for the defaults)")
    return name, overrides


def summary(res: list[dict], variants: list[str]) -> str:
    """One line per variant: per clip median Sim(3) ATE [range], median scale, median SE(3) ATE, and
    (where the runs have it) the median Sim(3) ATE [range] of ``trajectory_ba``."""
    lines = []
    for name in variants:
        cells = []
        for seq in sorted({r["seq"] for r in res}):
            runs = [r for r in res if r["name"] == name and r["seq"] == seq]
            m, b = run_medians(runs), run_medians(runs, "ate_ba", "scale_ba")
            cells.append(f"{seq} failed" if m is None else
                         f"{seq} {m['ate']:.3f} [{m['lo']:.3f}-{m['hi']:.3f}] scale {m['scale']:.3f} SE(3) {m['se3']:.3f}"
                         + ("" if b is None else f" trajectory_ba {b['ate']:.3f} [{b['lo']:.3f}-{b['hi']:.3f}]"))
        lines.append(f"{name} | " + " | ".join(cells))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+", help="NAME:KEY=VALUE,KEY=VALUE (NAME: = the defaults)")
    ap.add_argument("--depth", default="dsn")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--clips", default=None, help="comma-separated sequence names (default: every clip found)")
    ap.add_argument("--shared", default=str(SHARED))
    ap.add_argument("--preset", default=None, help="configuration layer under the overrides (e.g. cnn-svo)")
    ap.add_argument("--no-ba", action="store_true", help="bundle adjustment off")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (one thread each)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "sweep"))
    args = ap.parse_args(argv)
    variants = [parse_variant(v) for v in args.variants]
    for name, sets in variants:  # a bad key or value stops the sweep before any run, in one line
        try:
            build_config(preset=args.preset, overrides=sets)
        except DsnvoError as exc:
            raise SystemExit(f"sweep.py: variant {name!r}: {exc}")
    want = set(args.clips.split(",")) if args.clips else None
    stereo = depth_spec(args.depth).needs_right  # stereo, stereo,corners=0, ...: clips with right images only
    todo = [(root, seq) for root, seq, right in clips(Path(args.shared))
            if (want is None or seq in want) and (not stereo or right)]
    if not todo:
        print(f"{args.shared}: no clip to run (--clips {args.clips}, --depth {args.depth})", file=sys.stderr)
        return 2
    jobs = [(name, (root, seq, args.depth, None, s, f"{args.out}/{name}", not args.no_ba, args.preset, sets))
            for root, seq in todo for name, sets in variants for s in range(args.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        res = [dict(r, name=name) for (name, _), r in zip(jobs, ex.map(run_cell, [job for _, job in jobs]))]
    for r in res:
        if r["ate"] is None:
            print(f"{r['seq']} {r['name']} s{r['seed']}: failed: {r.get('error')}", file=sys.stderr)
    print(f"commit {commit()}, --depth {args.depth}, seeds 0..{args.seeds - 1}, BA {'off' if args.no_ba else 'on'}"
          f"{', preset ' + args.preset if args.preset else ''}, {time.perf_counter() - t0:.0f} s")
    print(summary(res, [name for name, _ in variants]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
