"""The ``max_points`` budget of a window: which points enter the graph, and how the others follow.

Off by default (see ``BAOptions.max_points``).
"""

from __future__ import annotations

import numpy as np

from dsnvo.core.bundle import BAProblem

from .options import BAOptions


def _anchor_keyframes(problem: BAProblem) -> np.ndarray:
    """(P,) index of each point's oldest observing keyframe (smallest kf_id), -1 if unobserved."""
    P = problem.num_points
    rank = np.argsort(np.argsort(problem.kf_ids, kind="stable"), kind="stable")  # 0 = oldest
    best = np.full(P, np.iinfo(np.int64).max)
    np.minimum.at(best, problem.obs_point, rank[problem.obs_kf])
    order = np.argsort(problem.kf_ids, kind="stable")
    return np.where(best < len(rank), order[np.minimum(best, len(rank) - 1)], -1)


def budget_points(problem: BAProblem, cand: np.ndarray, n_obs, has_prior, options: BAOptions) -> np.ndarray:
    """(P,) bool: the ``max_points`` candidates kept, best observed first in each image cell (BAOptions)."""
    P = problem.num_points
    anchor = _anchor_keyframes(problem)
    # the anchor keyframe's observation of each point (first one in obs order)
    uv = np.zeros((P, 2))
    m = np.flatnonzero(anchor[problem.obs_point] == problem.obs_kf)
    first = np.full(P, -1)
    first[problem.obs_point[m[::-1]]] = m[::-1]
    ok = first >= 0
    uv[ok] = problem.obs_uv[first[ok]]
    gx, gy = int(options.grid[0]), int(options.grid[1])
    cx = np.clip((uv[:, 0] * gx / max(problem.camera.width, 1)).astype(int), 0, gx - 1)
    cy = np.clip((uv[:, 1] * gy / max(problem.camera.height, 1)).astype(int), 0, gy - 1)
    cell = (np.maximum(anchor, 0) * gy + cy) * gx + cx
    idx = np.flatnonzero(cand)
    # sort by cell, then best first: most observations, depth prior, lowest index
    o = np.lexsort((idx, ~has_prior[idx], -n_obs[idx], cell[idx]))
    srt, c = idx[o], cell[idx][o]
    start = np.r_[0, np.flatnonzero(np.diff(c)) + 1]
    rank_in_cell = np.arange(len(srt)) - np.repeat(start, np.diff(np.r_[start, len(srt)]))
    # round robin over cells: every cell's best, then every cell's second best, ...
    pick = srt[np.lexsort((np.arange(len(srt)), rank_in_cell))[: options.max_points]]
    keep = np.zeros(P, bool)
    keep[pick] = True
    return keep


def move_with_anchor(problem: BAProblem, poses: np.ndarray, pts: np.ndarray, which: np.ndarray) -> None:
    """Points ``which`` (P,) move rigidly with their anchor keyframe's correction (in place)."""
    anchor = _anchor_keyframes(problem)
    for k in np.unique(anchor[which & (anchor >= 0)]).tolist():
        sel = which & (anchor == k)
        D = poses[k] @ np.linalg.inv(problem.kf_poses[k])
        pts[sel] = pts[sel] @ D[:3, :3].T + D[:3, 3]


def refine_points(problem: BAProblem, poses, pts, which, inlier, iterations: int = 2) -> None:
    """Gauss-Newton on the points ``which`` with the poses fixed, all points at once (in place).

    Inlier observations only, Huber weights at 2 px (level-0 units), no weight for
    an observation behind its camera; a point whose normal matrix is
    ill-conditioned (fewer than two useful rays) keeps its position.
    """
    cam = problem.camera
    m = np.flatnonzero(which[problem.obs_point] & inlier)
    if not len(m):
        return
    m = m[np.argsort(problem.obs_point[m], kind="stable")]  # grouped by point for reduceat
    j, k = problem.obs_point[m], problem.obs_kf[m]
    starts = np.r_[0, np.flatnonzero(np.diff(j)) + 1]
    idx = j[starts]
    R, t = poses[k, :3, :3], poses[k, :3, 3]
    Rt = np.transpose(R, (0, 2, 1))
    w_lvl = 1.0 / 4.0 ** problem.obs_level[m]
    f = np.array([cam.fx, cam.fy])
    c = np.array([cam.cx, cam.cy])
    for _ in range(iterations):
        p_c = (Rt @ (pts[j] - t)[:, :, None])[:, :, 0]
        z = p_c[:, 2]
        good = z > 1e-6
        zs = np.where(good, z, 1.0)
        r = f * p_c[:, :2] / zs[:, None] + c - problem.obs_uv[m]
        # d(uv)/d(p_w) = d(uv)/d(p_c) R^T, rows u and v
        Ju = (cam.fx / zs)[:, None] * (Rt[:, 0] - (p_c[:, 0] / zs)[:, None] * Rt[:, 2])
        Jv = (cam.fy / zs)[:, None] * (Rt[:, 1] - (p_c[:, 1] / zs)[:, None] * Rt[:, 2])
        nr = np.sqrt((r**2).sum(1) * w_lvl)
        w = w_lvl * np.where(nr <= 2.0, 1.0, 2.0 / np.maximum(nr, 1e-12)) * good
        JJ = (Ju[:, :, None] * Ju[:, None, :] + Jv[:, :, None] * Jv[:, None, :]) * w[:, None, None]
        Jr = (Ju * r[:, :1] + Jv * r[:, 1:]) * w[:, None]
        H = np.add.reduceat(JJ, starts, axis=0)
        g = np.add.reduceat(Jr, starts, axis=0)
        # well conditioned: smallest eigenvalue not negligible against the largest
        ev = np.linalg.eigvalsh(H)
        ok = ev[:, 0] > 1e-8 * np.maximum(ev[:, 2], 1e-300)
        if not ok.any():
            return
        pts[idx[ok]] -= np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
