"""Does GTSAM's LM ``optimize()`` release the GIL? (the question behind running BA in a thread or a process)

    OMP_NUM_THREADS=1 python benchmarks/ba_gil.py [--reps 3]

The main thread does front-end-like Python + small-numpy work (a fixed number
of loop iterations) while a worker thread runs ``dsnvo.backend.optimize`` on
the benchmark window (10 keyframes, 1,000 points, every point, 1e-4, so one
call takes a while). Reported, median of ``--reps``:

* ``main alone`` / ``BA alone``: wall seconds of each by itself;
* ``both in threads``: wall seconds until both finished, and the main thread's
  own wall time while the BA ran.

If the GIL were held during ``optimize`` the main thread would stall for the
whole C++ solve: ``both`` ~ ``main + BA``. If it is released, ``both`` ~
``max(main, BA)`` on two free cores (between the two on a loaded machine: the
load average is printed).
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from dsnvo.backend import BAOptions, optimize  # noqa: E402
from dsnvo.backend.synthetic import make_scene, perturb  # noqa: E402


def main_work(n: int) -> float:
    rng = np.random.default_rng(0)
    a = rng.random((64, 3))
    acc = 0.0
    for i in range(n):
        b = a @ a.T
        acc += float(b[i % 64, 0]) + sum(range(50))
    return acc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--work", type=int, default=20000)
    args = ap.parse_args()
    scene = make_scene(seed=0, n_keyframes=10, n_points=1000)
    start = perturb(scene, seed=1, keep=np.arange(10) < 2, pose_m=0.3, pose_deg=2.0, point_m=0.5)
    opts = BAOptions(max_points=None, relative_error_tol=1e-4, reoptimize_min_fraction=0.0)
    optimize(start, opts)
    main_work(100)
    alone_main, alone_ba, both, main_in_both = [], [], [], []
    for _ in range(args.reps):
        t = time.perf_counter()
        main_work(args.work)
        alone_main.append(time.perf_counter() - t)
        t = time.perf_counter()
        r = optimize(start, opts)
        alone_ba.append(time.perf_counter() - t)
        th = threading.Thread(target=optimize, args=(start, opts))
        t = time.perf_counter()
        th.start()
        main_work(args.work)
        main_in_both.append(time.perf_counter() - t)
        th.join()
        both.append(time.perf_counter() - t)
    m = statistics.median
    print(f"load average {os.getloadavg()[0]:.2f}, cpus {os.cpu_count()}, BA iterations {r.iterations}")
    print(f"main alone          {m(alone_main):7.3f} s")
    print(f"BA alone            {m(alone_ba):7.3f} s")
    print(f"both in threads     {m(both):7.3f} s (main thread finished after {m(main_in_both):.3f} s)")
    print(f"sum / max of alone  {m(alone_main) + m(alone_ba):7.3f} / {max(m(alone_main), m(alone_ba)):.3f} s")
    held = m(both) > 0.9 * (m(alone_main) + m(alone_ba))
    print("verdict: GIL " + ("HELD during optimize (use a process)" if held else "released during optimize (a thread works)"))


if __name__ == "__main__":
    main()
