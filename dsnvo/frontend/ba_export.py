"""The front end's side of bundle adjustment: the map as a :class:`~dsnvo.core.bundle.BAProblem`, and back.

:func:`map_problem` lays the current map out as plain arrays (keyframes,
points, observations, depth priors) and cuts the local window with
:func:`dsnvo.backend.window.window_problem` (numpy only; no gtsam import);
:func:`apply_result` writes a refined window back into the map.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from dsnvo.core.bundle import BAProblem, BAResult
from dsnvo.core.camera import PinholeCamera
from dsnvo.core.errors import ConfigError
from dsnvo.core.lie import inverse_matrix

from .map import DepthPrior, Map

#: ``ba_prior_mode`` values ("learned" is resolved per provider by the pipeline; a front end
#: used without it reads it as "keyframe").
BA_PRIOR_MODES = ("keyframe", "point", "none", "learned")
#: ``ba_prior_range_provider`` values ("learned" is resolved per provider by the pipeline;
#: a front end used without it reads it as "never").
BA_PRIOR_RANGE_PROVIDER = ("always", "never", "learned")


@dataclass
class BAExportOptions:
    """Depth priors of bundle adjustment (built by :func:`map_problem`).

    ba_prior_mode : "keyframe": the per-point priors of one keyframe together carry the
        information of ONE scale prior: each sigma is inflated by sqrt(number of priors of that
        keyframe), since network errors are spatially correlated and converged seeds already
        contain the prior (no double counting); "point": independent per-point priors, as the
        errors of stereo matching are; "none": no depth priors; "learned" (default): "point"
        for stereo, whose sigma comes from its disparity model, "keyframe" for everything else
        (network depth; and ground truth and LiDAR, whose priors take the range rule's sigma
        below, not a measurement model: independent, they weigh N times more, and on the
        synthetic test clips ``gt`` got worse).
        Stereo, BA on, "keyframe" -> "point": SE(3) ATE KITTI 06 0.166 -> 0.126 m, drive 0009
        0.267 -> 0.192 m; Sim(3) ATE 0.0216 -> 0.0248 m and 0.1014 -> 0.1001 m (no BA: SE(3)
        0.163 and 0.221 m).
    ba_prior_range_ref : metres; without a provider sigma, a prior's sigma is
        d / seed_cnn_divisor * max(1, d / this), so far points (where networks
        are biased short) weigh less (0 disables the range weighting).
    ba_prior_range_provider : "always": a provider's own sigma is range-weighted
        the same way (times max(1, d / ba_prior_range_ref)); "never": it is used
        as it is; "learned" (default): "always" for network depth (dsn,
        torchscript, folder), whose sigma is learned on the training drives and
        misses the range bias on others, and for stereo, whose far matches err the most
        in metres (docs/design.md); "never" otherwise (ground truth, LiDAR: no sigma of
        their own). Stereo, BA on, with the disparity term of its sigma alone
        (``stereo,sigma_rel=0``), "never" -> "always" (sigma_px 0.99 / 1.0 / 1.01): Sim(3) ATE
        KITTI 06 0.0193 / 0.0193 / 0.0212 -> 0.0183 / 0.0184 / 0.0179 m, drive 0009
        0.0939 / 0.0940 / 0.0945 -> 0.0932 / 0.0936 / 0.0932 m; SE(3) 0009 0.168-0.172
        -> 0.150-0.157 m.
    ba_prior_views : which views of a point carry a depth prior: "first" (default), the keyframe
        the point was made in (the network's error at a point repeats in every view of it, so one
        view holds all it knows); "all", also every later keyframe that observes the point where
        the provider has depth at its pixel (a stereo pair measures the point anew each time).
        Stereo, BA on, "first" -> "all" (``kf_min_dist`` 0.12): Sim(3) ATE KITTI 06 0.025 -> 0.027 m,
        drive 0009 0.100 -> 0.104 m; SE(3) 0.126 -> 0.089 and 0.192 -> 0.195 m (docs/design.md).
    ba_prior_count : what N of the "keyframe" mode counts: "map", a keyframe's priors among
        all active points seen twice; "window", its priors in the BA window actually solved.
        The same to 1 mm on 06, 07 and drive 0009 (dsn, BA on, seeds 0-2): a window's keyframes
        hold nearly all of their points' priors.
    """

    ba_prior_mode: str = "learned"
    ba_prior_range_ref: float = 20.0
    ba_prior_range_provider: str = "learned"
    ba_prior_count: str = "map"
    ba_prior_views: str = "first"

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~dsnvo.core.errors.ConfigError` on an inconsistent value."""
        if self.ba_prior_mode not in BA_PRIOR_MODES:
            raise ConfigError(f"frontend.ba_prior_mode must be one of {BA_PRIOR_MODES}, got {self.ba_prior_mode!r}")
        if self.ba_prior_count not in ("map", "window"):
            raise ConfigError(f"frontend.ba_prior_count must be map or window, got {self.ba_prior_count!r}")
        if self.ba_prior_views not in ("first", "all"):
            raise ConfigError(f"frontend.ba_prior_views must be first or all, got {self.ba_prior_views!r}")
        if self.ba_prior_range_provider not in BA_PRIOR_RANGE_PROVIDER:
            raise ConfigError(f"frontend.ba_prior_range_provider must be one of {BA_PRIOR_RANGE_PROVIDER}, "
                              f"got {self.ba_prior_range_provider!r}")


