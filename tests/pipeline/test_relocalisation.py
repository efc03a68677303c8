"""A forced tracking loss, end to end through ``dsnvo run``: black frames, then a jump back along
the street; the front end must come back RELOCALIZED against its map (no new map) at the right pose."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np

from dsnvo.cli import main

BLACK = (18, 19)  # sensor drop-out: all-black left and right images (poses stay valid)
JUMP_TO = 5  # frame 20 shows the street at original frame 5: 15 m behind where the camera was heading


def _spliced_copy(root, name, dst, jump_to=JUMP_TO):
    """The 40-frame straight sequence re-cut: frames 0-19 as recorded (18, 19 black), then
    frames 20-39 are original frames ``jump_to`` ... (images, depth and ground-truth poses alike)."""
    src = root / "sequences" / name
    seq = dst / "sequences" / name
    shutil.copytree(src, seq)
    order = list(range(20)) + list(range(jump_to, jump_to + 20))
    for sub in ("image_0", "image_1", "depth_0"):
        for k, o in enumerate(order):
            shutil.copyfile(src / sub / f"{o:06d}.png", seq / sub / f"{k:06d}.png")
    for k in BLACK:
        for sub in ("image_0", "image_1"):
            p = seq / sub / f"{k:06d}.png"
            cv2.imwrite(str(p), np.zeros_like(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)))
    (dst / "poses").mkdir()
    gt = np.loadtxt(root / "poses" / f"{name}.txt")[order]
    np.savetxt(dst / "poses" / f"{name}.txt", gt)
    return gt


def _run(data, out, name):
    # a 20 px grid at 480x144 (as the compare tests): the default 30 px grid leaves ~35 features
    # and every frame WEAK at this size. (With depth there are no standby two-view maps by default,
    # frontend.standby_with_depth: one would replace the map before the drop-out, and its keyframes
    # could not relocalise a jump back to frame 5.)
    assert main(["run", "--seq", name, "--data", str(data), "--depth", "gt", "--out", str(out), "--quiet",
                 "--set", "frontend.grid_size=20"]) == 0
    rd = out / name / "gt-ba-s0"
    status = [r.split(",")[2] for r in (rd / "frames.csv").read_text().splitlines()[1:]]
    est = np.loadtxt(rd / "trajectory.kitti.txt")
    return status, json.loads((rd / "metrics.json").read_text()), est


def test_two_black_frames_keep_the_map_and_tracking_resumes(synth_root, tmp_path):
    """No jump: the constant-velocity pose after the drop-out is right, so tracking resumes on the
    same map. (Were each black frame's 6 relocalisation attempts counted as failed matches of every map
    point, two black frames would delete the young points and the next frame would start a
    new map.)"""
    root, names = synth_root
    name = names[0]
    gt = _spliced_copy(root, name, tmp_path / "data", jump_to=20)
    status, m, est = _run(tmp_path / "data", tmp_path / "out", name)
    err = np.linalg.norm(est[:, [3, 7, 11]] - gt[:, [3, 7, 11]], axis=1)
    print(f"two black frames: statuses {status[17:23]}, new maps {m['new_maps']}, position error {err[20]:.3f} m "
          f"at 20, max {err.max():.3f} m")
    assert [status[k] for k in BLACK] == ["LOST", "LOST"]
    assert m["new_maps"] == 0, status[15:25]
    assert all(s in ("GOOD", "WEAK", "INIT") for i, s in enumerate(status) if i not in BLACK), status
    # measured at de806b1 + the fix: 0 new maps, max position error 0.285 m over the run; bound 2x
    assert err.max() <= 2 * 0.285, err


def test_black_frames_then_a_jump_back_relocalise_against_the_map(synth_root, tmp_path):
    """Scanned at de806b1 + the fix on this sequence (black 18, 19; frame 20 = original frame J):
    J = 4..7 come back RELOCALIZED within 0.02 m; J = 8 is tracked WEAK at a pose 4 m off (a false
    track: neither LOST nor relocalised) and J = 3 starts a new map 13 m off. J = 5 sits inside
    the band; a change that moves it out fails here and should be looked at, not re-tuned."""
    root, names = synth_root
    name = names[0]
    gt = _spliced_copy(root, name, tmp_path / "data")
    status, m, est = _run(tmp_path / "data", tmp_path / "out", name)
    assert len(status) == 40
    assert [status[k] for k in BLACK] == ["LOST", "LOST"]  # the map is kept through the drop-out
    assert status[20] == "RELOCALIZED", status[15:25]
    assert m["new_maps"] == 0 and m["relocalized"] == 1, (m["new_maps"], m["relocalized"])
    assert all(s in ("GOOD", "WEAK") for s in status[21:]), status[21:]
    err = np.linalg.norm(est[:, [3, 7, 11]] - gt[:, [3, 7, 11]], axis=1)
    print(f"relocalisation: position error {err[19]:.3f} m at 19, {err[20]:.3f} m at 20, max {err[20:].max():.3f} m "
          f"over 20-39; ATE SE3 {m['ate_se3']['rmse']:.3f} m, Sim3 {m['eval']['ate']['rmse']:.3f} m")
    # Measured at de806b1 + the reprojector fix (idle machine): position error 0.021 m at frame 19
    # (coasted), 0.014 m at the relocalised frame 20 (15 m from the constant-velocity prediction),
    # at most 0.128 m over frames 20-39 (at the last frame; 0.058 m before it); ATE SE3 of the run
    # 0.032 m. Bounds: 2x each (the jump is 15 m: a failed relocalisation is off by metres).
    assert err[20] <= 2 * 0.014, err[18:23]
    assert err[20:].max() <= 2 * 0.128, err[20:]
    assert m["ate_se3"]["rmse"] <= 2 * 0.032, m["ate_se3"]
