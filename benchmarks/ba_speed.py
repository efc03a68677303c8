"""Milliseconds per window bundle adjustment (dsnvo.backend.optimize).

Window: 10 keyframes, ~1,000 points on the synthetic KITTI-like scene of
``dsnvo.backend.synthetic`` (0.7 px noise). Two visibility models:

* ``full``: every keyframe that sees a point observes it (~8.5 obs/point,
  the worst case for a forward-moving car);
* ``track4``: each point is tracked over at most 4 consecutive keyframes
  either side of its spawn keyframe (SVO-like, ~4-5 obs/point).

Two starts: ``cold`` (poses 0.3 m / 2 deg, points 0.5 m off, the test
perturbation) and ``warm`` (0.02 m / 0.2 deg, points 0.05 m: a sliding window
that was optimised at the previous keyframe, the per-keyframe case in a run).
``default`` is ``BAOptions()`` (the ``schur`` solver, generic factors + range depth
priors, every point, relative tolerance 1e-3, second LM pass only above 1 % outliers);
``lm`` the same on GTSAM's ``LevenbergMarquardtOptimizer``; ``[before]`` rows run GTSAM's LM
with its plain settings (1e-4, second LM pass after any outlier), in the same run; the last lines give the
median over all visibility / start cells of each variant. Without ``solver=`` a
variant runs on the default solver (``smart`` variants on GTSAM: the Schur solver
takes generic factors only).
Reported: median and min wall time of ``optimize`` (problem build + LM + outlier
pass) over ``--reps`` runs, LM iterations, mean pose error after BA.

``--clips 07:none,07:dsn,06:stereo`` (with ``--kitti``, default ``$DSNVO_SHARED_DATA/kitti``)
times the windows of real runs instead of the synthetic one: each clip is run once (BA on,
seed 0) while every local window BA problem is recorded, then every recorded window is
optimised again ``--reps`` times per variant; reported per clip and variant: windows, median
free points and observations, median / 90th percentile ms (the real 06/07 windows are
smaller than the synthetic worst case above).

``--isam2`` adds the incremental comparison quoted in ``dsnvo.backend.ba``: an
``ISAM2`` holding the optimised 9-keyframe window is updated with the 10th
keyframe (its factors and new points, then one extra ``update()``), against
one batch ``optimize`` of the 10-keyframe window from the same warm start.

    python benchmarks/ba_speed.py [--reps 5] [--points 1000] [--skip-custom] [--isam2] [--noise-seeds N]
    python benchmarks/ba_speed.py --clips 07:none,07:dsn,06:stereo [--kitti DIR] [--variants ...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from dsnvo.backend import BAOptions, optimize  # noqa: E402
from dsnvo.backend.ba import L, X, build_graph  # noqa: E402
from dsnvo.backend.synthetic import make_scene, perturb  # noqa: E402

#: the folder of real KITTI clips (``$DSNVO_SHARED_DATA``, as in benchmarks/_doc.py)
SHARED = Path(os.environ.get("DSNVO_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")

#: GTSAM's plain settings (GTSAM's LM, every point, relative tol 1e-4, second pass after any outlier)
BEFORE = dict(max_points=None, relative_error_tol=1e-4, reoptimize_min_fraction=0.0, solver="lm")

VARIANTS = {
    "default": BAOptions(),
    "default[before]": BAOptions(**BEFORE),
    "lm": BAOptions(solver="lm"),
    "default(max_points=300)": BAOptions(max_points=300),
    "default(max_points=500)": BAOptions(max_points=500),
    "generic": BAOptions(use_depth_priors=False),
    "generic+prior(range)": BAOptions(use_depth_priors=True, depth_prior_factor="range"),
    "generic+prior(custom)": BAOptions(use_depth_priors=True, depth_prior_factor="custom"),
    "smart": BAOptions(use_depth_priors=False, factor="smart"),
    "smart+prior(range)": BAOptions(use_depth_priors=True, factor="smart"),
    "generic[before]": BAOptions(use_depth_priors=False, **BEFORE),
    "smart[before]": BAOptions(use_depth_priors=False, factor="smart", **BEFORE),
}

STARTS = {"cold": dict(pose_m=0.3, pose_deg=2.0, point_m=0.5), "warm": dict(pose_m=0.02, pose_deg=0.2, point_m=0.05)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--keyframes", type=int, default=10)
    ap.add_argument("--skip-custom", action="store_true", help="skip the slow Python CustomFactor variant")
    ap.add_argument("--isam2", action="store_true", help="also time the incremental (ISAM2) alternative")
    ap.add_argument("--variants", default="", help="comma-separated subset of the variants")
    ap.add_argument("--noise-seeds", type=int, default=1,
                    help="also report the mean pose error over this many scenes (measurement noise and "
                         "perturbation seeds 0..N-1): one noise draw cannot rank variants within ~2x")
    ap.add_argument("--clips", default="", help="SEQ:DEPTH,...: time the recorded windows of real runs instead")
    ap.add_argument("--kitti", default=str(SHARED / "kitti"),
                    help="KITTI odometry root of --clips")
    args = ap.parse_args()
    if args.clips:
        clip_windows(args)
        return
    print(f"load average {os.getloadavg()[0]:.2f}, cpus {os.cpu_count()}")
    print(
        f"{'visibility':10s} {'start':5s} {'variant':22s} {'obs':>6s} {'build ms':>9s} {'median ms':>10s} "
        f"{'min ms':>8s} {'iters':>6s} {'pose err m':>10s}"
    )
    all_times: dict[str, list[float]] = {}
    for vis, max_track in (("full", None), ("track4", 4)):
        scene = make_scene(seed=0, n_keyframes=args.keyframes, n_points=args.points, max_track=max_track)
        keep = np.arange(args.keyframes) < 2
        for start_name, pert in STARTS.items():
            start = perturb(scene, seed=1, keep=keep, **pert)
            for name, opts in VARIANTS.items():
                if args.skip_custom and "custom" in name:
                    continue
                if args.variants and name not in args.variants.split(","):
                    continue
                reps = 1 if "custom" in name else args.reps
                times, builds = [], []
                for _ in range(reps):
                    t = time.perf_counter()
                    build_graph(start, opts)
                    builds.append(time.perf_counter() - t)
                    res = optimize(start, opts)
                    times.append(res.time_s)
                all_times.setdefault(name, []).extend(times)
                err = np.linalg.norm(res.kf_poses[:, :3, 3] - scene.poses_gt[:, :3, 3], axis=1).mean()
                print(
                    f"{vis:10s} {start_name:5s} {name:22s} {start.num_observations:6d} {1e3 * np.median(builds):9.1f} "
                    f"{1e3 * np.median(times):10.1f} {1e3 * np.min(times):8.1f} {res.iterations:6d} {err:10.4f}",
                    flush=True,
                )
    for name, ts in all_times.items():
        print(f"median over all cells: {name:22s} {1e3 * np.median(ts):7.1f} ms ({len(ts)} runs)")
    if args.noise_seeds > 1:
        noise_seed_errors(args)
    if args.isam2:
        isam2_comparison(args.points)


def noise_seed_errors(args) -> None:
    """Mean pose error (m) per visibility / start / variant over ``--noise-seeds`` scenes."""
    print(f"mean pose error over {args.noise_seeds} scenes (seeds 0..{args.noise_seeds - 1}), m:")
    for vis, max_track in (("full", None), ("track4", 4)):
        for start_name, pert in STARTS.items():
            errs: dict[str, list[float]] = {}
            for s in range(args.noise_seeds):
                scene = make_scene(seed=s, n_keyframes=args.keyframes, n_points=args.points, max_track=max_track)
                start = perturb(scene, seed=s + 1, keep=np.arange(args.keyframes) < 2, **pert)
                for name, opts in VARIANTS.items():
                    if ("custom" in name and args.skip_custom) or (args.variants and name not in args.variants.split(",")):
                        continue
                    res = optimize(start, opts)
                    errs.setdefault(name, []).append(
                        float(np.linalg.norm(res.kf_poses[:, :3, 3] - scene.poses_gt[:, :3, 3], axis=1).mean()))
            print(f"  {vis:8s} {start_name:5s} " + "  ".join(f"{n} {np.mean(e):.4f}" for n, e in errs.items()))


def record_windows(kitti: Path, seq: str, depth: str) -> list:
    """The local-window BA problems of one BA-on run (seed 0; ``real_clips.run_cell``, the runs of
    the real_clips benchmark), in the order they were solved."""
    import dsnvo.backend.ba as ba_mod

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.real_clips import run_cell

    problems, orig = [], ba_mod.optimize

    def recording(problem, options=None):
        problems.append(problem)
        return orig(problem, options)

    with tempfile.TemporaryDirectory() as out:
        ba_mod.optimize = recording
        try:
            run_cell(Path(kitti), seq, depth, 0, Path(out))
        finally:
            ba_mod.optimize = orig
    return problems


def clip_windows(args) -> None:
    """Per clip and variant: the recorded real windows re-optimised ``--reps`` times (median ms)."""
    if not Path(args.kitti).is_dir():
        raise SystemExit(f"ba_speed: --kitti {args.kitti}: no such directory (a KITTI odometry root)")
    print(f"load average {os.getloadavg()[0]:.2f}, cpus {os.cpu_count()}")
    print(f"{'clip / depth':16s} {'variant':24s} {'windows':>7s} {'free pts':>8s} {'obs':>6s} "
          f"{'median ms':>9s} {'p90 ms':>7s} {'iters':>5s}")
    names = args.variants.split(",") if args.variants else ["default", "lm"]
    for spec in args.clips.split(","):
        seq, depth = spec.split(":", 1)
        problems = record_windows(Path(args.kitti), seq, depth)
        free = [int((~p.point_fixed.astype(bool)).sum()) for p in problems]
        obs = [p.num_observations for p in problems]
        for name in names:
            per_window, iters = [], []
            for p in problems:
                ts = []
                for _ in range(args.reps):
                    res = optimize(p, VARIANTS[name])
                    ts.append(res.time_s)
                per_window.append(statistics.median(ts))
                iters.append(res.iterations)
            print(f"{seq + ' ' + depth:16s} {name:24s} {len(problems):7d} {statistics.median(free):8.0f} "
                  f"{statistics.median(obs):6.0f} {1e3 * statistics.median(per_window):9.1f} "
                  f"{1e3 * float(np.percentile(per_window, 90)):7.1f} {statistics.median(iters):5.0f}", flush=True)


def isam2_comparison(n_points: int) -> None:
    """Time of adding the newest keyframe to ISAM2 vs one batch window optimisation."""
    import gtsam

    scene = make_scene(seed=0, n_keyframes=10, n_points=n_points)
    start = perturb(scene, seed=1, keep=np.arange(10) < 2, pose_m=0.02, pose_deg=0.2, point_m=0.05)
    opts = BAOptions(use_depth_priors=False, reoptimize_iterations=0, max_points=None)
    batch = optimize(start, opts)
    graph, values, _ = build_graph(start, opts)
    n_before = np.bincount(start.obs_point[start.obs_kf < 9], minlength=start.num_points)
    new_keys = {X(9)} | {L(j) for j in np.flatnonzero(n_before < 2)}
    old_g, new_g = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is not None:
            (new_g if any(k in new_keys for k in f.keys()) else old_g).add(f)
    old_v, new_v = gtsam.Values(), gtsam.Values()
    for k in values.keys():
        v = values.atPose3(k) if k >= X(0) else values.atPoint3(k)
        (new_v if k in new_keys else old_v).insert(k, v)
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    isam.update(old_g, old_v)
    for _ in range(3):
        isam.update()
    t = time.perf_counter()
    isam.update(new_g, new_v)
    isam.update()
    t_isam = time.perf_counter() - t
    est = isam.calculateEstimate()
    e_isam = np.mean([np.linalg.norm(est.atPose3(X(k)).translation() - scene.poses_gt[k, :3, 3]) for k in range(2, 10)])
    e_batch = np.linalg.norm(batch.kf_poses[2:, :3, 3] - scene.poses_gt[2:, :3, 3], axis=1).mean()
    print(
        f"iSAM2 add-keyframe update: {1e3 * t_isam:.0f} ms, pose err {e_isam:.4f} m; "
        f"batch window optimize: {1e3 * batch.time_s:.0f} ms, pose err {e_batch:.4f} m"
    )


if __name__ == "__main__":
    main()
