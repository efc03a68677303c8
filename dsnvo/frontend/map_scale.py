"""The map's scale, kept by the front end: the camera-height correction at keyframes
(:mod:`.ground_scale`), the online range correction's pairs (:mod:`.depth_correction`), and the
similarity that rescales the active map. Functions of a :class:`~.vo.SemiDirectVO` (``vo``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .ground_scale import fit_road_plane, road_region

__all__ = ["height_scale_step", "observe_range", "rescale_map", "scaled_pose"]


def scaled_pose(T: np.ndarray, c: float, centre: np.ndarray) -> np.ndarray:
    """``T`` (4, 4 camera-to-world) with its position scaled by ``c`` about ``centre`` (3,)."""
    out = np.array(T, dtype=float, copy=True)
    out[:3, 3] = centre + c * (out[:3, 3] - centre)
    return out


def height_scale_step(vo, res, has_depth: bool) -> None:
    """Fit the road plane under the keyframe ``height_lag`` keyframes back (its road is by now
    seen from the later ones) to the active map's points observed in ``height_min_obs``
    keyframes, and apply the height filter's correction (:mod:`.ground_scale`) as a similarity
    about the newest keyframe's camera centre."""
    kfs = list(vo.map.keyframes.values())
    if not kfs or not vo.map.points:
        return
    o = vo.o
    kf = kfs[-1 - min(o.height_lag, len(kfs) - 1)]
    T = kf.T_w_c
    pids = np.array([i for i, p in vo.map.points.items() if len(p.obs) >= o.height_min_obs], np.int64)
    P = vo.map.positions(pids).reshape(-1, 3)
    Pc = (P - T[:3, 3]) @ T[:3, :3]
    unit = vo.height.height_unit
    if unit is None:  # no measurement yet: metres with a depth source, else the map's median depth
        front = Pc[:, 2][Pc[:, 2] > 0]
        if not has_depth and len(front) == 0:
            return
        unit = vo.height.H if has_depth else float(np.median(front)) / o.height_median_depth
    sel = road_region(Pc, unit, o.height_ahead, o.height_lateral)
    fit = fit_road_plane(Pc[sel], max_tilt_deg=o.height_max_tilt_deg, inlier_rel=o.height_inlier_rel,
                         iterations=o.height_iterations, min_inliers=o.height_min_inliers,
                         min_inlier_frac=o.height_min_inlier_frac, lowest=o.height_pick == "lowest",
                         rng=np.random.default_rng(res.index))
    was_settled = vo.height.settled
    follow = o.height_follow == "always" or (o.height_follow == "auto" and not has_depth)
    c = vo.height.measure(res.index, fit, int(sel.sum()), follow=follow)
    T = kfs[-1].T_w_c
    if vo.height.settled and not was_settled:  # the initial scale: the held frames take it too
        C = T[:3, 3]
        res.rescaled = [(i, scaled_pose(Ti, c, C), vo.height.total) for i, Ti in vo.held_poses]
        vo.held_poses = []
    if c != 1.0:
        # while the median still holds every plane since the start, a step refines the settled scale,
        # which the whole trajectory took; after that it follows the drift, from the window on
        past = "scale" if not was_settled else "refine" if vo.height.whole_run else "shift"
        rescale_map(vo, c, T[:3, 3].copy(), past=past, current=res.index)
        res.T_w_c = scaled_pose(res.T_w_c, c, T[:3, 3])
        res.recovered = [(i, scaled_pose(Ti, c, T[:3, 3]), n) for i, Ti, n in res.recovered]
    if o.height_prior_sigma > 0 and vo.height.settled and fit is not None and vo.height.log[-1]["height"] is not None:
        add_road_priors(vo, kf, pids[sel][fit.mask], fit.normal)


