"""Frames that waited for a two-view map get their pose once it is made (status RECOVERED)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from dsnvo.cli import main
from dsnvo.core.types import TrackStatus
from dsnvo.data.trajio import read_kitti_poses
from dsnvo.data.rundir import HeldRows


class _Writers:
    """Stands in for RunWriters: keeps the appended lines."""

    def __init__(self):
        self.lines = []

    def append(self, timestamp, T_w_c, row, sync=True):
        self.lines.append((row[0], row[2], T_w_c[0, 3]))


class _Res:
    def __init__(self, index, status, recovered=(), x=0.0):
        self.index, self.timestamp, self.status, self.is_keyframe = index, 0.1 * index, status, False
        self.T_w_c = np.eye(4)
        self.T_w_c[0, 3] = x
        self.recovered = list(recovered)


def _row(res):
    return [res.index, "", TrackStatus(res.status).name, 0]


def test_held_rows_wait_for_the_map_then_are_written_in_order_with_their_poses():
    w = _Writers()
    held = HeldRows(w)
    S = TrackStatus
    seq = [(_Res(0, S.INIT), 0), (_Res(1, S.INITIALIZING), 0), (_Res(2, S.INITIALIZING), 0)]
    assert [held.add(r, _row(r), f) for r, f in seq] == [1, 0, 0]
    # the map at frame 3 recovers frame 2 only: frame 1 is written with its placeholder
    T = np.eye(4)
    T[0, 3] = 7.0
    made = _Res(3, S.INIT, recovered=[(2, T, 40)])
    assert held.add(made, _row(made), None) == 3
    assert w.lines == [(0, "INIT", 0.0), (1, "INITIALIZING", 0.0), (2, "RECOVERED", 7.0), (3, "INIT", 0.0)]
    # an attempt restarted at frame 6: the frames before it can no longer be recovered
    for i in (4, 5):
        held.add(_Res(i, S.LOST), _row(_Res(i, S.LOST)), 3)
    assert len(w.lines) == 4
    held.add(_Res(6, S.LOST), _row(_Res(6, S.LOST)), 6)  # the new attempt's first frame: written
    assert [ln[0] for ln in w.lines] == [0, 1, 2, 3, 4, 5, 6]
    held.add(_Res(7, S.LOST), _row(_Res(7, S.LOST)), 6)
    assert held.flush() == 1 and w.lines[-1][:2] == (7, "LOST")


def _rows(run):
    return list(csv.DictReader(open(run / "frames.csv")))


def test_a_monocular_run_has_a_pose_for_every_frame(synth_root, tmp_path):
    """``--depth none`` on a synthetic street: the frames before the two-view map are RECOVERED
    (none INITIALIZING), their poses follow the ground truth like the tracked ones, and every other
    line is the run without recovery's, byte for byte."""
    root, names = synth_root
    seq = names[0]
    for name, extra in (("rec", []), ("norec", ["--set", "frontend.init_recover_poses=false"])):
        assert main(["run", "--seq", seq, "--data", str(root), "--depth", "none", "--no-ba", "--out", str(tmp_path),
                     "--name", name, "--quiet", *extra]) == 0
    rec, norec = _rows(tmp_path / seq / "rec"), _rows(tmp_path / seq / "norec")
    waited = [i for i, r in enumerate(norec) if r["status"] == "INITIALIZING"]
    assert waited, "the two-view initialisation took no frames: nothing to recover"
    assert [r["index"] for r in rec] == [r["index"] for r in norec] == [str(i) for i in range(len(rec))]
    assert all(rec[i]["status"] == "RECOVERED" for i in waited)
    assert not any(r["status"] == "INITIALIZING" for r in rec)
    keep = lambda rows: [{k: v for k, v in r.items() if not k.startswith("t_")} for j, r in enumerate(rows)
                         if j not in waited]
    assert keep(rec) == keep(norec)
    est = read_kitti_poses(tmp_path / seq / "rec" / "trajectory.kitti.txt").poses
    gt = read_kitti_poses(root / "poses" / f"{seq}.txt").poses[: len(est)]
    first = waited[-1] + 1  # the frame the map was made at
    scale = np.linalg.norm(est[first, :3, 3] - est[0, :3, 3]) / np.linalg.norm(gt[first, :3, 3] - gt[0, :3, 3])
    for i in waited:
        true = np.linalg.norm(gt[i, :3, 3] - gt[0, :3, 3])
        got = np.linalg.norm(est[i, :3, 3] - est[0, :3, 3]) / scale
        assert abs(got - true) < 0.05 * np.linalg.norm(gt[first, :3, 3] - gt[0, :3, 3]) + 0.01, (i, got, true)
    lines = (tmp_path / seq / "rec" / "trajectory.kitti.txt").read_text().splitlines()
    assert len(lines) == len(rec)


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def test_trajectory_after_ba_follows_each_keyframe_and_its_scale_corrections():
    """trajectory_ba: each keyframe (the map's first one included, which frames.csv does not flag)
    takes its BA pose; a frame keeps its online offsets from the keyframes around it, brought into
    each keyframe's final units (the corrections between the two outputs, from ``scale_height``,
    and those the keyframe took later), and blends the two anchorings by its position between them;
    after the last keyframe, or across an untracked frame, it follows one keyframe."""
    from scipy.spatial.transform import Rotation

    from dsnvo.core.types import Trajectory
    from dsnvo.data.rundir import reanchored_on_keyframes

    # online: 1 m per frame in the units of frames 0-2; the scale doubled at keyframe 3, whose
    # frame and the later ones were output in the new units (2 per metre)
    xs = [0.0, 1.0, 2.0, 3.0, 5.0, 7.0]
    est = Trajectory(np.arange(6) * 0.1, np.stack([_pose(x) for x in xs]))
    rows = [{"index": str(i), "keyframe": "1" if i == 3 else "0", "status": "GOOD",
             "scale_height": "2.000000" if i >= 3 else "1.000000"} for i in range(6)]
    kf_poses = {0: _pose(10.0), 3: _pose(14.0)}  # keyframe 0 moved by 10, keyframe 3 by 11
    out = reanchored_on_keyframes(est, rows, kf_poses)
    # frame 1: 11 from keyframe 0, 14 - 2 * 2 = 10 from keyframe 3 (its offset in the new units), a
    # third of the way from 0 to 3; frame 2: 12 from either; frames 4-5 follow keyframe 3 alone
    assert out.poses[:, 0, 3].tolist() == pytest.approx([10.0, 10.0 + 2 / 3, 12.0, 14.0, 16.0, 18.0])
    # keyframe 3 took a further 1.5 after its frame was output: its offsets are scaled by it too
    # (frame 1: 11 and 14 - 3 * 2 = 8, frame 2: 12 and 14 - 3 = 11, blended)
    later = reanchored_on_keyframes(est, rows, kf_poses, {3: 1.5})
    assert later.poses[:, 0, 3].tolist() == pytest.approx([10.0, 10.0, 34 / 3, 14.0, 17.0, 20.0])
    # without a scale change, the plain offsets
    plain_rows = [dict(r, scale_height="") for r in rows]
    plain = reanchored_on_keyframes(est, plain_rows, kf_poses)
    assert plain.poses[:, 0, 3].tolist() == pytest.approx([10.0, 11.0 + 1 / 3, 12.0 + 2 / 3, 14.0, 16.0, 18.0])
    # a rotation that BA gave keyframe 3 alone is taken up along the way, along the geodesic
    turned = _pose(14.0)
    turned[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    rot = reanchored_on_keyframes(est, rows, {0: _pose(10.0), 3: turned})
    angles = [np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude()) for T in rot.poses]
    assert angles == pytest.approx([0.0, 10.0, 20.0, 30.0, 30.0, 30.0])
    # a frame lost between the keyframes: no blend across it, each frame follows keyframe 0
    lost = [dict(r, status="LOST") if r["index"] == "2" else r for r in rows]
    cut = reanchored_on_keyframes(est, lost, kf_poses)
    assert cut.poses[:3, 0, 3].tolist() == pytest.approx([10.0, 11.0, 12.0])


