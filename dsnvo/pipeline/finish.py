"""End of a run: keyframe and BA trajectories, the map, the metrics and their evaluation, the summary."""

from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsnvo import __version__
from dsnvo.core.errors import DsnvoError
from dsnvo.core.types import TrackStatus, Trajectory

from .config import PipelineOptions
from .results import EvalReport, RunMetrics
from dsnvo.data.rundir import keyframe_trajectory, read_run_trajectory, reanchored_on_keyframes, write_map, write_trajectory_pair
from .sources import provider_label


@dataclass
class FinishedRun:
    """What the frame loop leaves for :func:`finish_run`.

    Parameters
    ----------
    ds : object
        The sequence reader (its ``gt_trajectory()`` is the ground truth, or None).
    vo : object
        The front end after the last frame (``keyframe_poses()``, ``map_points()``).
    run_dir : Path
        The run directory (``frames.csv`` and ``trajectory.kitti.txt`` written).
    seq : str
        Sequence id.
    cfg : PipelineOptions
        The run's configuration.
    frame_range : tuple of int
        ``(start, stop)`` frame indices run.
    timing : dict
        Accumulated seconds of ``read``, ``depth``, ``frontend``, ``ba`` and the ``frames`` count.
    notes : list of str
        Notes gathered while running.
    ba_log : list of dict
        One :func:`dsnvo.pipeline.ba.ba_info` per BA.
    wall_s : float
        Wall time of the frame loop (s).
    kf_tracked : dict
        Frame index -> ``(D, scale)``: a keyframe's step from its output pose to the pose the
        frames after it were tracked against (after its own inline BA) and the camera-height scale
        of both; the reference of their offsets in ``trajectory_ba`` (empty: the output pose).
    """

    ds: object
    vo: object
    run_dir: Path
    seq: str
    cfg: PipelineOptions
    frame_range: tuple
    timing: dict
    notes: list
    ba_log: list
    wall_s: float
    kf_tracked: dict = field(default_factory=dict)


def aligned_for_plot(gt: Trajectory, est: Trajectory) -> Trajectory:
    """Tracked poses of ``est`` Sim(3)-aligned onto ``gt`` (raw poses if alignment is impossible)."""
    from dsnvo.eval.metrics import align_trajectory, associate_tracked

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return align_trajectory(*associate_tracked(gt, est), "sim3")[0]
    except DsnvoError:
        return est


def associated_ate(gt: Trajectory, est: Trajectory, align: str) -> dict:
    """ATE of the tracked poses of ``est`` matched to ``gt`` by timestamp."""
    from dsnvo.eval.metrics import associate_tracked, ate

    return ate(*associate_tracked(gt, est), align=align)


