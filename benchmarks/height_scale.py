"""Camera-height scale table of BENCHMARKS.md: every shared real clip with and without it.

    python benchmarks/height_scale.py [--shared $DSNVO_SHARED_DATA] [--seeds 5] [--jobs 2]
        [--out runs/bench/height] [--benchmarks BENCHMARKS.md | --no-write]

Runs ``dsnvo.pipeline.run_sequence`` (BA on) on the KITTI Odometry clips under
``SHARED/kitti`` and the raw drives under ``SHARED/kitti_raw`` (ground truth from their
GPS/IMU) with ``none`` and ``dsn`` (seeds 0..N-1) and ``stereo`` (seed 0: its first map comes from its
depth, no two-view RANSAC), once with the map's
camera-height scale (``frontend.camera_height = 1.65``, the KITTI rig, given explicitly so
that ``stereo`` is measured with it too: by default it is on for ``none`` and ``dsn`` and off
for ``stereo``) and once without (``frontend.camera_height = 0``), and reports per cell the
median Sim(3) ATE with its range over the seeds, the median Sim(3) scale (1 = metric) and the
median SE(3) ATE (no scale alignment: what a metric trajectory is judged by). The table
replaces the ``height_scale`` block of BENCHMARKS.md and names the commit it was measured at.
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

import numpy as np  # noqa: E402

from benchmarks._doc import SHARED, commit, measured_at, write_block  # noqa: E402

PROVIDERS = ("none", "dsn", "stereo")
KITTI_HEIGHT = 1.65


def clips(shared: Path) -> list[tuple[str, str, bool]]:
    """``(data root, sequence, has right images)`` of every Odometry clip and raw drive under ``shared``."""
    out = []
    odo = shared / "kitti" / "sequences"
    if odo.is_dir():
        out += [(str(shared / "kitti"), p.name, (p / "image_1").is_dir()) for p in sorted(odo.iterdir()) if p.is_dir()]
    raw = shared / "kitti_raw"
    if raw.is_dir():
        out += [(str(raw), d.name, (d / "image_01" / "data").is_dir()) for day in sorted(raw.iterdir()) if day.is_dir()
                for d in sorted(day.glob("*_drive_*")) if d.is_dir()]
    return out


def run_cell(job: tuple) -> dict:
    """One run: Sim(3) ATE (m), its scale, SE(3) ATE (m) of the online trajectory, and the Sim(3)
    ATE and scale of ``trajectory_ba`` (``ate_ba``, ``scale_ba``). ``job`` = (root, seq, depth, camera
    height (None: the default), seed, out[, BA on[, preset[, --set overrides]]])."""
    from dsnvo.pipeline import build_config, run_sequence

    from dsnvo.core.errors import DsnvoError

    root, seq, depth, height, seed, out, *rest = job
    ba = rest[0] if rest else True
    preset = rest[1] if len(rest) > 1 else None
    cfg = build_config(preset=preset, overrides=list(rest[2]) if len(rest) > 2 else None)
    cfg.data.root = root
    cfg.run.out = out
    cfg.run.seed = seed
    cfg.run.progress = False
    cfg.depth.provider = depth
    cfg.backend.enabled = ba
    if height is not None:
        cfg.frontend.camera_height = height
    name = (f"{depth}-{preset + '-' if preset else ''}{'h' + format(height, 'g') + '-' if height is not None else ''}"
            f"{'ba' if ba else 'noba'}-s{seed}")
    row = {"seq": seq, "depth": depth, "height": height, "seed": seed, "ba": ba, "preset": preset}
    try:
        m = run_sequence(cfg, seq, name=name)
    except DsnvoError as exc:  # one failed cell does not lose the others
        return {**row, "ate": None, "scale": None, "se3": None, "ate_ba": None, "scale_ba": None, "error": str(exc)}
    ev, eb = m.eval, m.eval_ba
    return {**row, "seq": m.sequence, "ate": ev.ate_rmse if ev else None, "scale": ev.ate_scale if ev else None,
            "se3": (m.ate_se3 or {}).get("rmse"), "ate_ba": eb.ate_rmse if eb else None,
            "scale_ba": eb.ate_scale if eb else None}


def table(res: list[dict]) -> str:
    """Markdown: one row per (clip, depth, height scale) with medians and the Sim(3) ATE range over seeds."""
    out = ["| clip | depth | camera-height scale | seeds | Sim(3) ATE median (m) | range (m) | scale median | "
           "SE(3) ATE median (m) |", "|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["seq"], PROVIDERS.index(r["depth"]), r["height"]) for r in res}, key=lambda k: (k[0], k[1], k[2]))
    for seq, di, h in keys:
        runs = [r for r in res if (r["seq"], PROVIDERS.index(r["depth"]), r["height"]) == (seq, di, h)]
        ate = [r["ate"] for r in runs if r["ate"] is not None]
        sc = [r["scale"] for r in runs if r["scale"] is not None]
        se3 = [r["se3"] for r in runs if r["se3"] is not None]
        med = f"{np.median(ate):.3f}" if ate else "-"
        rng = f"{min(ate):.3f}-{max(ate):.3f}" if len(ate) > 1 else "-"
        out.append(f"| {seq} | {PROVIDERS[di]} | {'on' if h > 0 else 'off'} | {len(runs)} | {med} | {rng} | "
                   f"{np.median(sc):.3f} | {np.median(se3):.3f} |" if sc and se3 else
                   f"| {seq} | {PROVIDERS[di]} | {'on' if h > 0 else 'off'} | {len(runs)} | {med} | {rng} | - | - |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=str(SHARED))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (one thread each)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "height"))
    ap.add_argument("--benchmarks", default=str(REPO / "BENCHMARKS.md"), help="file whose height_scale block is rewritten")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    args = ap.parse_args(argv)
    todo = clips(Path(args.shared))
    if not todo:
        print(f"{args.shared}: no KITTI clip (kitti/sequences) or raw drive (kitti_raw); nothing measured", file=sys.stderr)
        return 2
    sha, t0 = commit(), time.perf_counter()
    jobs = [(root, seq, d, h, s, args.out) for root, seq, right in todo for d in PROVIDERS for h in (KITTI_HEIGHT, 0.0)
            for s in range(1 if d == "stereo" else args.seeds)  # stereo's first map is from its depth: seed-free
            if right or d != "stereo"]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        res = []
        for r in ex.map(run_cell, jobs):
            res.append(r)
            if r["ate"] is None:
                print(f"{r['seq']} {r['depth']} h={r['height']:g} s{r['seed']}: failed: {r.get('error', 'no evaluation')}",
                      flush=True)
                continue
            print(f"{r['seq']} {r['depth']} h={r['height']:g} s{r['seed']}: Sim(3) {r['ate']:.3f} m, scale "
                  f"{r['scale']:.3f}, SE(3) {r['se3']:.3f} m", flush=True)
    wall = time.perf_counter() - t0
    text = "\n".join([
        f"{measured_at(sha)}, "
        f"`python benchmarks/height_scale.py --seeds {args.seeds} --jobs {args.jobs}` ({wall:.0f} s). BA on, `none` and `dsn` "
        f"seeds 0..{args.seeds - 1}, `stereo` seed 0; camera-height scale on: `frontend.camera_height={KITTI_HEIGHT}` (the default, -1, "
        "resolves to it for `none` and `dsn` and to off for `stereo`), off: `frontend.camera_height=0`. Raw drives: "
        "ground truth from their GPS/IMU.",
        "",
        table(res),
    ])
    print(text)
    if not args.no_write:
        write_block("height_scale", "benchmarks/height_scale.py", text, Path(args.benchmarks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
