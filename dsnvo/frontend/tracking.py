"""Tracking: sparse image alignment, map reprojection and motion-only pose optimisation.

The motion-estimation half of SVO's ``FrameHandlerMono::processFrame``
(Forster et al., ICRA 2014): sparse image alignment against the last frame
(sec. IV-A, :mod:`.sparse_align`), map reprojection and feature alignment
(IV-B, :mod:`.reprojector`), motion-only pose optimisation (IV-C,
:mod:`.pose_optimizer`), the tracking quality (CNN-SVO / SVO
``setTrackingQuality``) and structure refinement of the matched points.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import inverse_matrix, nearest_rigid, transform_points
from dsnvo.core.types import TrackStatus

from .map import Map, pack_pyramid, unpack_pyramid
from .pose_optimizer import PoseResult, optimize_points, optimize_pose
from .reprojector import Matches, reproject_and_match
from .sparse_align import sparse_align

if TYPE_CHECKING:  # tracking reads the alignment, reprojection and pose fields
    from .options import FrontendOptions


@dataclass
class QualityOptions:
    """Tracking quality (CNN-SVO / SVO ``setTrackingQuality``).

    quality_min_good : at least this many inliers for GOOD.
    quality_min_tracked : fewer inliers than this is LOST.
    quality_max_drop_fts : a frame is WEAK when it tracks more than this many
        features fewer than the previous frame (CNN-SVO ``quality_max_drop_fts``: 150) ...
    quality_max_drop : ... or when the relative drop of inliers from the
        previous frame exceeds this (1 = off, the default; dsnvo used 0.6).
    """

    quality_min_good: int = 50
    quality_min_tracked: int = 20
    quality_max_drop_fts: int = 150
    quality_max_drop: float = 1.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.quality_min_tracked > self.quality_min_good:
            raise ConfigError("frontend.quality_min_tracked must be <= quality_min_good")


@dataclass
class LastFrame:
    """The last tracked frame: the reference of sparse image alignment.

    index : frame index. T_w_c : (4, 4) camera-to-world pose. pyr : its pyramid
    (float32, level 0 first). uv : (N, 2) level-0 pixels of its matched
    features. pid : (N,) their map point ids.
    """

    index: int
    T_w_c: np.ndarray
    pyr: list
    uv: np.ndarray
    pid: np.ndarray

    def __getstate__(self):  # the pyramid as its 8-bit image (see :class:`~.map.Keyframe`)
        return {**self.__dict__, "pyr": pack_pyramid(self.pyr)}

    def __setstate__(self, state):
        self.__dict__.update({**state, "pyr": unpack_pyramid(state["pyr"])})


class Tracker:
    """Motion estimation of one frame against the map (no map changes but point statistics).

    Parameters
    ----------
    camera : the pinhole camera.
    options : the front end's options (alignment, reprojection, pose, quality fields).
    """

    def __init__(self, camera: PinholeCamera, options: "FrontendOptions"):
        self.camera = camera
        self.o = options

    def align_to(self, map_: Map, ref_T_w_c, ref_pyr, ref_uv, ref_pid, pyr, T_w_init) -> np.ndarray | None:
        """Sparse alignment of the current image against one reference frame.

        Parameters
        ----------
        map_ : the map holding the reference features' points.
        ref_T_w_c : (4, 4) pose of the reference. ref_pyr : its pyramid.
        ref_uv : (N, 2) level-0 pixels of its features. ref_pid : (N,) their point ids.
        pyr : pyramid of the current image. T_w_init : (4, 4) initial guess of its pose.

        Returns
        -------
        (4, 4) ``T_w_cur``, or None when fewer than 6 features are usable or it diverged.
        """
        keep = np.array([int(p) in map_.points for p in ref_pid], bool) if len(ref_pid) else np.zeros(0, bool)
        if keep.sum() < 6:
            return None
        pts = map_.positions(ref_pid[keep])
        # SVO: the reference point is ``f_ref * range`` along the observed pixel's bearing, so a
        # point refined off that ray does not bias the photometric residual's geometry
        r = np.linalg.norm(transform_points(inverse_matrix(ref_T_w_c), pts), axis=1)
        f = self.camera.bearing(ref_uv[keep])
        p_ref = f * (r / np.linalg.norm(f, axis=1))[:, None]
        T_cur_ref0 = inverse_matrix(T_w_init) @ ref_T_w_c
        al = sparse_align(ref_pyr, pyr, self.camera, ref_uv[keep], p_ref, T_cur_ref0, self.o)
        if al.n_used < 6 or not np.all(np.isfinite(al.T_cur_ref)):
            return None
        return nearest_rigid(ref_T_w_c @ inverse_matrix(nearest_rigid(al.T_cur_ref)))

    def optimise_pose(self, T_w_c: np.ndarray, points_w, uv, level) -> PoseResult:
        """Motion-only optimisation (:func:`optimize_pose`) with the :class:`PoseOptions` fields of the options."""
        o = self.o
        return optimize_pose(inverse_matrix(T_w_c), points_w, uv, level, self.camera, o.robust_kernel,
                             o.pose_max_iter, o.pose_outlier_px, o.pose_scale_rule, o.pose_fix_scale_iter)

    def match_and_optimise(self, map_: Map, pyr, T_w_cur, count_failures: bool = True):
        """Reproject the map, align the features and optimise the pose.

        Returns
        -------
        ``(T_w_c or None, matches, pose result or None)``; None when fewer than 6
        features matched or the optimisation diverged.
        """
        m = reproject_and_match(pyr, self.camera, T_w_cur, map_, self.o, count_failures)
        if len(m.pid) < 6:
            return None, m, None
        pr = self.optimise_pose(T_w_cur, map_.positions(m.pid), m.uv, m.level)
        if not np.all(np.isfinite(pr.T_c_w)):
            return None, m, None
        return inverse_matrix(nearest_rigid(pr.T_c_w)), m, pr

    def track(self, map_: Map, last: LastFrame, pyr, T_pred, tm: dict) -> tuple[np.ndarray | None, Matches, PoseResult | None]:
        """Align against the last frame (prior ``T_pred`` (4, 4) when that fails), then reproject and optimise.

        ``tm`` receives the seconds of ``align`` and ``reproject+pose``. Returns as
        :meth:`match_and_optimise`.
        """
        t = time.perf_counter()
        T_w_cur = self.align_to(map_, last.T_w_c, last.pyr, last.uv, last.pid, pyr, T_pred)
        if T_w_cur is None:
            T_w_cur = T_pred
        tm["align"] = time.perf_counter() - t
        t = time.perf_counter()
        out = self.match_and_optimise(map_, pyr, T_w_cur)
        tm["reproject+pose"] = time.perf_counter() - t
        return out

    def quality(self, n_inliers: int, n_last_inliers: int) -> TrackStatus:
        """GOOD or WEAK for a tracked frame (``n_inliers >= quality_min_tracked``).

        SVO / CNN-SVO ``setTrackingQuality``: WEAK with too few features, or an
        absolute drop of more than ``quality_max_drop_fts`` from the previous
        frame (optionally a relative drop, ``quality_max_drop``).
        """
        o = self.o
        drop = min(n_last_inliers, o.max_features) - n_inliers
        if (n_inliers < o.quality_min_good or drop > o.quality_max_drop_fts
                or n_inliers < (1.0 - o.quality_max_drop) * n_last_inliers):
            return TrackStatus.WEAK
        return TrackStatus.GOOD

    def optimise_structure(self, map_: Map, index: int, T_w_cur, pid, uv, lev) -> None:
        """Refine the ``structure_n_points`` least recently refined matched points from all their
        keyframe observations and this frame's (SVO ``optimizeStructure``)."""
        o = self.o
        if o.structure_n_points <= 0 or len(pid) == 0:
            return
        last = np.array([map_.points[int(p)].last_structure_frame for p in pid])
        sel = np.lexsort((pid, last))[: o.structure_n_points]
        T_cur_w = inverse_matrix(T_w_cur)
        kf_T = {k: inverse_matrix(kf.T_w_c) for k, kf in map_.keyframes.items()}
        pts, rows_p, rows_T, rows_uv, rows_l, owners = [], [], [], [], [], []
        for i in sel:
            p = map_.points[int(pid[i])]
            p.last_structure_frame = index
            obs = [(k, u, l) for k, (u, l) in p.obs.items() if k in kf_T]
            if not obs:
                continue
            j = len(pts)
            pts.append(p.pos)
            owners.append(p)
            for k, u, l in obs:
                rows_p.append(j)
                rows_T.append(kf_T[k])
                rows_uv.append(u)
                rows_l.append(l)
            rows_p.append(j)
            rows_T.append(T_cur_w)
            rows_uv.append(uv[i])
            rows_l.append(lev[i])
        if not pts:
            return
        new = optimize_points(np.array(pts), np.array(rows_p), np.stack(rows_T), np.array(rows_uv),
                              np.array(rows_l), self.camera, o.structure_max_iter)
        for p, q in zip(owners, new):
            p.pos = q
