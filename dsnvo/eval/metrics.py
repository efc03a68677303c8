"""Trajectory metrics on top of evo: ATE, RPE, KITTI segment errors, scale drift.

All pose inputs are :class:`dsnvo.core.types.Trajectory` objects (``T_w_c``
camera-to-world, (N, 4, 4), timestamps in seconds). Association, Umeyama
alignment (Umeyama 1991, "Least-squares estimation of transformation
parameters between two point patterns", Sim(3) with scale for monocular runs)
and the APE/RPE statistics are evo's own code (``evo.core.sync``,
``PoseTrajectory3D.align``, ``evo.core.metrics.APE/RPE``); nothing here
re-implements them. Only the KITTI devkit segment error
(:func:`kitti_segment_errors`) is written here, because evo does not provide it.

Scale convention
----------------
``scale`` is always the Sim(3) factor ``s`` that evo's Umeyama alignment
applies *to the estimate* so that it matches the ground truth,
``p_gt ~= s R p_est + t``. An estimate that is the ground truth shrunk by a
factor ``k`` (``p_est = k p_gt``) therefore gives ``scale = 1/k``; an
estimate at the right scale gives 1.0.
"""

from __future__ import annotations

import copy
import warnings
from typing import Literal

import numpy as np

from dsnvo.core.errors import EvalError
from dsnvo.core.types import TrackStatus, Trajectory

Align = Literal["sim3", "se3", "none"]

#: KITTI devkit segment lengths in metres (evaluate_odometry.cpp ``lengths``).
KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)

#: A run whose tracked poses cover less than this fraction of the expected
#: frames is reported as failed (the paper's Table tab:slam prints "-").
FAILED_BELOW = 0.95

_ALIGNS = ("sim3", "se3", "none")


# --------------------------------------------------------------------------- conversion
def to_evo(traj: Trajectory, name: str = ""):
    """Convert a :class:`Trajectory` to ``evo.core.trajectory.PoseTrajectory3D``.

    Poses (N, 4, 4) ``T_w_c`` and timestamps (N,) s are copied; keyframe and
    status flags have no evo counterpart and are dropped.
    """
    from evo.core.trajectory import PoseTrajectory3D

    if len(traj) == 0:
        raise EvalError(f"trajectory {name or '(unnamed)'} is empty")
    t = PoseTrajectory3D(poses_se3=[np.array(p) for p in traj.poses], timestamps=np.array(traj.timestamps))
    if name:
        t.name = name  # type: ignore[attr-defined]
    return t


def from_evo(traj) -> Trajectory:
    """Convert an evo ``PoseTrajectory3D`` (or ``PosePath3D``) back to a :class:`Trajectory`.

    A ``PosePath3D`` without timestamps gets frame index * 0.1 s (KITTI's 10 Hz).
    """
    poses = np.stack(traj.poses_se3) if traj.num_poses else np.zeros((0, 4, 4))
    ts = getattr(traj, "timestamps", None)
    if ts is None:
        ts = np.arange(len(poses)) * 0.1
    return Trajectory(np.asarray(ts, float), poses)


def _check_align(align: str) -> None:
    if align not in _ALIGNS:
        raise EvalError(f"align must be one of {_ALIGNS}, got {align!r}")


# --------------------------------------------------------------------------- association
def associate(gt: Trajectory, est: Trajectory, max_dt: float = 0.01) -> tuple[Trajectory, Trajectory]:
    """Pair ground-truth and estimated poses by timestamp (nearest within ``max_dt`` s).

    Uses ``evo.core.sync.associate_trajectories`` (nearest-time matching); the
    returned trajectories have equal length, pose ``i`` of one belongs to pose
    ``i`` of the other, and keyframe/status flags are kept. Keyframe-only
    estimates are matched to the per-frame ground truth this way.

    Raises :class:`EvalError` when no timestamp overlaps; emits a
    ``UserWarning`` when the two inputs, or the matched pairs, differ in count.
    """
    from evo.core import sync

    if len(gt) == 0 or len(est) == 0:
        raise EvalError(f"cannot evaluate an empty trajectory (ground truth {len(gt)}, estimate {len(est)} poses)")
    try:
        g, e = sync.associate_trajectories(to_evo(gt, "ground truth"), to_evo(est, "estimate"), max_diff=max_dt)
    except sync.SyncException as exc:
        raise EvalError(
            f"no overlap between ground truth ({len(gt)} poses, t={gt.timestamps[0]:.3f}..{gt.timestamps[-1]:.3f} s) "
            f"and estimate ({len(est)} poses, t={est.timestamps[0]:.3f}..{est.timestamps[-1]:.3f} s) "
            f"within {max_dt} s"
        ) from exc
    ig = _indices_of(gt.timestamps, g.timestamps)
    ie = _indices_of(est.timestamps, e.timestamps)
    if len(gt) != len(est) or len(ig) != min(len(gt), len(est)):
        warnings.warn(
            f"pose counts differ: ground truth {len(gt)}, estimate {len(est)}; "
            f"{len(ig)} pairs associated by timestamp (max_dt {max_dt} s)",
            UserWarning,
            stacklevel=2,
        )
    return gt.subset(ig), est.subset(ie)


