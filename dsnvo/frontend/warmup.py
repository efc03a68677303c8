"""Load the front end's numba kernels before the first real frame.

The kernels (:mod:`.kernels`) are compiled once and cached on disk, but each
process still loads every one of them at its first call: on KITTI 07 that put
0.14 s into frame 0 and 0.38 s into the first keyframe (1.1 s over the first
frames of a 160-frame run, 20 % of its front-end time), a stall a live system
cannot afford. :func:`warm_up` runs a throwaway front end on a few frames of a
synthetic texture sliding past the camera, which calls every kernel on arrays of
the real types; nothing it creates survives (maps and ids belong to the
instance), so the run after it is unchanged.
"""

from __future__ import annotations

import time

import numpy as np

_DONE = False


def warm_up() -> float:
    """Run the kernels once in this process; the seconds it took (0 when already done)."""
    global _DONE
    if _DONE:
        return 0.0
    _DONE = True
    import cv2

    from dsnvo.core.camera import PinholeCamera
    from dsnvo.core.types import DepthMap, Frame

    from .options import FrontendOptions
    from .vo import SemiDirectVO

    t = time.perf_counter()
    w, h = 320, 96
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h + 40, w + 80)).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    cam = PinholeCamera(300.0, 300.0, w / 2, h / 2, w, h)
    # corners of the right half have no depth: they start seeds (epipolar search)
    vo = SemiDirectVO(cam, FrontendOptions(grid_size=16, first_map="depth", seeds_without_depth=True))
    d = np.full((h, w), 8.0, np.float32)
    d[:, w // 2 :] = 0.0
    depth = DepthMap(d)
    try:
        for i in range(8):  # the camera moves right: the texture slides left by 2 px per frame
            vo.process(Frame(i, 0.1 * i, np.ascontiguousarray(tex[20 : 20 + h, 40 + 2 * i : 40 + 2 * i + w])), depth)
    except Exception:  # best effort: a failure here only means the kernels load later
        pass
    return time.perf_counter() - t
