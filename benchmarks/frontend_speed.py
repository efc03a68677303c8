"""Front-end speed: frames/s of tracking + mapping on 1241x376 synthetic frames, per-stage times,
and whether the time per frame grows over a long loop.

Frames and ground-truth depth are rendered first (not timed); only
``SemiDirectVO.process`` is timed, in one process.

    python benchmarks/frontend_speed.py --frames 300              # fps and stages (gt depth)
    python benchmarks/frontend_speed.py --frames 1150 --path loop # + first vs last 200 frames
    python benchmarks/frontend_speed.py --depth none              # monocular
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import defaultdict

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--path", default="straight", choices=["straight", "scurve", "turns", "loop"])
    ap.add_argument("--depth", default="gt", choices=["gt", "none"])
    ap.add_argument("--width", type=int, default=1241)
    ap.add_argument("--height", type=int, default=376)
    ap.add_argument("--window", type=int, default=200, help="frames compared at the start and end of the run")
    ap.add_argument("--cache", default=None, help="npz file to keep the renders in between runs")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from dsnvo.core.camera import PinholeCamera
    from dsnvo.core.types import DepthMap, Frame
    from dsnvo.frontend.options import FrontendOptions
    from dsnvo.frontend.vo import SemiDirectVO

    t0 = time.perf_counter()
    if args.cache and os.path.exists(args.cache):
        z = np.load(args.cache)
        imgs, deps, poses, K = z["imgs"], z["deps"], z["poses"], z["K"]
        cam = PinholeCamera(*K[:4], int(K[4]), int(K[5]))
    else:
        from dsnvo.data.synthetic import StreetWorld, SynthOptions, camera_path, synth_camera

        cfg = SynthOptions(path=args.path, n_frames=args.frames, width=args.width, height=args.height, seed=3)
        T = camera_path(cfg)
        world = StreetWorld(cfg, T)
        cam = synth_camera(cfg)
        imgs, deps = [], []
        for p in T:
            g, d = world.render(p, cam)
            imgs.append(g)
            deps.append(d)
        imgs, deps, poses = np.array(imgs), np.array(deps), np.stack([p.matrix() for p in T])
        if args.cache:
            np.savez(args.cache, imgs=imgs, deps=deps, poses=poses,
                     K=[cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height])
    t_render = time.perf_counter() - t0
    n = min(args.frames, len(imgs))

    vo = SemiDirectVO(cam, FrontendOptions())
    # warm-up of the numba kernels (compiled or loaded from cache) on a throw-away instance
    warm = SemiDirectVO(cam, FrontendOptions())
    for i in range(min(10, n)):
        warm.process(Frame(i, 0.1 * i, imgs[i]), DepthMap(deps[i]) if args.depth == "gt" else None)

    est = np.zeros((n, 4, 4))
    per_frame = np.zeros(n)
    stages: dict[str, float] = defaultdict(float)
    status = defaultdict(int)
    n_kf = 0
    for i in range(n):
        depth = DepthMap(deps[i]) if args.depth == "gt" else None
        t = time.perf_counter()
        r = vo.process(Frame(i, 0.1 * i, imgs[i]), depth)
        per_frame[i] = time.perf_counter() - t
        est[i] = r.T_w_c
        for k, v in r.timings.items():
            stages[k] += v
        status[r.status.name] += 1
        n_kf += int(r.is_keyframe)
    w = min(args.window, n // 2)
    from dsnvo.core.types import Trajectory
    from dsnvo.eval.metrics import ate

    ts = np.arange(n) * 0.1
    gt_traj, est_traj = Trajectory(ts, poses[:n]), Trajectory(ts, est)
    align = "se3" if args.depth == "gt" else "sim3"
    err = ate(gt_traj, est_traj, align=align)
    length = gt_traj.path_length()
    out = {
        "frames": n,
        "size": [int(cam.width), int(cam.height)],
        "depth": args.depth,
        "render_s": round(t_render, 1),
        "fps": n / per_frame.sum(),
        "ms_per_frame_mean": 1000 * per_frame.mean(),
        "ms_per_frame_median": 1000 * float(np.median(per_frame)),
        "ms_per_frame_p95": 1000 * float(np.percentile(per_frame, 95)),
        "stages_ms_per_frame": {k: 1000 * v / n for k, v in sorted(stages.items(), key=lambda kv: -kv[1])},
        "first_window_ms": 1000 * float(per_frame[:w].mean()),
        "last_window_ms": 1000 * float(per_frame[-w:].mean()),
        f"ate_{align}_m": err["rmse"],
        "ate_percent_of_path": 100 * err["rmse"] / length,
        "path_m": length,
        "keyframes": n_kf,
        "active_keyframes": len(vo.map.keyframes),
        "active_points": len(vo.map.points),
        "status": dict(status),
    }
    print(json.dumps(out, indent=2, default=float))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
