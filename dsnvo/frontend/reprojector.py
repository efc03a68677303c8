"""Map reprojection and feature alignment (Forster et al. 2014, sec. IV-B; SVO ``reprojector``).

The map points seen by the nearest active keyframes are projected into the
current frame with the pose of sparse image alignment, bucketed into a grid
of ``grid_size`` px cells, and in every cell the best candidate (most
observations) is refined by 2-D feature alignment against its closest-view
keyframe; a cell whose candidate fails tries the next one (at most 3 per
cell), so at most one feature per cell and ``max_features`` in total are matched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import inverse_matrix, transform_points

from .features import cell_index
from .map import Map
from .matcher import align_features

if TYPE_CHECKING:  # the stage reads the grid, patch and pyramid fields of other stages too
    from .options import FrontendOptions

@dataclass
class ReprojectOptions:
    """Map reprojection and feature alignment (Forster et al. 2014, sec. IV-B).

    The grid and the patch side are :class:`~dsnvo.frontend.features.FeatureOptions`'
    ``grid_size`` and ``feature_patch_size``.

    max_features : maximum number of matched features per frame.
    reproject_n_keyframes : candidates come from the map points of this many
        nearest active keyframes only.
    feature_align_max_iter : iterations of the 2-D inverse-compositional alignment.
    feature_align_max_shift : a match that moved farther than this from its
        prediction (px at level 0) is rejected.
    point_max_failures : a map point that failed to match this many times more
        often than it succeeded is deleted.
    """

    max_features: int = 200
    reproject_n_keyframes: int = 5
    feature_align_max_iter: int = 10
    feature_align_max_shift: float = 6.0
    point_max_failures: int = 12

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.max_features < 1:
            raise ConfigError("frontend.max_features must be >= 1")


@dataclass
class Matches:
    """Map points matched in the current frame by :func:`reproject_and_match`.

    pid : (K,) point ids.
    uv : (K, 2) level-0 pixels in the current frame.
    level : (K,) pyramid level the match was made at.
    n_candidates : map points of the nearest keyframes that project into the frame (in front of the camera,
        inside the patch border), before matching.
    """

    pid: np.ndarray
    uv: np.ndarray
    level: np.ndarray
    n_candidates: int


def _empty(n: int = 0) -> Matches:
    return Matches(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64), n)


def reproject_and_match(
    cur_pyr: list[np.ndarray], camera: PinholeCamera, T_w_cur: np.ndarray, map_: Map, options: "FrontendOptions",
    count_failures: bool = True,
) -> Matches:
    """Match map points in the current frame (pose ``T_w_cur`` (4, 4) from sparse alignment).

    ``count_failures=False``: a failed match does not count against the point (relocalisation
    retries the same frame from several priors; only the frame's first attempt counts)."""
    o = options
    kfs = [k for k in map_.nearest_keyframes(T_w_cur[:3, 3], o.reproject_n_keyframes) if k.pyr is not None]
    if not kfs:
        return _empty()
    pids = sorted(set().union(*[k.point_ids for k in kfs]))
    pids = np.array([p for p in pids if p in map_.points], np.int64)
    if len(pids) == 0:
        return _empty()
    pos = map_.positions(pids)
    T_cur_w = inverse_matrix(T_w_cur)
    pc = transform_points(T_cur_w, pos)
    front = pc[:, 2] > 1e-6
    uv = camera.project(np.where(front[:, None], pc, 1.0))
    vis = front & camera.in_image(uv, border=o.feature_patch_size)
    pids, pos, uv = pids[vis], pos[vis], uv[vis]
    n_cand = len(pids)
    if n_cand == 0:
        return _empty()
    # reference observation: the active keyframe with the closest viewing direction
    active = [k for k in map_.keyframes.values() if k.pyr is not None]
    centres = np.array([k.centre for k in active])
    cur_c = T_w_cur[:3, 3]
    points = [map_.points[int(p)] for p in pids]
    n_obs = np.array([len(p.obs) for p in points], np.int64)
    cells = cell_index(uv, camera.width, camera.height, o.grid_size)
    order = np.lexsort((pids, -n_obs, cells))  # per cell: most observations first, then oldest
    cells_o = cells[order]
    rank = np.zeros(len(order), np.int64)
    if len(order) > 1:
        start = np.r_[0, np.flatnonzero(cells_o[1:] != cells_o[:-1]) + 1]
        run = np.diff(np.r_[start, len(order)])
        rank = np.arange(len(order)) - np.repeat(start, run)
    ref_index = np.full(n_cand, -1, np.int64)
    ref_uv = np.zeros((n_cand, 2))
    ref_lev = np.zeros(n_cand, np.int64)
    feature_level = o.ref_patch_level == "feature"

    act_ids = [k.id for k in active]

    def choose_refs(sel):
        """Closest-view active keyframe of the candidates ``sel`` (only those about to be matched)."""
        if len(sel) == 0:
            return
        member = np.array([[k in points[i].obs for k in act_ids] for i in sel], bool).reshape(len(sel), -1)
        P = pos[sel]
        d_cur = cur_c - P
        d_cur /= np.linalg.norm(d_cur, axis=1, keepdims=True) + 1e-12
        d_k = centres[None, :, :] - P[:, None, :]  # (n, K, 3)
        d_k /= np.linalg.norm(d_k, axis=2, keepdims=True) + 1e-12
        cosang = np.where(member, np.einsum("nkj,nj->nk", d_k, d_cur), -np.inf)
        best = np.argmax(cosang, axis=1)
        has = member.any(axis=1)
        for j in np.flatnonzero(has):
            i = sel[j]
            ref_index[i] = best[j]
            ref_uv[i], lev = points[i].obs[act_ids[best[j]]]
            ref_lev[i] = lev if feature_level else 0

    imgs = [k.pyr for k in active]
    poses = [k.T_w_c for k in active]
    done = set()
    out_pid, out_uv, out_lev = [], [], []
    failed = []
    for r in range(3):
        sel = order[(rank == r) & ~np.isin(cells_o, list(done))] if done else order[rank == r]
        choose_refs(sel)
        sel = sel[ref_index[sel] >= 0]
        if len(sel) == 0:
            break
        m_uv, m_lev, ok = align_features(
            cur_pyr, camera, T_cur_w, imgs, poses, ref_index[sel], ref_uv[sel], pos[sel],
            o.feature_patch_size, o.feature_align_max_iter, o.n_pyr_levels - 1, o.feature_align_max_shift,
            ref_level=ref_lev[sel],
        )
        out_pid.append(pids[sel][ok])
        out_uv.append(m_uv[ok])
        out_lev.append(m_lev[ok])
        failed.append(pids[sel][~ok])
        done.update(cells[sel][ok].tolist())
    pid_m = np.concatenate(out_pid) if out_pid else np.zeros(0, np.int64)
    uv_m = np.concatenate(out_uv) if out_uv else np.zeros((0, 2))
    lev_m = np.concatenate(out_lev) if out_lev else np.zeros(0, np.int64)
    for pid in np.concatenate(failed) if failed and count_failures else []:
        p = map_.points.get(int(pid))
        if p is not None:
            p.n_failed += 1
            if p.n_failed > o.point_max_failures and p.n_failed > 2 * p.n_found:
                map_.remove_point(int(pid))
    if len(pid_m) > o.max_features:
        keep = np.linspace(0, len(pid_m) - 1, o.max_features).round().astype(int)
        pid_m, uv_m, lev_m = pid_m[keep], uv_m[keep], lev_m[keep]
    return Matches(pid_m, uv_m, lev_m, n_cand)
