"""Run-directory I/O: the append-only per-frame outputs, truncation on resume, readers, the map.

Layout of ``OUT/<seq>/<run-name>/``: see :mod:`dsnvo.pipeline`.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from dsnvo.core.errors import DataError
from dsnvo.core.fileio import atomic_write_text
from dsnvo.core.types import TrackStatus, Trajectory

#: Columns of ``frames.csv`` (times in seconds).
#: ``scale_height``: the camera-height scale correction applied so far (1 = none or off)
FRAME_FIELDS = ["index", "timestamp", "status", "n_tracked", "keyframe", "t_read", "t_depth", "t_frontend", "t_ba",
                "scale_height"]


class RunWriters:
    """Append-only outputs of a running sequence (``trajectory.kitti.txt``, ``trajectory.tum.txt``,
    ``frames.csv``); each line is flushed to disk.

    Parameters
    ----------
    run_dir : Path
        The run directory.
    truncate_to : int or None
        Rows already written by the interrupted run being resumed: every file is cut back to
        that many complete lines (plus the csv header); None or 0 starts them empty.
    """

    def __init__(self, run_dir: Path, truncate_to: int | None):
        from dsnvo.data.trajio import TrajectoryAppender

        self.paths = {
            "kitti": run_dir / "trajectory.kitti.txt",
            "tum": run_dir / "trajectory.tum.txt",
            "csv": run_dir / "frames.csv",
        }
        for key, p in self.paths.items():
            keep = truncate_to if truncate_to is not None else 0
            truncate_lines(p, keep + (1 if key == "csv" else 0))
        self.kitti = TrajectoryAppender(self.paths["kitti"], "kitti", append=True)
        self.tum = TrajectoryAppender(self.paths["tum"], "tum", append=True)
        new_csv = not self.paths["csv"].exists() or self.paths["csv"].stat().st_size == 0
        self.csv_f = open(self.paths["csv"], "a", newline="")
        self.csv = csv.writer(self.csv_f)
        if new_csv:
            self.csv.writerow(FRAME_FIELDS)
            self.csv_f.flush()

    def append(self, timestamp: float, T_w_c: np.ndarray, row: list, sync: bool = True) -> None:
        """Append one frame: its pose ``T_w_c`` (4x4, camera to world) and its ``frames.csv`` row.

        Every line is flushed (a killed run keeps it); ``sync`` also fsyncs the three files
        (a machine crash keeps it too; 3 ms per frame, so the run does it at keyframes)."""
        self.kitti.append(timestamp, T_w_c, sync)
        self.tum.append(timestamp, T_w_c, sync)
        self.csv.writerow(row)
        self.csv_f.flush()
        if sync:
            os.fsync(self.csv_f.fileno())

    def close(self) -> None:
        """Close every file."""
        self.kitti.close()
        self.tum.close()
        self.csv_f.close()


#: statuses of a frame whose pose a two-view map made later may recover
_AWAITING = (TrackStatus.INITIALIZING, TrackStatus.LOST)
_INDEX, _STATUS, _N_TRACKED, _SCALE = (FRAME_FIELDS.index(k) for k in ("index", "status", "n_tracked", "scale_height"))


class HeldRows:
    """The per-frame lines of frames awaiting a two-view map, held back until their pose is known.

    While the front end waits for a two-view initialisation (``recoverable_from``: the
    attempt's first frame), its INITIALIZING / LOST frames have no pose yet; once the map is
    made, :attr:`~dsnvo.frontend.base.FrameResult.recovered` gives theirs (status RECOVERED).
    Their lines are held and written then, in frame order, or as soon as they can no longer be
    recovered (the attempt restarted after them, or was given up); at most
    ``frontend.init_max_frames`` lines wait. While the camera-height scale has not settled
    (``hold``) every line waits, at most ``frontend.height_hold_frames``, and takes the pose the
    settled scale gives it (:attr:`~dsnvo.frontend.base.FrameResult.rescaled`). Every other line
    is written at once.
    """

    def __init__(self, writers: RunWriters):
        self.writers = writers
        self.rows: list[list] = []  # [timestamp, T_w_c, csv row]

    def add(self, res, row: list, recoverable_from: int | None, hold: bool = False) -> int:
        """Write (or hold) the line ``row`` of the result ``res``; the number of lines written.
        ``hold``: the front end's scale is not settled yet (``scale_pending``): every line waits
        for :attr:`~dsnvo.frontend.base.FrameResult.rescaled`."""
        got = {int(i): (T, n) for i, T, n in getattr(res, "recovered", None) or []}
        scaled = {int(i): (T, s) for i, T, s in getattr(res, "rescaled", None) or []}
        for r in self.rows:
            if r[2][_INDEX] in got:
                T, n = got[r[2][_INDEX]]
                r[1], r[2][_STATUS], r[2][_N_TRACKED] = T, TrackStatus.RECOVERED.name, n
            if r[2][_INDEX] in scaled:
                T, sc = scaled[r[2][_INDEX]]
                r[1], r[2][_SCALE] = T, f"{sc:.6f}"
        if hold:
            self.rows.append([res.timestamp, res.T_w_c.copy(), row])
            return 0
        waiting = recoverable_from is not None and res.status in _AWAITING and res.index > recoverable_from
        written = self._write_until(recoverable_from if waiting else None)
        if waiting:
            self.rows.append([res.timestamp, res.T_w_c.copy(), row])
            return written
        self.writers.append(res.timestamp, res.T_w_c, row, sync=res.is_keyframe)
        return written + 1

    def _write_until(self, keep_after: int | None) -> int:
        """Write the held lines of frames up to ``keep_after`` (None: all); the number written."""
        n = 0
        while self.rows and (keep_after is None or self.rows[0][2][_INDEX] <= keep_after):
            ts, T, row = self.rows.pop(0)
            self.writers.append(ts, T, row, sync=False)
            n += 1
        return n

    def flush(self) -> int:
        """Write every held line as it is (the run ends); the number written."""
        return self._write_until(None)


def truncate_lines(path: Path, n_lines: int) -> None:
    """Keep the first ``n_lines`` complete lines of ``path`` (drops a torn last line)."""
    if not path.exists():
        return
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    complete = lines[:-1]  # everything after the last newline is a torn write
    keep = b"".join(l + b"\n" for l in complete[:n_lines])
    if keep != data:
        with open(path, "wb") as f:
            f.write(keep)
            f.flush()
            os.fsync(f.fileno())


def read_run_trajectory(run_dir: Path) -> tuple[Trajectory, list[dict]]:
    """All-frame trajectory of a run directory.

    Returns
    -------
    est : Trajectory
        Poses of ``trajectory.kitti.txt`` with the timestamps, statuses and keyframe flags of ``frames.csv``.
    rows : list of dict
        The ``frames.csv`` rows (strings, columns :data:`FRAME_FIELDS`).
    """
    from dsnvo.data.trajio import read_kitti_poses

    with open(run_dir / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    est = read_kitti_poses(run_dir / "trajectory.kitti.txt", timestamps=np.array([float(r["timestamp"]) for r in rows]))
    est.status = np.array([int(TrackStatus[r["status"]]) for r in rows], np.int8)
    est.keyframe = np.array([r["keyframe"] == "1" for r in rows])
    return est, rows


def keyframe_trajectory(rows: list[dict], kf_poses: dict) -> Trajectory:
    """Keyframe poses after BA (``{frame index: T_w_c}``) as a trajectory with the frames' timestamps."""
    kf_idx = sorted(kf_poses)
    ts_by_index = {int(r["index"]): float(r["timestamp"]) for r in rows}
    return Trajectory(np.array([ts_by_index.get(i, i * 0.1) for i in kf_idx]),
                      np.stack([kf_poses[i] for i in kf_idx]) if kf_idx else np.zeros((0, 4, 4)),
                      keyframe=np.ones(len(kf_idx), bool))


def reanchored_on_keyframes(est: Trajectory, rows: list[dict], kf_poses: dict,
                            kf_scales: dict | None = None, kf_tracked: dict | None = None) -> Trajectory:
    """The all-frame trajectory after bundle adjustment.

    A keyframe of ``kf_poses`` takes its BA pose (a map's first keyframe too, which
    ``frames.csv`` does not flag, as the map was made at a later frame). A frame keeps its
    online pose relative to the keyframes around it and follows their BA poses: anchored on
    keyframe ``k``, ``T_i^k = T_k_ba S T_k_online^-1 T_i``, where ``S`` scales the offset's
    translation into the keyframe's final units: ``kf_scales[k]`` (the scale corrections the
    keyframe took after its frame was output; 1 when absent) times ``scale_height`` of the
    keyframe's row over that of frame ``i``'s (the corrections made between the two outputs).
    Between two keyframes ``a`` and ``b`` of one stretch of tracked frames, the pose blends
    ``T_i^a`` into ``T_i^b`` by the frame's position between them (positions linearly,
    rotations along the geodesic), so that the trajectory has no step at ``b`` where BA moved
    ``b`` otherwise than ``a``. Frames after the last keyframe, or between two keyframes with
    an untracked frame between them, follow ``a`` alone; frames before the first keyframe are
    unchanged. ``kf_tracked`` (frame index -> ``(D, s)``): the step ``D = T_a_online^-1 T_a_tracked``
    from keyframe ``a``'s output pose to the pose the frames after it were tracked against (its pose
    after its own BA), in the camera-height scale ``s``; ``T_a_online D`` (``D``'s translation brought
    into the units ``a``'s row was output in, ``scale_height / s``: the frames held until the scale
    settled were written rescaled) replaces ``T_a_online`` in their anchoring on ``a``. ``b`` is
    anchored on its output pose, which the frames before it were tracked with.
    """
    import dataclasses

    from dsnvo.core.lie import inverse_matrix, so3_exp, so3_log

    kf_scales, kf_tracked = kf_scales or {}, kf_tracked or {}
    online = np.array(est.poses, dtype=float)
    poses = online.copy()
    index = [int(r["index"]) for r in rows]
    tracked = [TrackStatus[r["status"]].tracked for r in rows]
    units = [float(r.get("scale_height") or 1.0) for r in rows]  # the height scale each frame was output in
    kf_rows = [k for k, i in enumerate(index) if i in kf_poses]
    kf_inv = {at: inverse_matrix(online[at]) for at in kf_rows}  # T_kf_online^-1, once per keyframe
    ref_inv = dict(kf_inv)
    for at in kf_rows:
        if index[at] in kf_tracked:
            D, s = kf_tracked[index[at]]
            D = np.array(D, dtype=float)
            D[:3, 3] *= units[at] / float(s)
            ref_inv[at] = inverse_matrix(online[at] @ D)

    def anchored(k: int, at: int, after: bool = False) -> np.ndarray:
        i = index[at]
        rel = (ref_inv[at] if after and k != at else kf_inv[at]) @ online[k]
        rel[:3, 3] *= float(kf_scales.get(i, 1.0)) * units[at] / units[k]
        return kf_poses[i] @ rel

    for j, a in enumerate(kf_rows):
        end = kf_rows[j + 1] if j + 1 < len(kf_rows) else len(rows)
        # no blend after the last keyframe, nor across a map lost and made anew
        b = end if end < len(rows) and all(tracked[a + 1:end]) else None
        for k in range(a, end):
            Ta = anchored(k, a, after=True)
            if b is None or k == a:
                poses[k] = Ta
                continue
            w = (k - a) / (b - a)
            Tb = anchored(k, b)
            out = np.eye(4)
            out[:3, 3] = (1 - w) * Ta[:3, 3] + w * Tb[:3, 3]
            out[:3, :3] = Ta[:3, :3] @ so3_exp(w * so3_log(Ta[:3, :3].T @ Tb[:3, :3]))
            poses[k] = out
    return dataclasses.replace(est, poses=poses)


def write_trajectory_pair(run_dir: Path, stem: str, traj: Trajectory) -> None:
    """``<stem>.kitti.txt`` and ``<stem>.tum.txt`` of ``traj`` in ``run_dir``."""
    from dsnvo.data.trajio import write_kitti_poses, write_tum

    write_kitti_poses(run_dir / f"{stem}.kitti.txt", traj)
    write_tum(run_dir / f"{stem}.tum.txt", traj)


def write_map(path: Path, points: np.ndarray) -> None:
    """Binary PLY of the map points ``(N, 3)`` (Open3D); an empty map is a valid empty PLY."""
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:  # Open3D refuses to write an empty cloud; an empty map is still a valid PLY
        atomic_write_text(path, "ply\nformat ascii 1.0\nelement vertex 0\nproperty double x\n"
                                "property double y\nproperty double z\nend_header\n")
        return
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    tmp = path.with_name(path.stem + ".tmp.ply")
    if not o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False):
        raise DataError(f"{path}: Open3D could not write the map")
    os.replace(tmp, path)
