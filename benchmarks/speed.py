"""Speed benchmark: front end, per stage, DSN inference, BA, rendering, memory.

    python benchmarks/speed.py [--out runs/bench] [--repeats 3] [--long sim03] [--quick]
        [--data $DSNVO_SHARED_DATA/kitti] [--e2e-only] [--before DIR]

Collects, in one run on this machine:
- end to end: ``fps.total`` of ``dsnvo run`` on KITTI 07 (``dsn``, ``none``) and 06
  (``stereo``), plus the tuned options (async BA, half-resolution SGBM), as ratios
  to a tutorial-style ORB + essential-matrix VO (``benchmarks/tutorial_vo.py``) run
  on the same 160 frames of 07, everything interleaved ``--repeats`` times
  (``--before DIR`` adds the same runs from another source tree); ``--e2e-only``;
- front-end frames/s of tracking + mapping at 1241x376 with precomputed depth
  and per-stage times (``benchmarks/frontend_speed.py``), median and spread
  over ``--repeats`` runs, and the classical OpenCV baseline's frames/s on the
  same frames (so a ratio can be quoted);
- DSN inference frames/s per encoder at 352x704 (``benchmarks/depth_speed.py``);
- milliseconds per BA window (``benchmarks/ba_speed.py``);
- synthetic rendering frames/s (``benchmarks/render_speed.py``);
- peak resident memory of a long synthetic run (``dsnvo run --seq sim03``, the
  >= 1 km loop) sampled over time, and time per frame first vs last 200 frames;
- peak memory of DSN training at batch 8 on the CPU (a few steps).
Writes ``speed.md`` under ``--out``, prints it and rewrites the ``speed`` block of
BENCHMARKS.md (with the commit; not with ``--no-write``).
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

#: the folder of real KITTI clips (``$DSNVO_SHARED_DATA``, as in benchmarks/_doc.py)
SHARED = Path(os.environ.get("DSNVO_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable


def _run(cmd: list[str], timeout: int = 1800, env=None, cwd=None) -> tuple[str, float]:
    t0 = time.perf_counter()
    env = dict(os.environ, **(env or {}))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd or REPO, env=env)
    out = r.stdout + (f"\n[exit {r.returncode}] {r.stderr[-2000:]}" if r.returncode else "")
    return out.strip(), time.perf_counter() - t0


def _peak_rss(cmd: list[str], timeout: int = 3600, env=None) -> dict:
    """Run ``cmd`` and sample its resident memory (MiB) every 0.5 s."""
    env = dict(os.environ, **(env or {}))
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[float, float]] = []

    def sample():
        while p.poll() is None:
            try:
                for line in open(f"/proc/{p.pid}/status"):
                    if line.startswith("VmRSS"):
                        samples.append((time.perf_counter() - t0, int(line.split()[1]) / 1024))
            except OSError:
                break
            time.sleep(0.5)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, err = p.communicate(timeout=timeout)
    th.join()
    rss = [s[1] for s in samples] or [float("nan")]
    n = len(rss)
    return {"peak_mib": max(rss), "quartiles_mib": [rss[min(n - 1, int(q * n))] for q in (0.25, 0.5, 0.75)] + [rss[-1]],
            "wall_s": time.perf_counter() - t0, "stdout": out.strip(), "stderr": err.strip()[-1500:],
            "returncode": p.returncode}


def _classical_fps(n_frames: int) -> int:
    """Frames/s of the OpenCV baseline at 1241x376 (frames rendered first, not timed)."""
    from dataclasses import replace

    import cv2

    from dsnvo.core.types import Frame
    from dsnvo.data.synthetic import PRESETS, render_frames, synth_camera
    from dsnvo.frontend.classical import ClassicalVO

    cfg = replace(PRESETS["sim00"], n_frames=n_frames, width=1241, height=376)
    frames = [Frame(i, 0.1 * i, left) for i, _, left, _, _ in render_frames(cfg)]
    times = []
    for rep in range(3):
        cv2.setRNGSeed(rep)
        vo = ClassicalVO(synth_camera(cfg))
        t0 = time.perf_counter()
        for f in frames:
            vo.process(f)
        times.append(time.perf_counter() - t0)
    fps = [n_frames / t for t in times]
    print(f"classical VO 1241x376: {statistics.median(fps):.1f} frames/s (median of 3 runs, "
          f"min {min(fps):.1f}, max {max(fps):.1f}) over {n_frames} frames")
    return 0


#: end-to-end runs of the ratio table: (label, sequence, depth spec, extra --set overrides)
E2E_RUNS = [
    ("07 dsn", "07", "dsn", []),
    ("07 none", "07", "none", []),
    ("06 stereo", "06", "stereo", []),
    ("06 stereo,corners=0", "06", "stereo,corners=0", []),
]
#: the same with this branch's speed options (not defaults): async BA merged at the next frame (identical
#: results to synchronous BA, see tests/pipeline/test_async_ba.py) and half-resolution SGBM
E2E_TUNED = [
    ("07 dsn +async1", "07", "dsn", ["backend.async_merge_frames=1"]),
    ("07 dsn,engine=openvino-bf16 +async1", "07", "dsn,engine=openvino-bf16", ["backend.async_merge_frames=1"]),
    ("07 dsn,engine=openvino-int8", "07", "dsn,engine=openvino-int8", []),
    ("07 none +async1", "07", "none", ["backend.async_merge_frames=1"]),
    ("06 stereo,corners=0,scale=0.5 +async1", "06", "stereo,corners=0,scale=0.5", ["backend.async_merge_frames=1"]),
]


def _e2e(data: str, out: Path, repeats: int, before: str | None) -> str:
    """dsnvo fps.total per clip / depth against the tutorial ORB VO, all interleaved in one run."""
    import json

    trees = [("after", str(REPO))] + ([("before", str(Path(before).resolve()))] if before else [])
    fps: dict[tuple[str, str], list[float]] = {}
    wall: dict[tuple[str, str], list[float]] = {}
    ate: dict[tuple[str, str], float] = {}
    base: list[float] = []
    env1 = {"OMP_NUM_THREADS": "1"}
    for rep in range(repeats):
        body, _ = _run([PY, "benchmarks/tutorial_vo.py", "--data", data, "--seq", "07", "--frames", "160",
                        "--reps", "1"], env=env1)
        try:
            base.append(float(body.rsplit("median", 1)[1].split()[0]))
        except (IndexError, ValueError):
            return f"tutorial baseline failed: {body[-500:]}"
        for tree_label, tree in trees:
            runs = E2E_RUNS + (E2E_TUNED if tree_label == "after" else [])
            for label, seq, depth, sets in runs:
                rd = out.resolve() / "e2e" / tree_label / f"r{rep}" / label.replace(" ", "_").replace(",", "_").replace("=", "")
                cmd = [PY, "-m", "dsnvo", "run", "--seq", seq, "--data", data, "--depth", depth, "--out", str(rd),
                       "--quiet", "--name", "run"] + [x for kv in sets for x in ("--set", kv)]
                # cwd = the tree: `python -m` puts the working directory first on sys.path
                body, _ = _run(cmd, env={**env1, "PYTHONPATH": tree}, cwd=tree)
                mj = rd / seq / "run" / "metrics.json"
                if not mj.exists():
                    print(f"[{tree_label} {label}] failed: {body[-400:]}", file=sys.stderr)
                    continue
                m = json.loads(mj.read_text())
                fps.setdefault((tree_label, label), []).append(float(m["fps"]["total"]))
                wall.setdefault((tree_label, label), []).append(float(m["frames"]) / float(m["wall_s"]))
                ate[(tree_label, label)] = float(m["eval"]["ate"]["rmse"])
    b = statistics.median(base)
    lines = [f"tutorial ORB+E VO on KITTI 07, 160 frames: median {b:.1f} frames/s over {len(base)} runs "
             f"({', '.join(f'{x:.1f}' for x in base)})",
             "fps.total: frames / time in the reading, depth, front-end and BA stages; wall fps: frames / wall "
             "time of the whole frame loop (also writing the per-frame outputs and the resume snapshots)",
             f"{'tree':<7} {'clip / depth':<30} {'fps.total (median)':>18} {'runs':>22} {'x baseline':>10} "
             f"{'wall fps':>8} {'x baseline':>10} {'ATE m':>7}"]
    for (tree_label, label), v in fps.items():
        med = statistics.median(v)
        wmed = statistics.median(wall[(tree_label, label)])
        lines.append(f"{tree_label:<7} {label:<30} {med:18.1f} {', '.join(f'{x:.1f}' for x in v):>22} {med / b:10.2f} "
                     f"{wmed:8.1f} {wmed / b:10.2f} {ate[(tree_label, label)]:7.3f}")
    lines.append(f"load average at the end {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return "\n".join(lines)


def _section(title: str, body: str, seconds: float | None = None) -> list[str]:
    head = f"### {title}" + (f" ({seconds:.0f} s)" if seconds is not None else "")
    return [head, "", "```", body.strip() or "(no output)", "```", ""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "runs" / "bench"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--long", default="sim03", help="synthetic preset for the memory / flat-time run")
    ap.add_argument("--quick", action="store_true", help="short versions of every measurement (smoke test)")
    ap.add_argument("--data", default=str(SHARED / "kitti"), help="KITTI root (06, 07)")
    ap.add_argument("--e2e-only", action="store_true", help="only the end-to-end ratio table")
    ap.add_argument("--before", help="another source tree (e.g. an export of the previous commit) to run side by side")
    ap.add_argument("--no-write", action="store_true", help="do not rewrite BENCHMARKS.md's speed block")
    ap.add_argument("--classical-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, default=150, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.classical_only:
        return _classical_fps(args.frames)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env1 = {"OMP_NUM_THREADS": "1"}
    sys.path.insert(0, str(REPO))
    from benchmarks._doc import commit, measured_at

    lines = [f"{measured_at(commit())}, "
             f"`python benchmarks/speed.py {' '.join(argv if argv is not None else sys.argv[1:])}`.", ""]
    if Path(args.data, "sequences", "07").is_dir():
        t0 = time.perf_counter()
        body = _e2e(args.data, out, 1 if args.quick else args.repeats, args.before)
        lines += _section("End to end: dsnvo fps.total vs the tutorial ORB + essential-matrix VO (KITTI 07, 160 frames)",
                          body, time.perf_counter() - t0)
    else:
        lines += [f"End-to-end table skipped: no KITTI 07 under {args.data}.", ""]
    if args.e2e_only:
        _finish(lines, out, args.no_write)
        return 0

    fe = REPO / "benchmarks" / "frontend_speed.py"
    if fe.exists():
        # Repeated runs on the same cached renders: median and spread of frames/s.
        cache = out / "frontend_frames.npz"
        bodies, fps_runs, t_total = [], [], 0.0
        for rep in range(args.repeats):
            js = out / f"frontend_speed_{rep}.json"
            cmd = [PY, str(fe), "--frames", "60" if args.quick else "300", "--cache", str(cache), "--json", str(js)]
            body, dt = _run(cmd, env=env1)
            t_total += dt
            bodies.append(body)
            try:
                import json

                fps_runs.append(float(json.loads(js.read_text())["fps"]))
            except Exception:
                pass
        summary = ""
        if fps_runs:
            summary = (f"\nfront-end frames/s over {len(fps_runs)} runs: median {statistics.median(fps_runs):.1f}, "
                       f"min {min(fps_runs):.1f}, max {max(fps_runs):.1f}")
        lines += _section("Front end (tracking + mapping at 1241x376, gt depth precomputed, not timed)",
                          bodies[-1] + summary, t_total)
    else:
        lines += ["Front-end speed benchmark missing (benchmarks/frontend_speed.py).", ""]

    body, dt = _run([PY, str(Path(__file__)), "--classical-only", "--frames", "40" if args.quick else "150"], env=env1)
    lines += _section("Classical OpenCV baseline on 1241x376 synthetic frames (same measure: tracking only)", body, dt)

    body, dt = _run([PY, "benchmarks/depth_speed.py", "--device", "all", "--repeats", "2" if args.quick else "5"],
                    env={"OMP_NUM_THREADS": "2"})
    lines += _section("DSN inference at 352x704 (CPU, 2 threads; CUDA when present)", body, dt)

    body, dt = _run([PY, "benchmarks/ba_speed.py", "--reps", "2" if args.quick else "5", "--skip-custom"], env=env1)
    lines += _section("Bundle adjustment per window (10 keyframes, ~1,000 points)", body, dt)
    kitti = SHARED / "kitti"
    if kitti.is_dir():
        body, dt = _run([PY, "benchmarks/ba_speed.py", "--reps", "2" if args.quick else "3", "--kitti", str(kitti),
                         "--clips", "07:none,07:dsn,06:stereo"], env=env1)
        lines += _section("Bundle adjustment per window of the real KITTI runs (every window of one run, BA on)",
                          body, dt)

    body, dt = _run([PY, "benchmarks/render_speed.py", "--frames", "5" if args.quick else "20"], env=env1)
    lines += _section("Synthetic rendering", body, dt)

    # Long run: memory over time and time per frame, first vs last 200 frames.
    long_out = out / "long"
    frames = ["--frames", "0:300"] if args.quick else []
    run_cmd = [PY, "-m", "dsnvo", "run", "--seq", args.long, "--depth", "gt", "--no-ba", "--out", str(long_out),
               "--quiet", "--name", "speed-long", *frames]
    # Render the preset first so the memory samples cover the VO alone.
    _run([PY, "-c", f"from dsnvo.data.synthetic import ensure_preset; ensure_preset({args.long!r})"], timeout=3600)
    mem = _peak_rss(run_cmd, env=env1)
    body = [mem["stdout"], f"peak RSS {mem['peak_mib']:.0f} MiB; RSS at 25/50/75/100 % of the run: "
            + ", ".join(f"{x:.0f}" for x in mem["quartiles_mib"]) + " MiB"]
    fcsv = long_out / args.long / "speed-long" / "frames.csv"
    if fcsv.exists():
        t = [float(r["t_frontend"]) for r in csv.DictReader(open(fcsv))]
        if len(t) >= 400:
            a, b = t[10:210], t[-200:]
            body.append(f"front-end ms/frame: frames 10-210 median {1000 * statistics.median(a):.1f}, "
                        f"last 200 median {1000 * statistics.median(b):.1f} (ratio {statistics.median(b) / statistics.median(a):.2f})")
    if mem["returncode"]:
        body.append(f"[exit {mem['returncode']}] {mem['stderr']}")
    lines += _section(f"Long synthetic run ({args.long}, gt depth, no BA): memory and flat time per frame",
                      "\n".join(body), mem["wall_s"])

    # DSN training memory at batch 8.
    from dsnvo.data.synthetic import ensure_preset

    root = ensure_preset("sim01")
    train_cmd = [PY, "-m", "dsnvo", "train", "--data", str(root), "--dataset", "synthetic", "--seqs", "sim01",
                 "--encoder", "model1", "--batch-size", "8", "--epochs", "1", "--max-steps", "3" if args.quick else "6",
                 "--height", "352", "--width", "704", "--out", str(out / "train_mem"), "--quiet"]
    mem = _peak_rss(train_cmd, env={"OMP_NUM_THREADS": "2"})
    lines += _section("DSN training memory (model1, batch 8, 352x704, CPU)",
                      f"peak RSS {mem['peak_mib']:.0f} MiB over {mem['wall_s']:.0f} s"
                      + (f"\n[exit {mem['returncode']}] {mem['stderr']}" if mem["returncode"] else ""), mem["wall_s"])
    _finish(lines, out, args.no_write)
    return 0


def _finish(lines: list[str], out: Path, no_write: bool) -> None:
    """Write ``speed.md`` under ``out``, print it, and (unless ``no_write``) rewrite BENCHMARKS.md's speed block."""
    from benchmarks._doc import write_block

    text = "\n".join(lines)
    (out / "speed.md").write_text(text)
    print(text)
    if not no_write:
        write_block("speed", "benchmarks/speed.py", text)


if __name__ == "__main__":
    sys.exit(main())
