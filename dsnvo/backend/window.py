"""Cut the local-BA window out of a whole-map problem and write the result back.

SVO-style local BA (Forster et al., ICRA 2014, Sec. VI) optimises the newest
``n_window`` keyframes and the points they observe; older keyframes that also
observe those points enter as fixed keyframes, so their measurements still
constrain the points without being changed. :func:`window_problem` does that
selection on a :class:`~dsnvo.core.bundle.BAProblem` of the whole map;
:meth:`Window.scatter` maps a window :class:`~dsnvo.core.bundle.BAResult`
back onto the whole-map arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.errors import BackendError


@dataclass
class Window:
    """A window problem and where its rows come from.

    problem : the window BAProblem (K' keyframes, P' points, M' observations).
    kf_index : (K',) int64 rows of the whole-map keyframe arrays.
    point_index : (P',) int64 rows of the whole-map point arrays.
    obs_index : (M',) int64 rows of the whole-map observation arrays.
    """

    problem: BAProblem
    kf_index: np.ndarray
    point_index: np.ndarray
    obs_index: np.ndarray

    def scatter(self, full: BAProblem, result: BAResult):
        """Whole-map ``(kf_poses (K,4,4), points (P,3), obs_inlier (M,), point_valid (P,))``.

        Rows outside the window keep their input values (inlier / valid True).
        """
        poses = full.kf_poses.copy()
        poses[self.kf_index] = result.kf_poses
        points = full.points.copy()
        points[self.point_index] = result.points
        obs_inlier = np.ones(full.num_observations, bool)
        obs_inlier[self.obs_index] = result.obs_inlier
        point_valid = np.ones(full.num_points, bool)
        point_valid[self.point_index] = result.point_valid
        return poses, points, obs_inlier, point_valid


def window_problem(full: BAProblem, n_window: int = 10) -> Window:
    """The newest ``n_window`` keyframes (largest ``kf_ids``), their points, and
    the older keyframes that see those points as fixed keyframes.

    Keyframes flagged ``kf_fixed`` in ``full`` stay fixed. All observations and
    depth priors of the selected points by selected keyframes are kept. The
    caller still chooses the gauge with ``BAOptions.n_gauge_kfs`` (the oldest
    keyframes of the window problem, which are the fixed older ones when there
    are any).
    """
    if n_window < 1:
        raise BackendError(f"window_problem: n_window must be >= 1, got {n_window}")
    K = full.num_keyframes
    order = np.argsort(full.kf_ids, kind="stable")
    in_window = np.zeros(K, bool)
    in_window[order[-n_window:]] = True
    pts = np.zeros(full.num_points, bool)
    pts[full.obs_point[in_window[full.obs_kf]]] = True
    obs = pts[full.obs_point]
    kfs = in_window.copy()
    kfs[full.obs_kf[obs]] = True
    kf_index = np.flatnonzero(kfs)
    kf_index = kf_index[np.argsort(full.kf_ids[kf_index], kind="stable")]
    point_index = np.flatnonzero(pts)
    obs_index = np.flatnonzero(obs)
    kf_map = np.full(K, -1, np.int64)
    kf_map[kf_index] = np.arange(len(kf_index))
    pt_map = np.full(full.num_points, -1, np.int64)
    pt_map[point_index] = np.arange(len(point_index))
    pri = pts[full.prior_point] & kfs[full.prior_kf] if len(full.prior_point) else np.zeros(0, bool)
    problem = BAProblem(
        camera=full.camera,
        kf_ids=full.kf_ids[kf_index],
        kf_poses=full.kf_poses[kf_index],
        kf_fixed=full.kf_fixed[kf_index] | ~in_window[kf_index],
        point_ids=full.point_ids[point_index],
        points=full.points[point_index],
        point_fixed=full.point_fixed[point_index],
        obs_kf=kf_map[full.obs_kf[obs_index]],
        obs_point=pt_map[full.obs_point[obs_index]],
        obs_uv=full.obs_uv[obs_index],
        obs_level=full.obs_level[obs_index],
        prior_point=pt_map[full.prior_point[pri]],
        prior_kf=kf_map[full.prior_kf[pri]],
        prior_depth=full.prior_depth[pri],
        prior_sigma=full.prior_sigma[pri],
    )
    return Window(problem, kf_index, point_index, obs_index)
