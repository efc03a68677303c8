"""Stereo depth speed and accuracy on the real KITTI 06 clip: SGBM full / half resolution, StereoBM.

    OMP_NUM_THREADS=1 python benchmarks/stereo_speed.py [--data $DSNVO_SHARED_DATA/kitti] [--frames 51] [--reps 3]

Methods (all OpenCV, 1 thread, grey 1241x376 frames):

* ``sgbm`` : the ``stereo`` provider (StereoSGBM 3-way, 128 disparities, block 5);
* ``sgbm,scale=0.5`` : the same on images resized by 0.5 (64 disparities), the
  disparity resized back (bilinear) and doubled (``stereo,scale=0.5``);
* ``bm`` : StereoBM (128 disparities, block 15, texture / uniqueness filters);
* ``bm,scale=0.5`` : StereoBM at half resolution, disparity resized back.

Per method: median ms per frame (median over ``--reps`` passes over the
frames), valid fraction, and against full-resolution SGBM on pixels valid in
both: median |z - z_sgbm| / z_sgbm and the fraction within 5 %. The load
average is printed (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

#: the folder of real KITTI clips (``$DSNVO_SHARED_DATA``, as in benchmarks/_doc.py)
SHARED = Path(os.environ.get("DSNVO_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")

REPO = Path(__file__).resolve().parents[1]


def _bm(nd: int = 128, block: int = 15):
    bm = cv2.StereoBM_create(numDisparities=nd, blockSize=block)
    bm.setTextureThreshold(10)
    bm.setUniquenessRatio(15)
    bm.setSpeckleWindowSize(100)
    bm.setSpeckleRange(2)
    return bm


def _half(fn, left, right, scale=0.5):
    h, w = left.shape
    sw, sh = int(round(w * scale)), int(round(h * scale))
    l2, r2 = (cv2.resize(im, (sw, sh), interpolation=cv2.INTER_AREA) for im in (left, right))
    d = fn(l2, r2)
    up = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) * (w / sw)
    ok = cv2.resize((d > 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    up[~ok] = 0
    return up


def main() -> None:
    from dsnvo.data.kitti import KittiOdometry
    from dsnvo.depth.providers import StereoProvider

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(SHARED / "kitti"))
    ap.add_argument("--seq", default="06")
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    ds = KittiOdometry(a.data, a.seq, stereo=True)
    frames = [f for f in ds.iter_frames(0, min(a.frames, ds.num_frames)) if getattr(f, "right", None) is not None]
    cam = ds.camera
    fb = cam.fx * cam.baseline
    full = StereoProvider()
    half = StereoProvider(downscale=0.5)
    bm, bm_half = _bm(128), _bm(64, 9)

    def bm_disp(l, r, b=bm):
        return b.compute(l, r).astype(np.float32) / 16.0

    methods = {
        "sgbm": lambda l, r: full.disparity(l, r),
        "sgbm,scale=0.5": lambda l, r: half.disparity(l, r),
        "bm": bm_disp,
        "bm,scale=0.5": lambda l, r: _half(lambda x, y: bm_disp(x, y, bm_half), l, r),
    }
    ref = [full.disparity(f.image, f.right) for f in frames]
    print(f"KITTI {a.seq}, {len(frames)} frames {frames[0].image.shape[1]}x{frames[0].image.shape[0]}, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, OpenCV {cv2.__version__}, 1 thread")
    print(f"{'method':<16} {'ms/frame':>9} {'valid':>6} {'med rel err':>12} {'within 5%':>10}")
    times = {k: [] for k in methods}
    outs = {}
    for rep in range(a.reps):  # methods interleaved per pass, so load changes hit all of them
        for name, fn in methods.items():
            t = time.perf_counter()
            res = [fn(f.image, f.right) for f in frames]
            times[name].append((time.perf_counter() - t) / len(frames))
            outs[name] = res
    for name in methods:
        rel, within, valid = [], [], []
        for d, r in zip(outs[name], ref):
            ok = (d >= 1.0) & (r >= 1.0)
            valid.append(float((d >= 1.0).mean()))
            z, zr = fb / d[ok], fb / r[ok]
            e = np.abs(z - zr) / zr
            rel.append(float(np.median(e)))
            within.append(float((e < 0.05).mean()))
        print(f"{name:<16} {1e3 * statistics.median(times[name]):9.1f} {np.mean(valid):6.2f} {np.median(rel):12.4f} "
              f"{np.mean(within):10.3f}")


if __name__ == "__main__":
    main()
