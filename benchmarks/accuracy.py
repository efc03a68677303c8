"""Accuracy benchmark: paper-style ATE tables over real KITTI clips and synthetic presets.

    python benchmarks/accuracy.py [--out runs/bench] [--runs-real 5] [--runs-synth 1] [--jobs 2]
        [--kitti $DSNVO_SHARED_DATA/kitti] [--synth sim00,sim01,sim02,sim03,sim04] [--quick]

Runs ``dsnvo.pipeline.compare`` (median of seeded runs per cell) for
- the real KITTI clips (06 stereo, 07 mono) with depth sources dsn, stereo
  (06 only), none, and the OpenCV classical baseline;
- synthetic presets (straight, S-curve, 90-degree turns, the >= 1 km loop, and
  photometric faults) with dsn, gt, none, and the classical baseline;
each with the back end on and off. Writes, under ``--out``/``accuracy-<commit>`` (a
finished cell is reused only by a run of the same commit), the compare
folders (tables, overlay plots, scale bars) and ``accuracy.md``, prints them,
and writes them into the ``accuracy`` block of BENCHMARKS.md with the commit
(not with ``--quick`` or ``--no-write``).

Runs of the deterministic providers (dsn, gt, stereo) with different seeds are
identical by design (dsnvo has no random draws; only OpenCV's RANSAC in the
two-view initialisation and the classical baseline uses the seed), so the
synthetic sequences default to one run per cell; the real clips take 5.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks._doc import SHARED, commit, measured_at, write_block  # noqa: E402
from dsnvo.eval import tables  # noqa: E402
from dsnvo.pipeline import PipelineOptions, compare  # noqa: E402


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _group(title: str, cfg: PipelineOptions, seqs, depths, runs, out: Path, jobs: int, frames=None,
           ba_modes=(False, True)) -> list[str]:
    t0 = time.perf_counter()
    res = compare(cfg, seqs=seqs, depths=depths, out=str(out), ba_modes=list(ba_modes), runs=runs, frames=frames,
                  jobs=jobs)
    dt = time.perf_counter() - t0
    md = [f"### {title}", "",
          f"ATE RMSE in metres after Sim(3) alignment, median of {runs} run(s) per cell, '-' = failed "
          f"(tracked < 95% of the frames). {len(res.cells)} cells, {res.reused} reused, {dt:.0f} s.", "",
          res.tables["ate"], "", "Sim(3) scale factor (1.0 = metric):", "", res.tables["scale"], ""]
    trel = res.t_rel
    if any(v is not None for row in trel.values() for v in row.values()):
        md += ["KITTI t_rel (%), segment lengths that fit the sequence (see metrics.json notes):", "",
               tables.to_markdown(trel, best="min", fmt="{:.2f}"), ""]
    tracked = {}
    for r in res.cells:
        if r.tracked is not None:
            tracked.setdefault(r.cell.seq, {}).setdefault(r.cell.method, []).append(r.tracked)
    if tracked:
        import numpy as np

        rows = {s: {m: float(np.median(v)) * 100 for m, v in row.items()} for s, row in tracked.items()}
        md += ["Tracked fraction (%):", "", tables.to_markdown(rows, best=None, fmt="{:.1f}"), ""]
    rel = os.path.relpath(out, REPO)
    md += [f"Plots: `{rel}/trajectories_<seq>.png`, `{rel}/scale_drift.png`.", ""]
    return md


def _robustness_root(out: Path) -> tuple[Path, list[str]]:
    """sim04 (photometric faults), its fault-free twin, and sim04 with 5 frames dropped in a row."""
    import shutil
    from dataclasses import replace

    from dsnvo.data import synthetic

    root = out / "robust_data"
    faulty = synthetic.PRESETS["sim04"]
    clean_seq = synthetic.synthesize_sequence(replace(faulty, photometric=None), root) \
        if not (root / "sequences" / "synth_scurve_4" / ".complete").exists() else root / "sequences" / "synth_scurve_4"
    src = Path(synthetic.ensure_preset("sim04"))
    names = [clean_seq.name, "sim04", "sim04_drop5"]
    for name in names[1:]:
        dst = root / "sequences" / name
        if not dst.exists():
            shutil.copytree(src / "sequences" / "sim04", dst)
            shutil.copy(src / "poses" / "sim04.txt", root / "poses" / f"{name}.txt")
            if name.endswith("drop5"):
                for i in range(130, 135):
                    (dst / "image_0" / f"{i:06d}.png").unlink()
    return root, names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "runs" / "bench"))
    ap.add_argument("--kitti", default=str(SHARED / "kitti"))
    ap.add_argument("--synth", default="sim00,sim01,sim02,sim03,sim04")
    ap.add_argument("--runs-real", type=int, default=5)
    ap.add_argument("--runs-synth", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="first 60 frames of each synthetic preset, 1 run (smoke test)")
    ap.add_argument("--no-write", action="store_true", help="do not rewrite BENCHMARKS.md's accuracy block")
    args = ap.parse_args(argv)

    # one folder per commit: an interrupted run of this commit resumes its finished cells
    # (dsnvo compare's reuse), but cells measured by other code are never reused
    out = Path(args.out) / f"accuracy-{commit()}"
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"{measured_at(commit(), _cpu_model())}, "
             f"`python benchmarks/accuracy.py {' '.join(argv if argv is not None else sys.argv[1:])}`.", ""]
    t0 = time.perf_counter()
    kitti = Path(args.kitti)
    if (kitti / "sequences").is_dir():
        cfg = PipelineOptions()
        cfg.data.root = str(kitti)
        cfg.run.progress = False
        seqs = sorted(p.name for p in (kitti / "sequences").iterdir() if p.is_dir())
        stereo = [s for s in seqs if (kitti / "sequences" / s / "image_1").is_dir()]
        mono = [s for s in seqs if s not in stereo]
        runs = 1 if args.quick else args.runs_real
        if stereo:
            lines += _group(f"Real KITTI, stereo clips ({', '.join(stereo)})", cfg, stereo,
                            ["dsn", "stereo", "none", "classical"], runs, out / "real_stereo", args.jobs)
        if mono:
            lines += _group(f"Real KITTI, mono clips ({', '.join(mono)})", cfg, mono, ["dsn", "none", "classical"],
                            runs, out / "real_mono", args.jobs)
    else:
        lines += [f"Real KITTI clips not found at {kitti}: skipped.", ""]
    cfg = PipelineOptions()
    cfg.run.progress = False
    synth = [s.strip() for s in args.synth.split(",") if s.strip()]
    lines += _group(f"Synthetic presets ({', '.join(synth)})", cfg, synth, ["dsn", "gt", "none", "classical"],
                    1 if args.quick else args.runs_synth, out / "synthetic", args.jobs,
                    frames="0:60" if args.quick else None)
    if not args.quick:
        # Depth-prior ablation: BA with and without the network's depth as factors (scale drift).
        cfg = PipelineOptions()
        cfg.run.progress = False
        cfg.backend.depth_priors = False
        lines += ["#### Depth-prior ablation: the same BA without depth-prior factors", ""]
        lines += _group("Synthetic presets, BA without depth priors", cfg, synth, ["dsn", "gt"],
                        args.runs_synth, out / "synthetic_nopriors", args.jobs, ba_modes=(True,))
        # Robustness: photometric faults and dropped frames against the clean twin.
        root, names = _robustness_root(out)
        cfg = PipelineOptions()
        cfg.data.root = str(root)
        cfg.run.progress = False
        lines += _group(f"Robustness: {names[0]} = sim04 without faults, sim04 = exposure jumps +-2 stops, "
                        "gain steps, black frames 100/101/210, noise, vignetting; sim04_drop5 = sim04 with frames "
                        "130-134 missing", cfg, names, ["dsn", "gt", "none"], args.runs_synth, out / "robustness",
                        args.jobs, ba_modes=(True,))
    lines += [f"Total accuracy benchmark time: {time.perf_counter() - t0:.0f} s.", ""]
    text = "\n".join(lines)
    (out / "accuracy.md").write_text(text)
    print(text)
    if not (args.quick or args.no_write):
        write_block("accuracy", "benchmarks/accuracy.py", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