def add_road_priors(vo, kf, pids: np.ndarray, normal: np.ndarray) -> None:
    """BA depth priors that put the points ``pids`` of ``kf``'s road plane (camera-frame unit
    ``normal``, pointing up) on that plane at the camera height: a point on the ray ``b``
    (``b_z = 1``) lies on it at the z-depth ``z = H / (b . -normal)``. Each prior's relative sigma
    is ``hypot(height_prior_sigma, height_prior_tilt z / H)``: the plane's height error, and its
    normal's (``height_prior_tilt`` radians), which moves a road point ``z`` ahead by ``tilt z``
    in height, i.e. ``tilt z / H`` of its depth. With the keyframe mode's sqrt(N) inflation the
    plane weighs as one scale prior."""
    T = kf.T_w_c
    Pc = (vo.map.positions(pids).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
    ok = Pc[:, 2] > 1e-6
    down = (Pc[ok] / Pc[ok, 2:3]) @ -np.asarray(normal, float)
    pids, ok2 = pids[ok], down > 1e-6
    z = vo.height.H / down[ok2]
    rel = np.hypot(vo.o.height_prior_sigma, vo.o.height_prior_tilt * z / vo.height.H)
    vo.map.road_priors[kf.id] = (pids[ok2], z, z * rel)


def observe_range(vo, index: int) -> None:
    """Hand the range correction this keyframe's pairs: the prior depth of the active map points
    seen from ``correction_min_obs`` keyframes (priors made since its last update) and their
    depth in the prior's keyframe."""
    cor, kfs = vo.correction, vo.map.keyframes
    pred, true = [], []
    for p in vo.map.points.values():
        pr = p.prior
        if pr is None or pr.kf_id <= cor.since or pr.kf_id not in kfs or len(p.obs) < cor.o.correction_min_obs:
            continue
        T = kfs[pr.kf_id].T_w_c
        pred.append(pr.depth)
        true.append(float((p.pos - T[:3, 3]) @ T[:3, 2]))
    cor.observe(index, np.array(pred), np.array(true))

def rescale_map(vo, c: float, centre: np.ndarray, past: str = "shift", current: int | None = None) -> None:
    """Scale the active map by ``c`` about the world point ``centre`` (3,): keyframe positions and
    scene depths, points, seeds (inverse depths) and depth priors, the last frame, the velocity
    and a pending initialisation's anchor. BA's fixed copy of the retired keyframes
    (``Map.retired_ba``) is scaled with the map.

    ``past`` says what becomes of the output before this correction (``Map.retired_kfs``, the
    retired keyframes' output poses, and ``Map.kf_rescaled``, the corrections a keyframe took
    after its own frame was output, by which ``trajectory_ba`` scales the offsets of the frames
    around it):

    - ``"scale"``: the retired keyframes scale with the map, and so do the keyframes of the maps
      before it (``vo._old_kf_poses``: a map lost or swapped for a standby one before the scale
      settled); the settled scale, which the whole trajectory takes (its frames were held and are
      written scaled too).
    - ``"refine"``: the same, and every keyframe but ``current`` (the keyframe being made, whose
      frame is output after the correction) counts it: a better estimate of the settled scale,
      whose frames were output.
    - ``"shift"``: the retired keyframes keep their shape and scale and move with the oldest
      active keyframe, so that the keyframe trajectory stays continuous where the window begins
      (a correction of the scale's drift applies from there on: the past was measured at its own
      scale); the active keyframes but ``current`` count it.
    """
    if past not in ("scale", "refine", "shift"):
        raise ValueError(f"past must be 'scale', 'refine' or 'shift', got {past!r}")
    C = np.asarray(centre, float).reshape(3)
    m = vo.map
    old = getattr(vo, "_old_kf_poses", {})  # the keyframes of the maps before this one
    m.retired_ba = {k: scaled_pose(m.retired_ba.get(k, T), c, C) for k, T in m.retired_kfs.items()}
    if past == "shift":
        if m.retired_kfs and m.keyframes:
            shift = (c - 1.0) * (next(iter(m.keyframes.values())).T_w_c[:3, 3] - C)
            for T in m.retired_kfs.values():
                T[:3, 3] += shift
    else:
        m.retired_kfs = {k: scaled_pose(T, c, C) for k, T in m.retired_kfs.items()}
        old.update({k: scaled_pose(T, c, C) for k, T in old.items()})
    if past == "refine":
        old_rescaled = getattr(vo, "_old_kf_rescaled", {})
        for k in old:
            old_rescaled[k] = old_rescaled.get(k, 1.0) * c
    if past != "scale":
        for k in [*m.retired_kfs, *m.keyframes] if past == "refine" else m.keyframes:
            if k != current:  # output in the units before this correction
                m.kf_rescaled[k] = m.kf_rescaled.get(k, 1.0) * c
    for kf in vo.map.keyframes.values():
        kf.T_w_c = scaled_pose(kf.T_w_c, c, C)
        kf.depth_median *= c
        kf.depth_min *= c
    prior_c = c if vo.o.height_scale_depth else 1.0  # the priors are the provider's metres otherwise
    for p in vo.map.points.values():
        p.pos = C + c * (p.pos - C)
        for pr in p.depth_priors():
            pr.depth *= prior_c
            pr.sigma *= prior_c
    df = vo.df
    df.mu = df.mu / c
    df.sigma2 = df.sigma2 / (c * c)
    df.z_range = df.z_range / c
    df.prior_depth = df.prior_depth * prior_c
    df.prior_sigma = df.prior_sigma * prior_c
    if vo.last is not None:
        vo.last = dataclasses.replace(vo.last, T_w_c=scaled_pose(vo.last.T_w_c, c, C))
    vo.velocity = vo.velocity.copy()
    vo.velocity[:3, 3] *= c
    ini = vo.initialiser
    if ini.anchor is not None:
        ini.anchor = scaled_pose(ini.anchor, c, C)
    ini.step *= c
    if vo.correction is not None:
        vo.correction.x = vo.correction.x + np.log(c)  # its knots are in the map's depth units