def finish_run(run: FinishedRun) -> RunMetrics:
    """Write the keyframe / BA trajectories and ``map.ply``, compute the metrics and evaluate them.

    Parameters
    ----------
    run : FinishedRun
        The state at the end of the frame loop.

    Returns
    -------
    RunMetrics
        Tracking, timing and (with ground truth) evaluation figures; ``trajectory.png`` is drawn.
    """
    run_dir, cfg, vo = run.run_dir, run.cfg, run.vo
    est, rows = read_run_trajectory(run_dir)
    kf_poses = vo.keyframe_poses()
    kf_traj = keyframe_trajectory(rows, kf_poses)
    write_trajectory_pair(run_dir, "keyframes", kf_traj)
    kf_scales = vo.keyframe_scales() if hasattr(vo, "keyframe_scales") else None  # a front end that rescales its map
    est_ba = reanchored_on_keyframes(est, rows, kf_poses, kf_scales, run.kf_tracked)
    write_trajectory_pair(run_dir, "trajectory_ba", est_ba)
    write_map(run_dir / "map.ply", vo.map_points())

    statuses = [r["status"] for r in rows]
    n = len(rows)
    tracked = sum(TrackStatus[s].tracked for s in statuses)
    initializing = sum(s == "INITIALIZING" for s in statuses)
    tm = run.timing
    frames_timed = max(tm["frames"], 1)
    ba_log = run.ba_log
    metrics = RunMetrics(
        sequence=run.seq, frames=n, frame_range=list(run.frame_range), keyframes=len(kf_poses),
        depth=cfg.depth.provider, ba_enabled=cfg.backend.enabled, seed=cfg.run.seed,
        tracked_fraction=tracked / max(n - initializing, 1),
        initializing_frames=int(initializing),
        lost_frames=int(sum(s in ("LOST",) for s in statuses)),
        dropped_frames=int(sum(s == "DROPPED" for s in statuses)),
        new_maps=int(sum(s == "NEW_MAP" for s in statuses)),
        relocalized=int(sum(s == "RELOCALIZED" for s in statuses)),
        map_points=int(len(vo.map_points())),
        timing_ms_per_frame={k: 1000.0 * tm[k] / frames_timed for k in ("read", "depth", "frontend", "ba")},
        fps={
            "frontend": frames_timed / tm["frontend"] if tm["frontend"] > 0 else None,
            "total": frames_timed / max(tm["read"] + tm["depth"] + tm["frontend"] + tm["ba"], 1e-9),
        },
        wall_s=run.wall_s,
        ba={"runs": len(ba_log), "mean_final_px": float(np.mean([b["final_error"] for b in ba_log])) if ba_log else None},
        notes=run.notes[:50],
        dsnvo_version=__version__,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gt = run.ds.gt_trajectory()
    for w in caught:
        print(f"dsnvo: warning: {w.message}", file=sys.stderr)
        metrics.notes.append(str(w.message))
    if gt is not None and len(gt):
        _evaluate_into(metrics, gt, est, est_ba, kf_traj, n)
        from dsnvo.eval.plots import plot_trajectories

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                plot_trajectories(gt, {provider_label(cfg.depth.provider): aligned_for_plot(gt, est)},
                                  run_dir / "trajectory.png", title=f"{run.seq} {run_dir.name} (Sim(3) aligned)")
        except Exception as e:  # plotting never kills a finished run
            metrics.notes.append(f"plot failed: {e}")
    return metrics


def _evaluate_into(metrics: RunMetrics, gt: Trajectory, est: Trajectory, est_ba: Trajectory, kf_traj: Trajectory,
                   n: int) -> None:
    """The online, after-BA and keyframe evaluations into ``metrics``; an impossible one is a failed report."""
    from dsnvo.eval.metrics import evaluate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            metrics.eval = EvalReport.from_json(evaluate(gt, est, align="sim3", expected_frames=n))
            # the same evaluation of the all-frame trajectory after BA (trajectory_ba.*)
            metrics.eval_ba = EvalReport.from_json(evaluate(gt, est_ba, align="sim3", expected_frames=n))
            metrics.ate_se3 = associated_ate(gt, est, "se3")
            if len(kf_traj) >= 3:
                metrics.ate_keyframes = associated_ate(gt, kf_traj, "sim3")
        except DsnvoError as e:
            metrics.eval = EvalReport.impossible(str(e))


def format_run_summary(run_dir: Path, m: RunMetrics) -> str:
    """The few lines ``dsnvo run`` prints: tracking, ATE / scale / t_rel, after-BA ATE, output directory."""
    lines = [f"{m.sequence}: {m.frames} frames, {m.keyframes} keyframes, "
             f"tracked {100 * m.tracked_fraction:.1f}% (lost {m.lost_frames}, dropped {m.dropped_frames}, "
             f"new maps {m.new_maps}), front end {m.fps['frontend'] or 0:.1f} fps"]
    ev = m.eval
    if ev is not None and ev.ate:
        a = ev.ate
        flag = "  [FAILED: tracking lost, figures cover the tracked frames only]" if ev.failed else ""
        se3 = (m.ate_se3 or {}).get("rmse", float("nan"))
        lines.append(f"ATE (Sim3) rmse {a['rmse']:.4f} m, scale {a.get('scale', float('nan')):.4f}; "
                     f"ATE (SE3) rmse {se3:.4f} m{flag}")
        if ev.t_rel is not None:
            lines.append(f"t_rel {ev.t_rel:.3f} %  r_rel {ev.r_rel:.3f} deg/100m")
        b = m.eval_ba.ate if m.eval_ba is not None else None
        if b:
            lines.append(f"after BA (trajectory_ba, frames re-anchored on keyframes): ATE (Sim3) rmse {b['rmse']:.4f} m, "
                         f"scale {b.get('scale', float('nan')):.4f}")
    elif ev is not None and ev.error:
        lines.append(f"evaluation impossible: {ev.error}")
    lines.append(f"outputs: {run_dir}")
    return "\n".join(lines)
