"""Long synthetic drive (a 4 km loop at KITTI's image size), regenerated at the current commit.

    python benchmarks/long_drive.py [--preset sim03] [--frames 4000] [--size 1241x376]
        [--depths gt,dsn,none] [--jobs 2] [--data DIR] [--out runs/bench/long] [--block NAME] [--no-write]
    python benchmarks/long_drive.py --size 640x192 --block long_drive_640   # the presets' own size

Renders the preset once (``dsnvo data synth``; kept in ``--data``, default
``$DSNVO_CACHE/long/<preset>-<frames>-<WxH>`` or ``~/.cache/dsnvo/long/...``: about
16 minutes and 1.5 GB for 4,000 frames at 1241x376 on 2 cores), then runs ``dsnvo run``
(BA on, seed 0) once per depth source, ``--jobs`` of them side by side, and reports per
run: Sim(3) ATE, its scale, KITTI t_rel / r_rel, the share of WEAK frames, new maps,
keyframes and fps. The table replaces the ``--block`` block of BENCHMARKS.md (``long_drive``)
and names the commit it was measured at. The size defaults to KITTI's, the size the front
end's feature counts (``quality_min_good`` 50 inliers, 30 px grid) come from; at the presets'
own 640x192 the grid is finer (``frontend.grid_size = 0``: 20 px), the drive as it
states it (``long_drive_640`` block). Runs side by side share the two cores, so their fps
are lower than alone.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks._doc import commit, measured_at, weak_fraction, write_block  # noqa: E402

PY = sys.executable


def _cache_root() -> Path:
    env = os.environ.get("DSNVO_CACHE")
    return (Path(env) if env else Path.home() / ".cache" / "dsnvo") / "long"


def _render(preset: str, frames: int, size: str, data: Path) -> float:
    """Render the drive into ``data`` unless it is there; returns the seconds it took (0 when cached)."""
    if (data / "sequences" / preset).is_dir():
        return 0.0
    t0 = time.perf_counter()
    cmd = [PY, "-m", "dsnvo", "data", "synth", "--seq", preset, "--frames", str(frames), "--size", size,
           "--out", str(data)]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"long_drive: rendering failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
    return time.perf_counter() - t0


def _run(preset: str, data: Path, depth: str, out: Path) -> dict:
    """One ``dsnvo run`` (BA on, seed 0); its figures, or ``{"error": ...}``."""
    name = depth.replace(",", "-").replace("=", "-")
    cmd = [PY, "-m", "dsnvo", "run", "--seq", preset, "--data", str(data), "--depth", depth, "--out", str(out),
           "--name", name, "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    rd = out / preset / name
    if r.returncode != 0 or not (rd / "metrics.json").exists():
        tail = (r.stderr or r.stdout).strip().splitlines()
        return {"depth": depth, "error": tail[-1] if tail else f"exit {r.returncode}"}
    m = json.loads((rd / "metrics.json").read_text())
    ev = m.get("eval") or {}
    kitti = ev.get("kitti") or {}
    return {"depth": depth, "ate": (ev.get("ate") or {}).get("rmse"), "scale": (ev.get("ate") or {}).get("scale"),
            "t_rel": kitti.get("t_rel"), "r_rel": kitti.get("r_rel"), "path": kitti.get("path_length_m"),
            "weak": weak_fraction(rd), "new_maps": m["new_maps"],
            "keyframes": m["keyframes"], "tracked": m["tracked_fraction"], "fps": m["fps"]["total"],
            "wall": wall, "frames": m["frames"]}


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def table(results: list[dict]) -> str:
    """Markdown: one row per depth source."""
    out = ["| depth | Sim(3) ATE (m) | % of path | scale | t_rel (%) | r_rel (deg/100 m) | WEAK | new maps "
           "| keyframes | tracked | fps.total | wall (s) |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        if "error" in r:
            out.append(f"| {r['depth']} | failed: {r['error']} |" + " |" * 10)
            continue
        pct = None if r["ate"] is None or not r["path"] else 100 * r["ate"] / r["path"]
        out.append(f"| {r['depth']} | {_fmt(r['ate'], '.2f')} | {_fmt(pct, '.2f')} | {_fmt(r['scale'], '.3f')} "
                   f"| {_fmt(r['t_rel'], '.2f')} | {_fmt(r['r_rel'], '.2f')} | {100 * r['weak']:.1f} % "
                   f"| {r['new_maps']} | {r['keyframes']} | {100 * r['tracked']:.1f} % | {r['fps']:.1f} "
                   f"| {r['wall']:.0f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="sim03")
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--size", default="1241x376", help="WxH of the rendered frames")
    ap.add_argument("--depths", default="gt,dsn,none", help="comma-separated depth sources, one run each")
    ap.add_argument("--jobs", type=int, default=2, help="runs side by side")
    ap.add_argument("--data", default=None, help="dataset root of the rendered drive (rendered when missing)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "long"))
    ap.add_argument("--benchmarks", default=str(REPO / "BENCHMARKS.md"), help="file whose long_drive block is rewritten")
    ap.add_argument("--block", default="long_drive", help="BENCHMARKS.md block to rewrite")
    ap.add_argument("--no-write", action="store_true", help="print the table only")
    args = ap.parse_args(argv)
    data = Path(args.data) if args.data else _cache_root() / f"{args.preset}-{args.frames}-{args.size}"
    sha, t0 = commit(), time.perf_counter()
    t_render = _render(args.preset, args.frames, args.size, data)
    depths = [d for d in args.depths.split(",") if d]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(lambda d: _run(args.preset, data, d, Path(args.out)), depths))
    for r in results:
        print(r, flush=True)
    wall = time.perf_counter() - t0
    render = f"rendered in {t_render:.0f} s, " if t_render else "rendering cached, "
    cmd = (f"python benchmarks/long_drive.py --preset {args.preset} --frames {args.frames} --size {args.size} "
           f"--depths {args.depths} --jobs {args.jobs}" + (f" --block {args.block}" if args.block != "long_drive" else ""))
    text = "\n".join([
        f"{measured_at(sha)}, `{cmd}` "
        f"({render}{wall - t_render:.0f} s of runs, {args.jobs} side by side). Synthetic preset `{args.preset}` "
        f"rendered for {args.frames} frames at {args.size}; BA on, seed 0; t_rel / r_rel over KITTI's "
        "100-800 m segments.",
        "",
        table(results),
    ])
    print(text)
    if not args.no_write:
        write_block(args.block, "benchmarks/long_drive.py", text, Path(args.benchmarks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
