"""Relocalisation against recent keyframes (SVO ``FrameHandlerMono::relocalizeFrame``).

After a failed frame the current image is aligned against each of the most
recent active keyframes, from the constant-velocity prior and from the last
output pose (zero motion), and accepted once map reprojection and pose
optimisation give ``quality_min_good`` inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .map import Map
from .tracking import Tracker


@dataclass
class RelocOptions:
    """Relocalisation and how long a map is kept after failed frames.

    reloc_n_keyframes : relocalisation tries this many recent keyframes.
    reloc_max_frames : the map is kept (the frames are LOST, the pose coasts at
        constant velocity) for at most this many consecutive failed frames
        when the frame is unusable (too few corners) or there is no depth;
        then a new map is started.
    """

    reloc_n_keyframes: int = 3
    reloc_max_frames: int = 3

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Nothing to check: every value is usable (kept for the common option interface)."""


def relocalise(tracker: Tracker, map_: Map, pyr, T_pred: np.ndarray, T_w_last: np.ndarray | None):
    """Try the recent keyframes, newest first, with the constant-velocity prior (and zero motion).

    Parameters
    ----------
    tracker : the :class:`Tracker` (its options give ``reloc_n_keyframes`` and ``quality_min_good``).
    map_ : the current map.
    pyr : pyramid of the current image.
    T_pred : (4, 4) constant-velocity prediction of the pose.
    T_w_last : (4, 4) last output pose, or None.

    Returns
    -------
    ``(T_w_c, matches, pose result)`` of the first keyframe that relocalises, else ``(None, None, None)``.
    """
    o = tracker.o
    kfs = list(map_.keyframes.values())[-o.reloc_n_keyframes:][::-1]
    priors = [T_pred] if T_w_last is None else [T_pred, T_w_last]
    for kf in kfs:
        if kf.pyr is None:
            continue
        pids = np.array(sorted(p for p in kf.point_ids if p in map_.points), np.int64)
        if len(pids) < 6:
            continue
        uv = np.array([map_.points[int(p)].obs[kf.id][0] for p in pids])
        for T0 in priors:
            T_w = tracker.align_to(map_, kf.T_w_c, kf.pyr, uv, pids, pyr, T0)
            if T_w is None:
                continue
            T_opt, m, pr = tracker.match_and_optimise(map_, pyr, T_w, count_failures=False)  # retries: not the point's fault
            if pr is not None and pr.inliers.sum() >= o.quality_min_good:
                return T_opt, m, pr
    return None, None, None
