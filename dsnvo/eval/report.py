"""File-level evaluation behind ``dsnvo eval``: read, evaluate, plot, write JSON, format.

Library function :func:`evaluate_files` (typed, returns a dict), text
formatter :func:`format_report`; the CLI handler only calls these two.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from dsnvo.core.errors import EvalError
from dsnvo.core.fileio import atomic_write_text
from dsnvo.core.types import Trajectory

#: KITTI odometry frame period in seconds (10 Hz), used when a KITTI pose
#: file comes without times.txt.
KITTI_DT = 0.1


def _read(path, fmt: str, times=None) -> Trajectory:
    from dsnvo.data.trajio import read_kitti_poses, read_tum

    if fmt == "kitti":
        traj = read_kitti_poses(path)
        if times is not None:
            ts = _read_times(times)
            if len(ts) < len(traj):
                raise EvalError(f"{times}: {len(ts)} timestamps for {len(traj)} poses in {path}")
            ts = ts[: len(traj)]
        else:
            ts = np.arange(len(traj)) * KITTI_DT
        return Trajectory(ts, traj.poses, traj.keyframe, traj.status)
    if fmt == "tum":
        return read_tum(path)
    raise EvalError(f"unknown trajectory format {fmt!r} (kitti or tum)")


def _read_times(path) -> np.ndarray:
    from dsnvo.core.errors import file_error

    p = Path(path)
    try:
        rows = p.read_text().split()
    except OSError as exc:
        raise file_error(p, f"cannot read times file: {exc.strerror}") from None
    try:
        return np.array([float(x) for x in rows])
    except ValueError:
        raise file_error(p, "times file must hold one number (seconds) per line") from None


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def write_json_atomic(obj, path) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically (temporary file in the same folder + ``os.replace``)."""
    out = Path(path)
    atomic_write_text(out, json.dumps(_jsonable(obj), indent=2) + "\n")
    return out


def evaluate_files(
    gt_path,
    est_path,
    fmt: str = "kitti",
    align: str = "sim3",
    plot=None,
    json_out=None,
    times=None,
) -> dict:
    """Evaluate an estimated trajectory file against a ground-truth file.

    ``fmt``: ``kitti`` (3x4 row-major per line; timestamps = frame index *
    0.1 s for both files, or the seconds of ``times`` — a KITTI times.txt —
    when given) or ``tum`` (timestamp tx ty tz qx qy qz qw). Poses are
    associated by timestamp and evaluated with
    :func:`dsnvo.eval.metrics.evaluate` (``align`` sim3 for monocular runs,
    se3 otherwise). ``plot``: PNG/PDF path for the top-down trajectory plot
    (estimate aligned the same way). ``json_out``: metrics JSON, written
    atomically. Returns the metrics dict plus ``gt``, ``est``, ``format``,
    ``plot`` and ``json`` paths.
    """
    from .metrics import align_trajectory, associate, evaluate

    gt = _read(gt_path, fmt, times)
    est = _read(est_path, fmt, times)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        res = evaluate(gt, est, align=align)  # type: ignore[arg-type]
    res.update(gt=str(gt_path), est=str(est_path), format=fmt, plot=None, json=None)
    if plot:
        from .plots import plot_trajectories

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # already reported by evaluate()
            g, e = associate(gt, est)
        ea, _ = align_trajectory(g, e, align)  # type: ignore[arg-type]
        name = Path(est_path).stem + (f" ({align} aligned)" if align != "none" else "")
        res["plot"] = str(plot_trajectories(gt, {name: ea}, plot, title=Path(gt_path).name))
    if json_out:
        res["json"] = str(json_out)
        write_json_atomic(res, json_out)
    return res


def format_report(result: dict) -> str:
    """Human-readable summary of an :func:`evaluate_files` / :func:`evaluate` result."""
    a, r, k = result["ate"], result["rpe"], result["kitti"]
    sd = result["scale_drift"]
    lines = []
    if "gt" in result:
        lines += [f"ground truth : {result['gt']}", f"estimate     : {result['est']}"]
    lines.append(
        f"poses        : {result['n_matched']} matched (ground truth {result['n_gt']}, estimate {result['n_est']}); "
        f"tracked {100 * result['tracked_fraction']:.1f}%" + ("  ** FAILED **" if result["failed"] else "")
    )
    ate_label = f"ATE ({result['align']})"
    lines.append(
        f"{ate_label:<13}: rmse {a['rmse']:.6f} m  mean {a['mean']:.6f} m  median {a['median']:.6f} m  "
        f"max {a['max']:.6f} m"
    )
    du = "frame" if r["unit"] == "frames" else "m"
    rpe_label = f"RPE ({r['delta']:g} {du})"
    lines.append(
        f"{rpe_label:<13}: trans rmse {r['trans_rmse']:.6f} m  mean {r['trans_mean']:.6f} m; "
        f"rot rmse {r['rot_rmse_deg']:.6f} deg  mean {r['rot_mean_deg']:.6f} deg"
    )
    lines.append(
        f"KITTI        : t_rel {k['t_rel']:.4f} %  r_rel {k['r_rel']:.4f} deg/100m  "
        f"({k['n_segments']} segments, lengths {', '.join(f'{x:g}' for x in k['lengths_used'])} m)"
    )
    pw = [s for _, s in sd["per_window"]]
    span = f"; per {sd['window_m']:g} m window {min(pw):.4f}..{max(pw):.4f}" if pw else ""
    lines.append(f"scale        : {result['scale']:.6f} (Sim(3) factor applied to the estimate){span}")
    for n in result.get("notes", []):
        lines.append(f"note         : {n}")
    if result.get("plot"):
        lines.append(f"plot         : {result['plot']}")
    if result.get("json"):
        lines.append(f"json         : {result['json']}")
    return "\n".join(lines)