def _indices_of(all_ts: np.ndarray, picked: np.ndarray) -> np.ndarray:
    """Indices into ``all_ts`` of the (exactly copied) timestamps ``picked``."""
    order = np.argsort(all_ts, kind="stable")
    pos = np.searchsorted(all_ts[order], picked)
    pos = np.clip(pos, 0, len(order) - 1)
    idx = order[pos]
    if not np.array_equal(all_ts[idx], picked):  # pragma: no cover - evo copies timestamps exactly
        raise EvalError("internal: associated timestamps not found in the input trajectory")
    return idx


def associate_tracked(gt: Trajectory, est: Trajectory) -> tuple[Trajectory, Trajectory]:
    """The tracked poses of ``est`` (:meth:`Trajectory.tracked`) and their ground truth, matched by timestamp."""
    return associate(gt, est.subset(est.tracked()))


def _pair_evo(gt: Trajectory, est: Trajectory):
    if len(gt) != len(est):
        raise EvalError(f"trajectories must be associated first ({len(gt)} vs {len(est)} poses); use associate()")
    if len(gt) < 3:
        raise EvalError(f"need at least 3 associated poses to evaluate, got {len(gt)}")
    return to_evo(gt, "ground truth"), to_evo(est, "estimate")


def _aligned(g, e, align: str):
    """Copy of evo estimate ``e`` aligned to ``g``; returns (copy, scale)."""
    _check_align(align)
    e = copy.deepcopy(e)
    if align == "none":
        return e, 1.0
    try:
        _, _, s = e.align(g, correct_scale=(align == "sim3"))
    except Exception as exc:  # evo GeometryException on degenerate input
        raise EvalError(f"{align} alignment failed: {exc}") from exc
    return e, float(s)


def align_trajectory(gt: Trajectory, est: Trajectory, align: Align = "sim3") -> tuple[Trajectory, float]:
    """Associated ``est`` aligned onto ``gt`` by evo's Umeyama (Sim(3) or SE(3)).

    Returns (aligned trajectory with est's flags, scale). Inputs must already be
    associated (equal length).
    """
    g, e = _pair_evo(gt, est)
    ea, s = _aligned(g, e, align)
    out = from_evo(ea)
    return Trajectory(est.timestamps, out.poses, est.keyframe, est.status), s


# --------------------------------------------------------------------------- ATE / RPE
def _stats(metric) -> dict:
    st = metric.get_all_statistics()
    return {k: float(st[k]) for k in ("rmse", "mean", "median", "max", "min", "std")}


def ate(gt: Trajectory, est: Trajectory, align: Align = "sim3") -> dict:
    """Absolute trajectory error of the translation part, metres.

    ``est`` is aligned to ``gt`` with evo's Umeyama alignment (``sim3``:
    ``correct_scale=True``, the monocular default; ``se3``: rigid; ``none``),
    then ``evo.core.metrics.APE(PoseRelation.translation_part)`` is evaluated —
    the same computation as ``evo_ape kitti GT EST -as``.
    Inputs must be associated (see :func:`associate`).

    Returns dict(rmse, mean, median, max, min, std [m], scale [-], n [poses]);
    ``scale`` follows the module's convention (1.0 unless ``align='sim3'``).
    """
    from evo.core import metrics

    g, e = _pair_evo(gt, est)
    ea, s = _aligned(g, e, align)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((g, ea))
    out = _stats(m)
    out.update(scale=s, n=int(len(gt)), align=align)
    return out


