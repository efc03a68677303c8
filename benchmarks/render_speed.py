"""Synthetic renderer speed: frames/s at 1241x376 (goal >= 5) and at the preset size.

    python benchmarks/render_speed.py [--preset sim00] [--frames 20] [--sizes 1241x376,640x192]

Prints world-build time, mono frames/s (one ``StreetWorld.render``: ray cast +
shading of the left image with depth) and stereo frames/s (left + right + depth,
as ``render_frames`` produces them). The first render (numba compilation or
cache load) is excluded. Not run by the test suite.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from dsnvo.data.synthetic import PRESETS, StreetWorld, camera_path, synth_camera  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="sim00")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--sizes", default="1241x376,640x192")
    args = ap.parse_args()
    cfg = PRESETS[args.preset]
    poses = camera_path(cfg)
    t0 = time.perf_counter()
    world = StreetWorld(cfg, poses)
    print(f"{args.preset}: {cfg.path}, {len(poses)} poses, world {len(world.triangles)} triangles, "
          f"built in {time.perf_counter() - t0:.2f} s")
    step = max(1, len(poses) // args.frames)
    idx = list(range(0, len(poses), step))[: args.frames]
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.lower().split("x"))
        cam = synth_camera(cfg).resized(w, h) if (w, h) != (cfg.width, cfg.height) else synth_camera(cfg)
        world.render(poses[0], cam)  # warm-up (numba / ray cache)
        t0 = time.perf_counter()
        for i in idx:
            world.render(poses[i], cam)
        mono = len(idx) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for i in idx:
            world.render_stereo(poses[i], cam)
        stereo = len(idx) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for i in idx:
            world._cast(poses[i], cam)
        cast_ms = 1000 * (time.perf_counter() - t0) / len(idx)
        print(f"{w}x{h}: mono {mono:.2f} frames/s, stereo {stereo:.2f} frames/s ({len(idx)} frames, "
              f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}); Embree ray cast {cast_ms:.0f} ms, "
              f"shading {1000 / mono - cast_ms:.0f} ms per image")


if __name__ == "__main__":
    main()
