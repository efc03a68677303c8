"""Sparse reference depth from ground-truth poses: corners tracked and triangulated.

A KITTI odometry sequence has ground-truth poses for every frame but, without its
right images or LiDAR, no depth. This module makes depth from the poses: Shi-Tomasi
corners of a reference frame are tracked with pyramidal KLT (forward-backward
checked) through the following frames until the camera has moved ``baseline``
metres, triangulated from the two end views with the *true* poses (OpenCV DLT),
and kept where

* they reproject within ``max_reproj`` px in every frame of the track,
* the rays at the two ends make an angle of at least ``min_parallax`` pixels
  (the angle in radians times the focal length: the disparity a stereo pair of
  that baseline would see),
* the depth in the reference frame is in ``(0.5 m, cap]``.

Near the end of the sequence (not enough motion left ahead) the track runs
backwards instead. Depth relative error is about ``pixel error / parallax``: with
KLT's ~0.2 px and 20 px of parallax (1.6 degrees at KITTI's ``f = 707`` px), ~1 %.
Corners on occlusion boundaries are worse (the pixel a corner rounds to may be
the background while KLT follows the foreground edge): on the synthetic presets
at 640x192 the median over the rendered depth is within 0.5 % of 1 and 70-90 % of
the points are within 5 %. On KITTI 06 (51 frames, stereo) SGBM over this depth
at the same pixels has a median of 1.018 / 1.034 / 1.011 at 10-20 / 20-40 / 40-80 m
and AbsRel 0.077 (``dsnvo depth-eval --seq 06 --depth stereo,corners=0
--reference poses``). So the per-range bias (median pred/true) against it is a real
reference at the pixels the VO tracks, on clips where there is no other; its
AbsRel carries a floor of a few per cent.

Ground-truth poses are those of the dataset (KITTI: GPS/INS, locally accurate to
centimetres). The result is a sparse ``(H, W)`` map, 0 where there is no point,
which the depth metrics treat like LiDAR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.errors import EvalError


@dataclass(frozen=True)
class PoseDepthOptions:
    """How :func:`pose_triangulated_depth` tracks and filters (module docstring)."""

    baseline: float = 4.0  #: camera travel (m) over which a corner is tracked
    max_track: int = 12  #: most frames a track spans
    max_corners: int = 1000
    min_distance: int = 8  #: px between corners
    max_fb_error: float = 0.5  #: forward-backward KLT error (px)
    max_reproj: float = 1.0  #: px, in every frame of the track
    min_parallax: float = 20.0  #: px: angle between the end rays (rad) x focal length
    cap: float = 80.0  #: largest depth kept (m)


def _track(images, k: int, step: int, poses, o: PoseDepthOptions):
    """Corners of ``images[k]`` tracked frame to frame in direction ``step``: the
    list of their positions per frame and the mask of corners alive to the end."""
    import cv2

    p0 = cv2.goodFeaturesToTrack(images[k], o.max_corners, 0.01, o.min_distance)
    if p0 is None:
        return [], np.zeros(0, bool)
    cur = p0.astype(np.float32)
    tracks = [cur.reshape(-1, 2).copy()]
    alive = np.ones(len(cur), bool)
    lk = dict(winSize=(21, 21), maxLevel=3)
    j = k
    while 0 <= j + step < len(images) and len(tracks) <= o.max_track:
        a, b = images[j], images[j + step]
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, cur, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, **lk)
        fb = np.linalg.norm((back - cur).reshape(-1, 2), axis=1)
        alive &= (st.ravel() == 1) & (st2.ravel() == 1) & (fb < o.max_fb_error)
        j += step
        cur = nxt
        tracks.append(nxt.reshape(-1, 2).copy())
        if np.linalg.norm(poses[j][:3, 3] - poses[k][:3, 3]) >= o.baseline:
            break
    return tracks, alive


def pose_triangulated_depth(images, poses, camera, k: int, options: PoseDepthOptions | None = None) -> np.ndarray:
    """Sparse depth (m, 0 = none) of frame ``k`` from ``poses`` (module docstring).

    Parameters
    ----------
    images : sequence of (H, W) uint8
        The sequence's grey images (indexable; only the frames a track needs are read).
    poses : (N, 4, 4) array
        Ground-truth ``T_w_c`` per frame.
    camera : PinholeCamera
        Intrinsics of the images.
    k : int
        Reference frame.
    options : PoseDepthOptions, optional

    Returns
    -------
    (H, W) float32
    """
    import cv2

    o = options or PoseDepthOptions()
    poses = np.asarray(poses, np.float64)
    out = np.zeros((camera.height, camera.width), np.float32)
    ahead = np.linalg.norm(poses[k:, :3, 3] - poses[k, :3, 3], axis=1).max(initial=0.0)
    step = 1 if ahead >= o.baseline or k == 0 else -1
    tracks, alive = _track(images, k, step, poses, o)
    if len(tracks) < 2 or not alive.any():
        return out
    n = len(tracks) - 1
    K = camera.K
    ends = [k, k + step * n]
    P = [K @ np.linalg.inv(poses[i])[:3] for i in ends]
    X = cv2.triangulatePoints(P[0], P[1], tracks[0][alive].T.astype(np.float64), tracks[n][alive].T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (X[:3] / X[3]).T
    good = np.isfinite(X).all(axis=1)
    for m in range(n + 1):
        T = np.linalg.inv(poses[k + step * m])
        xc = X @ T[:3, :3].T + T[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = xc[:, :2] / xc[:, 2:3] * [camera.fx, camera.fy] + [camera.cx, camera.cy]
            good &= (xc[:, 2] > 0.5) & (np.linalg.norm(uv - tracks[m][alive], axis=1) < o.max_reproj)
    a = X - poses[ends[0]][:3, 3]
    b = X - poses[ends[1]][:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    good &= np.arccos(np.clip(cos, -1.0, 1.0)) * np.sqrt(camera.fx * camera.fy) >= o.min_parallax
    T = np.linalg.inv(poses[k])
    z = (X @ T[:3, :3].T + T[:3, 3])[:, 2]
    good &= (z > 0.5) & (z <= o.cap)
    uv = np.rint(tracks[0][alive][good]).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    out[uv[inside, 1], uv[inside, 0]] = z[good][inside]
    return out


class PoseDepthReference:
    """``predict(frame, camera)`` -> sparse pose-triangulated depth of that frame of
    ``dataset`` (a reader with ``gt_trajectory()``, ``frame(i)`` and ``len``), so it
    stands where a depth provider serves as the reference of ``dsnvo depth-eval``.
    It is also the image sequence the tracks read (``len``, ``[i]``): frames are read
    on first use and kept while a later reference frame's track may still reach them
    (frames are asked for in order by ``dsnvo depth-eval``)."""

    name = "pose-triangulated"

    def __init__(self, dataset, options: PoseDepthOptions | None = None, source: str = ""):
        gt = dataset.gt_trajectory()
        if gt is None:
            raise EvalError(f"{source or dataset}: no ground-truth poses to triangulate reference depth from")
        self.poses = np.asarray(gt.poses, np.float64)
        self.dataset = dataset
        self.options = options or PoseDepthOptions()
        self._images: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return min(len(self.poses), len(self.dataset))

    def __getitem__(self, i: int) -> np.ndarray:
        if not 0 <= i < len(self):
            raise IndexError(i)
        if i not in self._images:
            self._images[i] = np.asarray(self.dataset.frame(i).image)
        return self._images[i]

    def predict(self, frame, camera):
        """Sparse reference depth of ``frame`` (its ``index`` in the dataset) seen by ``camera``."""
        from dsnvo.core.types import DepthMap

        keep = frame.index - self.options.max_track - 1
        for i in [i for i in self._images if i < keep]:
            del self._images[i]
        self._images.setdefault(frame.index, np.asarray(frame.image))  # the frame in hand is not read again
        return DepthMap(pose_triangulated_depth(self, self.poses, camera, frame.index, self.options))