def rpe(
    gt: Trajectory,
    est: Trajectory,
    delta: float = 1.0,
    unit: Literal["frames", "m"] = "frames",
    align: Align = "sim3",
) -> dict:
    """Relative pose error over pose pairs ``delta`` apart (frames or metres of path).

    After the same alignment as :func:`ate` (only the Sim(3) scale matters for
    relative errors), ``evo.core.metrics.RPE`` with
    ``PoseRelation.translation_part`` (metres) and ``rotation_angle_deg``
    (degrees) over consecutive pairs. Inputs must be associated.

    Returns dict(trans_rmse, trans_mean, trans_median, trans_max [m],
    rot_rmse_deg, rot_mean_deg, rot_median_deg, rot_max_deg [deg], delta, unit, n_pairs).
    """
    from evo.core import metrics
    from evo.core.units import Unit

    if unit not in ("frames", "m"):
        raise EvalError(f"rpe unit must be 'frames' or 'm', got {unit!r}")
    g, e = _pair_evo(gt, est)
    ea, _ = _aligned(g, e, align)
    eunit = Unit.frames if unit == "frames" else Unit.meters
    out: dict = {"delta": float(delta), "unit": unit}
    for rel, key, suffix in (
        (metrics.PoseRelation.translation_part, "trans", ""),
        (metrics.PoseRelation.rotation_angle_deg, "rot", "_deg"),
    ):
        m = metrics.RPE(rel, delta=delta, delta_unit=eunit, all_pairs=False)
        try:
            m.process_data((g, ea))
        except metrics.MetricsException as exc:
            raise EvalError(f"RPE with delta {delta} {unit}: {exc}") from exc
        st = _stats(m)
        for k in ("rmse", "mean", "median", "max"):
            out[f"{key}_{k}{suffix}"] = st[k]
        out["n_pairs"] = int(len(m.error))
    return out