def map_problem(map_: Map, camera: PinholeCamera, options: BAExportOptions, window: int = 10,
                depth_priors: bool = True, retired: bool = True) -> BAProblem | None:
    """The local-BA window (:func:`dsnvo.backend.window.window_problem`) of the map.

    The whole-map problem holds every active keyframe, every keyframe that left the
    active window (``retired``) as a *fixed* camera, and every active point with at
    least two keyframe observations (points are never fixed). The window is the newest
    ``window`` keyframes, their points with all observations, and the older keyframes
    seeing those points as fixed cameras (CNN-SVO / SVO ``localBA``: neighbour keyframes
    fixed, points free). The gauge is left to ``BAOptions.n_gauge_kfs`` (the oldest
    keyframes of the window problem, i.e. the fixed neighbours when there are any).
    ``retired=False`` leaves the retired keyframes out (full BA of the active map).
    Depth priors (``ba_prior_mode``): each point's predicted z-depth in its first keyframe
    with its sigma (provider sigma, else range-weighted d / 6); in "keyframe" mode the
    sigmas of one keyframe's priors are inflated by sqrt(their number), so together they
    are one scale prior of that keyframe.

    Returns
    -------
    The window problem, or None with fewer than two keyframes or no point seen twice.
    """
    from dsnvo.backend.window import window_problem

    kfs = list(map_.keyframes.values())
    if len(kfs) < 2:
        return None
    kf_ids = [k.id for k in kfs]
    kf_poses = [k.T_w_c for k in kfs]
    kf_fixed = [False] * len(kfs)
    kidx = {k: i for i, k in enumerate(kf_ids)}
    if retired:
        for k, T in map_.retired_kfs.items():
            kidx[k] = len(kf_ids)
            kf_ids.append(k)
            kf_poses.append(map_.retired_ba.get(k, T))
            kf_fixed.append(True)
    point_ids, points = [], []
    obs_kf, obs_pt, obs_uv, obs_lev = [], [], [], []
    pri_pt, pri_kf, pri_d, pri_s = [], [], [], []
    use_priors = depth_priors and options.ba_prior_mode != "none"
    road: dict[int, list] = {}  # point id -> its road-plane priors (kf id, depth, sigma)
    for k, (r_pid, r_d, r_s) in map_.road_priors.items():
        for i, d, s in zip(r_pid.tolist(), r_d.tolist(), r_s.tolist()):
            road.setdefault(i, []).append(DepthPrior(k, d, s))
    for pid in sorted(map_.points):
        p = map_.points[pid]
        seen = [k for k in p.obs if k in kidx]
        if len(seen) < 2:
            continue
        j = len(point_ids)
        point_ids.append(pid)
        points.append(p.pos)
        for k in seen:
            u, l = p.obs[k]
            obs_kf.append(kidx[k])
            obs_pt.append(j)
            obs_uv.append(u)
            obs_lev.append(l)
        for pr in (p.depth_priors() if use_priors else []) + road.get(pid, []):
            if pr.kf_id in kidx:
                pri_pt.append(j)
                pri_kf.append(kidx[pr.kf_id])
                pri_d.append(pr.depth)
                pri_s.append(pr.sigma)
    if not point_ids:
        return None
    pri_s = np.array(pri_s, float)
    per_kf = options.ba_prior_mode in ("keyframe", "learned")
    if per_kf and options.ba_prior_count == "map" and len(pri_s):
        # one keyframe's priors together weigh as one scale prior: network errors are
        # correlated across the image, and converged seeds already contain the prior
        k_of = np.array(pri_kf, np.int64)
        n_k = np.bincount(k_of, minlength=len(kf_ids))
        pri_s = pri_s * np.sqrt(n_k[k_of])
    order = np.argsort(np.array(kf_ids), kind="stable")  # keyframes oldest first
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    full = BAProblem(
        camera=camera,
        kf_ids=np.array(kf_ids)[order],
        kf_poses=np.stack(kf_poses)[order],
        kf_fixed=np.array(kf_fixed, bool)[order],
        point_ids=np.array(point_ids),
        points=np.array(points),
        point_fixed=np.zeros(len(point_ids), bool),
        obs_kf=rank[np.array(obs_kf)],
        obs_point=np.array(obs_pt),
        obs_uv=np.array(obs_uv).reshape(-1, 2),
        obs_level=np.array(obs_lev),
        prior_point=np.array(pri_pt, np.int64),
        prior_kf=rank[np.array(pri_kf, np.int64)] if pri_kf else np.zeros(0, np.int64),
        prior_depth=np.array(pri_d),
        prior_sigma=pri_s,
    )
    n_win = min(max(int(window), 2), int((~full.kf_fixed).sum()))
    sub = window_problem(full, n_win).problem
    if per_kf and options.ba_prior_count == "window" and len(sub.prior_sigma):
        n_k = np.bincount(sub.prior_kf, minlength=len(sub.kf_ids))
        sub = dataclasses.replace(sub, prior_sigma=sub.prior_sigma * np.sqrt(n_k[sub.prior_kf]))
    return sub


