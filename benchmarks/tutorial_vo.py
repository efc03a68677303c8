"""A tutorial-style monocular VO (ORB + essential matrix + recoverPose, OpenCV), the speed yardstick of dsnvo.

    OMP_NUM_THREADS=1 python benchmarks/tutorial_vo.py [--data $DSNVO_SHARED_DATA/kitti] [--seq 07] [--frames 160] [--reps 3]

What the public tutorials do, written here from the OpenCV API: per frame, read
the grey image, detect and describe ORB features (``cv2.ORB_create(2000)``),
match them to the previous frame's with a brute-force Hamming matcher (cross
check), estimate the essential matrix with RANSAC (``cv2.findEssentialMat``,
prob 0.999, 1 px), recover the relative pose (``cv2.recoverPose``) and chain it
with unit scale. No map, no keyframes, no BA, no depth. Timed: everything from
reading the image to the composed pose, like dsnvo's ``fps.total`` (read +
depth + front end + BA). Prints frames/s per repetition and the median.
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


def _intrinsics(seq_dir: Path) -> np.ndarray:
    for line in (seq_dir / "calib.txt").read_text().splitlines():
        if line.startswith("P0:"):
            return np.array(line.split()[1:], float).reshape(3, 4)[:, :3]
    raise ValueError(f"{seq_dir}/calib.txt has no P0")


def run(seq_dir: Path, n_frames: int, seed: int = 0) -> tuple[float, list[np.ndarray]]:
    """(frames/s, camera-to-world poses) over the first ``n_frames`` frames."""
    cv2.setRNGSeed(seed)
    K = _intrinsics(seq_dir)
    files = sorted((seq_dir / "image_0").glob("*.png"))[:n_frames]
    orb = cv2.ORB_create(nfeatures=2000)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    T = np.eye(4)
    poses, prev = [], None
    t0 = time.perf_counter()
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        kp, des = orb.detectAndCompute(img, None)
        if prev is not None and des is not None and prev[1] is not None:
            m = matcher.match(prev[1], des)
            if len(m) >= 8:
                p0 = np.float32([prev[0][x.queryIdx].pt for x in m])
                p1 = np.float32([kp[x.trainIdx].pt for x in m])
                E, mask = cv2.findEssentialMat(p1, p0, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
                if E is not None and E.shape == (3, 3):
                    _, R, t, _ = cv2.recoverPose(E, p1, p0, K, mask=mask)
                    # recoverPose gives the motion from the previous camera to the current one
                    D = np.eye(4)
                    D[:3, :3], D[:3, 3] = R.T, (-R.T @ t).ravel()
                    T = T @ D
        prev = (kp, des)
        poses.append(T.copy())
    dt = time.perf_counter() - t0
    return len(files) / dt, poses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(SHARED / "kitti"))
    ap.add_argument("--seq", default="07")
    ap.add_argument("--frames", type=int, default=160)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    seq_dir = Path(a.data) / "sequences" / a.seq
    fps = [run(seq_dir, a.frames, rep)[0] for rep in range(a.reps)]
    print(f"tutorial ORB+E VO, KITTI {a.seq}, {a.frames} frames: " + ", ".join(f"{x:.1f}" for x in fps)
          + f" frames/s; median {statistics.median(fps):.1f} (load average {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