# --------------------------------------------------------------------------- KITTI devkit
def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length (N,) in metres along camera centres of (N, 4, 4) poses (devkit ``trajectoryDistances``)."""
    p = poses[:, :3, 3]
    d = np.zeros(len(p))
    if len(p) > 1:
        d[1:] = np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    return d


def kitti_segment_errors(
    gt: Trajectory,
    est: Trajectory,
    lengths=KITTI_LENGTHS,
    step: int = 10,
    align: Align = "sim3",
) -> dict:
    """KITTI odometry devkit errors t_rel (%) and r_rel (deg/100 m).

    Implements ``calcSequenceErrors`` of the KITTI devkit
    (``evaluate_odometry.cpp``, Geiger et al. 2012) exactly, because evo has no
    such metric: ``dist`` is the cumulative path length of the *ground truth*;
    for every first frame ``f = 0, step, 2 step, ...`` and every segment length
    ``L``, the last frame ``l`` is the first index with ``dist[l] > dist[f] + L``
    (segments that run past the end are skipped);

        dGT  = inv(gt[f]) gt[l],   dEst = inv(est[f]) est[l]
        E    = inv(dEst) dGT
        r_err = acos(clip((trace(R_E) - 1) / 2, -1, 1)) / L      [rad/m]
        t_err = |t_E| / L                                          [m/m]

    and the errors of all segments of all lengths are averaged together
    (pooled). Reported as ``t_rel = 100 mean(t_err)`` (%) and
    ``r_rel = mean(r_err) * 180/pi * 100`` (deg per 100 m; the devkit's own
    stats file stores rad/m).

    Monocular estimates have arbitrary scale, so by default ``est`` is first
    Sim(3)-aligned to ``gt`` (evo Umeyama with scale; rigid alignment does not
    change the errors, the scale does). ``align='none'`` evaluates as given.
    Inputs must be associated; with keyframe-only estimates ``step`` counts
    associated poses, not camera frames.

    Lengths longer than the ground-truth path cannot form a segment: only the
    lengths that fit are used and ``note`` says so. If none of ``lengths``
    fits, eight lengths of 10 %..80 % of the path are used instead, and
    ``note`` says that too (the numbers are then not comparable with the
    KITTI benchmark).

    Returns dict(t_rel [%], r_rel [deg/100 m], n_segments, lengths_used [m],
    per_length: {L: (t_rel, r_rel, n)}, note [str, "" when the standard set was used], scale).
    """
    g, e = _pair_evo(gt, est)
    ea, s = _aligned(g, e, align)
    P_gt = np.stack(g.poses_se3)
    P_est = np.stack(ea.poses_se3)
    dist = trajectory_distances(P_gt)
    total = float(dist[-1])
    lengths = tuple(float(x) for x in lengths)
    fits = tuple(L for L in lengths if L < total)
    note = ""
    if len(fits) == len(lengths):
        used = lengths
    elif fits:
        used = fits
        dropped = [f"{L:g}" for L in lengths if L not in fits]
        note = (
            f"ground-truth path is {total:.1f} m: segment lengths {', '.join(dropped)} m do not fit and were "
            f"not used; t_rel/r_rel use {', '.join(f'{L:g}' for L in used)} m only"
        )
    else:
        if total <= 0:
            raise EvalError("ground-truth path has zero length: no KITTI segments")
        used = tuple(total * k / 10.0 for k in range(1, 9))
        note = (
            f"ground-truth path is only {total:.1f} m, shorter than every standard segment length "
            f"({lengths[0]:g} m): used 8 lengths of 10%-80% of the path "
            f"({used[0]:.1f}..{used[-1]:.1f} m); not comparable with the KITTI benchmark"
        )
    first = np.arange(0, len(P_gt), int(step))
    t_all, r_all, per_length = [], [], {}
    inv_gt = np.linalg.inv(P_gt)
    inv_est = np.linalg.inv(P_est)
    for L in used:
        last = np.searchsorted(dist, dist[first] + L, side="right")  # first index with dist > dist[f] + L
        ok = last < len(dist)
        f, l = first[ok], last[ok]
        if len(f) == 0:
            per_length[L] = (float("nan"), float("nan"), 0)
            continue
        d_gt = inv_gt[f] @ P_gt[l]
        d_est = inv_est[f] @ P_est[l]
        E = np.linalg.inv(d_est) @ d_gt
        tr = E[:, 0, 0] + E[:, 1, 1] + E[:, 2, 2]
        r = np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0)) / L
        t = np.linalg.norm(E[:, :3, 3], axis=1) / L
        t_all.append(t)
        r_all.append(r)
        per_length[L] = (float(100 * t.mean()), float(np.degrees(r.mean()) * 100), int(len(t)))
    if not t_all:
        raise EvalError(f"no KITTI segment fits the {total:.1f} m ground-truth path")
    t_cat, r_cat = np.concatenate(t_all), np.concatenate(r_all)
    return {
        "t_rel": float(100.0 * t_cat.mean()),
        "r_rel": float(np.degrees(r_cat.mean()) * 100.0),
        "n_segments": int(len(t_cat)),
        "lengths_used": [float(L) for L in used],
        "per_length": per_length,
        "path_length_m": total,
        "note": note,
        "scale": s,
    }


# --------------------------------------------------------------------------- scale drift
def scale_drift(gt: Trajectory, est: Trajectory, window_m: float | None = None) -> dict:
    """Sim(3) scale of the whole run and per window of ``window_m`` metres of GT path.

    ``scale`` is evo's Umeyama Sim(3) scale of the whole run (module
    convention: factor applied to the estimate, 1.0 = right scale; the paper's
    scale-drift figure reports values of 1.07-1.40). ``per_window`` is the
    scale over time: the ground-truth path is cut into consecutive windows of
    ``window_m`` metres and a separate Sim(3) Umeyama fit (evo's
    ``geometry.umeyama_alignment`` with scale) of the estimate's positions onto
    the ground truth's is made in each window; windows with fewer than 3 poses
    or degenerate geometry are skipped. Each entry is (window centre distance
    along the GT path [m], scale). Default ``window_m``: 100 m, or a fifth of
    the path when it is shorter than 500 m. Inputs must be associated.
    """
    from evo.core import geometry

    g, e = _pair_evo(gt, est)
    _, s_all = _aligned(g, e, "sim3")
    P_gt = g.positions_xyz
    P_est = e.positions_xyz
    dist = trajectory_distances(np.stack(g.poses_se3))
    total = float(dist[-1])
    if window_m is None:
        window_m = 100.0 if total >= 500.0 else max(total / 5.0, 1e-9)
    if window_m <= 0:
        raise EvalError(f"window_m must be positive, got {window_m}")
    per = []
    k = 0
    while k * window_m < total:
        lo, hi = k * window_m, (k + 1) * window_m
        idx = np.nonzero((dist >= lo) & (dist <= hi))[0]
        k += 1
        if len(idx) < 3:
            continue
        try:
            _, _, s = geometry.umeyama_alignment(P_est[idx].T, P_gt[idx].T, True)
        except geometry.GeometryException:
            continue
        if np.isfinite(s):
            per.append((float(0.5 * (lo + min(hi, total))), float(s)))
    return {"scale": float(s_all), "window_m": float(window_m), "per_window": per}


# --------------------------------------------------------------------------- bundle
def tracked_fraction(gt: Trajectory, est: Trajectory, expected_frames: int | None = None, max_dt: float = 0.01) -> float:
    """Fraction of the expected frames that the estimate tracked, in [0, 1].

    ``expected_frames`` defaults to the number of ground-truth poses. A
    per-frame estimate counts its poses whose status is tracked
    (:attr:`TrackStatus.tracked`) and whose timestamp matches a ground-truth
    timestamp within ``max_dt``. A keyframe-only estimate (every pose flagged
    keyframe, fewer poses than ground truth) counts the ground-truth frames
    between its first and last tracked keyframe. Frames flagged
    ``INITIALIZING`` (a monocular map waiting for parallax before its first
    initialisation) are not expected: start-up is not a tracking failure, as in
    the evaluations of SVO and DSO, which start at initialisation.
    """
    n_exp = int(expected_frames) if expected_frames else len(gt)
    n_exp -= int(np.count_nonzero(est.status == int(TrackStatus.INITIALIZING)))
    if n_exp <= 0:
        raise EvalError("expected_frames must be positive (every frame was still initialising)")
    ok = est.tracked()
    ts = est.timestamps[ok]
    if len(ts) == 0:
        return 0.0
    if len(est) < len(gt) and est.keyframe.all():
        covered = np.count_nonzero((gt.timestamps >= ts.min() - max_dt) & (gt.timestamps <= ts.max() + max_dt))
    else:
        gts = np.sort(gt.timestamps)
        pos = np.clip(np.searchsorted(gts, ts), 1, len(gts) - 1) if len(gts) > 1 else np.zeros(len(ts), int)
        near = np.minimum(np.abs(gts[pos] - ts), np.abs(gts[np.maximum(pos - 1, 0)] - ts))
        covered = np.count_nonzero(near <= max_dt)
    return float(min(covered, n_exp) / n_exp)


def evaluate(
    gt: Trajectory,
    est: Trajectory,
    *,
    align: Align = "sim3",
    expected_frames: int | None = None,
    max_dt: float = 0.01,
    rpe_delta: float = 1.0,
    rpe_unit: Literal["frames", "m"] = "frames",
    lengths=KITTI_LENGTHS,
    window_m: float | None = None,
) -> dict:
    """All metrics of one run: association, ATE, RPE, KITTI t_rel/r_rel, scale drift, failure flag.

    Poses whose status is not tracked (LOST, DROPPED, NEW_MAP guesses) are
    left out before association. The run is ``failed`` when its
    ``tracked_fraction`` (see :func:`tracked_fraction`) is below
    :data:`FAILED_BELOW` (95 %); metrics are still computed on what was
    tracked, but tables should print "-" for it (:func:`table_value`).

    Returns dict(ate, rpe, kitti, scale_drift, scale, n_gt, n_est, n_matched,
    tracked_fraction, failed, align, notes: list[str]).
    """
    _check_align(align)
    notes: list[str] = []
    frac = tracked_fraction(gt, est, expected_frames, max_dt)
    failed = frac < FAILED_BELOW
    if failed:
        notes.append(f"FAILED: tracked {100 * frac:.1f}% of the expected frames (< {100 * FAILED_BELOW:.0f}%)")
    ok = est.tracked()
    if not ok.any():
        raise EvalError(f"estimate has no tracked pose ({len(est)} poses, all lost)")
    if not ok.all():
        notes.append(f"{np.count_nonzero(~ok)} untracked estimate poses left out")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g, e = associate(gt, est.subset(ok), max_dt)
    for w in caught:
        notes.append(str(w.message))
        warnings.warn(str(w.message), UserWarning, stacklevel=2)
    res = {
        "ate": ate(g, e, align),
        "rpe": rpe(g, e, rpe_delta, rpe_unit, align),
        "kitti": kitti_segment_errors(g, e, lengths=lengths, align="sim3" if align == "sim3" else "none"),
        "scale_drift": scale_drift(g, e, window_m),
    }
    if res["kitti"]["note"]:
        notes.append(res["kitti"]["note"])
    res["kitti"]["per_length"] = {f"{k:g}": v for k, v in res["kitti"]["per_length"].items()}
    res.update(
        scale=res["scale_drift"]["scale"],
        n_gt=len(gt),
        n_est=len(est),
        n_matched=len(g),
        tracked_fraction=frac,
        failed=bool(failed),
        align=align,
        notes=notes,
    )
    return res


def table_value(result: dict | None, key: str = "rmse") -> float | None:
    """ATE value of an :func:`evaluate` result for a table cell; ``None`` ("-") when failed or missing."""
    if result is None or result.get("failed"):
        return None
    return float(result["ate"][key])