def test_trajectory_after_ba_anchors_frames_on_the_keyframe_pose_they_were_tracked_against():
    """A keyframe's own BA moves it before the next frame is tracked: the frames after it are tracked
    against that pose, so their offsets are taken from it (``kf_tracked``: the step from the output
    pose, in the camera-height scale of both), not from the keyframe's online pose, and a frame where
    the map put it stays there when no later BA moves the keyframe. Rows rewritten into a settled
    scale bring the step into it."""
    from dsnvo.core.types import Trajectory
    from dsnvo.data.rundir import reanchored_on_keyframes

    # keyframe 0 output at x = 0, moved to 0.5 by its own BA; frames 1-3 tracked 1 m apart from there;
    # keyframe 4 (x = 4.5 online) is not moved by any BA
    xs = [0.0, 1.5, 2.5, 3.5, 4.5, 5.5]
    est = Trajectory(np.arange(6) * 0.1, np.stack([_pose(x) for x in xs]))
    rows = [{"index": str(i), "keyframe": "1" if i == 4 else "0", "status": "GOOD", "scale_height": ""}
            for i in range(6)]
    kf_poses = {0: _pose(0.5), 4: _pose(4.5)}
    step = (_pose(0.5), 1.0)  # keyframe 0's BA step from its output pose, in scale 1
    tracked = reanchored_on_keyframes(est, rows, kf_poses, kf_tracked={0: step})
    assert tracked.poses[:, 0, 3].tolist() == pytest.approx([0.5, 1.5, 2.5, 3.5, 4.5, 5.5])
    # from the online pose instead, the frames near keyframe 0 take its BA step a second time
    online = reanchored_on_keyframes(est, rows, kf_poses)
    assert online.poses[1, 0, 3] == pytest.approx(0.75 * 2.0 + 0.25 * 1.5)
    # a later BA that moves keyframe 0 by another metre moves the frames anchored on it with it
    moved = reanchored_on_keyframes(est, rows, {0: _pose(1.5), 4: _pose(4.5)}, kf_tracked={0: step})
    assert moved.poses[1:4, 0, 3].tolist() == pytest.approx([0.75 * 2.5 + 0.25 * 1.5, 0.5 * 3.5 + 0.5 * 2.5,
                                                             0.25 * 4.5 + 0.75 * 3.5])
    # the same run whose scale settled at 2 after the step was recorded: every row was rewritten in
    # the settled units (positions doubled, scale_height 2), the step was recorded in scale 1
    settled = Trajectory(est.timestamps, np.stack([_pose(2 * x) for x in xs]))
    rows2 = [dict(r, scale_height="2.000000") for r in rows]
    out = reanchored_on_keyframes(settled, rows2, {0: _pose(1.0), 4: _pose(9.0)}, kf_tracked={0: step})
    assert out.poses[:, 0, 3].tolist() == pytest.approx([1.0, 3.0, 5.0, 7.0, 9.0, 11.0])