def apply_result(map_: Map, problem: BAProblem, result: BAResult, snapshot_next_pid: int | None = None) -> np.ndarray | None:
    """Write refined keyframe poses and points into the map; drop rejected observations / points.

    ``snapshot_next_pid`` (asynchronous BA): the map's next point id when the problem was
    taken; keyframes made since and points created since follow the correction of their
    oldest keyframe.

    Returns
    -------
    (4, 4) correction ``D = T_w_ref_new T_w_ref_old^-1`` of the newest keyframe before the
    update (the caller moves the last frame's pose by it), or None without keyframes.
    """
    ref = map_.last_keyframe
    T_ref_old = None if ref is None else ref.T_w_c.copy()
    for i, kid in enumerate(problem.kf_ids):
        kf = map_.keyframes.get(int(kid))
        if kf is not None and not problem.kf_fixed[i]:
            kf.T_w_c = np.array(result.kf_poses[i], dtype=float)
    # --- asynchronous BA (pipeline backend.async_merge_frames > 0) -----------------------------
    # The problem may be a few frames old: keyframes made since (ids above the problem's newest)
    # and the points first seen by them are moved rigidly with the correction of the problem's
    # newest keyframe; the last frame follows (the caller). Removed points / keyframes are skipped
    # by the .get() lookups. No-op when the problem is current (synchronous BA).
    i_new = int(np.argmax(problem.kf_ids))
    kf_new = map_.keyframes.get(int(problem.kf_ids[i_new]))
    if kf_new is not None and snapshot_next_pid is not None:
        D = kf_new.T_w_c @ inverse_matrix(problem.kf_poses[i_new])
        corr = {int(kid): np.array(result.kf_poses[i]) @ inverse_matrix(problem.kf_poses[i])
                for i, kid in enumerate(problem.kf_ids) if not problem.kf_fixed[i]}
        for k in map_.keyframes.values():
            if k.id > int(problem.kf_ids[i_new]):
                k.T_w_c = D @ k.T_w_c
                corr[k.id] = D
        # points made since the snapshot (new keyframes' depth, converged seeds of window
        # keyframes) were placed with the old poses: move them with their oldest keyframe
        for p in map_.points.values():
            if p.id >= snapshot_next_pid and p.obs and min(p.obs) in corr:
                C = corr[min(p.obs)]
                p.pos = C[:3, :3] @ p.pos + C[:3, 3]
    # ------------------------------------------------------------------------------------------
    for j, pid in enumerate(problem.point_ids):
        p = map_.points.get(int(pid))
        if p is None:
            continue
        if not result.point_valid[j]:
            map_.remove_point(int(pid))
        elif not problem.point_fixed[j]:
            p.pos = np.array(result.points[j], dtype=float)
    for m in np.flatnonzero(~np.asarray(result.obs_inlier, bool)):
        pid = int(problem.point_ids[problem.obs_point[m]])
        kid = int(problem.kf_ids[problem.obs_kf[m]])
        map_.remove_observation(pid, kid)
    if ref is None or T_ref_old is None:
        return None
    return ref.T_w_c @ inverse_matrix(T_ref_old)
