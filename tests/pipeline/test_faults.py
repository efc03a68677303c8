"""The fault suite, through the real CLI: each row of the fault table in docs/reliability.md."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from dsnvo.cli import main
from dsnvo.data import synthetic


@pytest.fixture()
def seq_copy(synth_root, tmp_path):
    """A private copy of a 40-frame synthetic sequence that a test may damage."""
    root, names = synth_root
    name = names[0]
    dst = tmp_path / "root"
    shutil.copytree(root / "sequences" / name, dst / "sequences" / name)
    (dst / "poses").mkdir()
    shutil.copy(root / "poses" / f"{name}.txt", dst / "poses" / f"{name}.txt")
    return dst, name


def _run(capsys, root, name, *extra, depth="gt", out=None):
    out = out or (Path(root) / "out")
    code = main(["run", "--seq", name, "--data", str(root), "--depth", depth, "--out", str(out), "--quiet", *extra])
    cap = capsys.readouterr()
    return code, cap.out, cap.err, out / name


def _metrics(run_dir: Path, depth="gt") -> dict:
    return json.loads((run_dir / f"{depth}-ba-s0" / "metrics.json").read_text())


def test_corrupt_png_and_missing_frame_are_dropped_and_counted(capsys, seq_copy):
    root, name = seq_copy
    img = root / "sequences" / name / "image_0"
    (img / "000012.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (img / "000020.png").unlink()
    code, out, err, rd = _run(capsys, root, name)
    assert code == 0, err
    m = _metrics(rd)
    assert m["frames"] == 40 and m["dropped_frames"] == 2
    assert any("frame 12 dropped" in n for n in m["notes"]) and any("frame 20 dropped" in n for n in m["notes"])
    rows = (rd / "gt-ba-s0" / "frames.csv").read_text().splitlines()
    assert rows[13].split(",")[2] == "DROPPED" and rows[21].split(",")[2] == "DROPPED"


@pytest.mark.parametrize("damage", ["empty_dir", "missing_dir", "empty_times"])
def test_unreadable_sequence_is_one_line_error_naming_the_path(capsys, seq_copy, damage):
    root, name = seq_copy
    seq = root / "sequences" / name
    if damage == "empty_dir":
        for p in (seq / "image_0").iterdir():
            p.unlink()
        named = seq / "image_0"
    elif damage == "missing_dir":
        shutil.rmtree(seq / "image_0")
        named = seq / "image_0"
    else:
        (seq / "times.txt").write_text("")
        named = seq / "times.txt"
    code, out, err, _ = _run(capsys, root, name)
    assert code == 3
    assert err.count("\n") == 1 and str(named) in err and "Traceback" not in err


def test_bad_calib_and_bad_pose_row_name_file_and_line(capsys, seq_copy):
    root, name = seq_copy
    calib = root / "sequences" / name / "calib.txt"
    lines = calib.read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:-1])
    calib.write_text("\n".join(lines) + "\n")
    code, out, err, _ = _run(capsys, root, name)
    assert code == 3 and f"{calib}:2" in err
    calib.write_text("\n".join(l for l in lines[:1] + [l for l in lines[1:]]) + "\n")


def test_bad_pose_row_names_file_and_line(capsys, seq_copy):
    root, name = seq_copy
    poses = root / "poses" / f"{name}.txt"
    rows = poses.read_text().splitlines()
    rows[6] = " ".join(rows[6].split()[:11])
    poses.write_text("\n".join(rows) + "\n")
    code, out, err, _ = _run(capsys, root, name)
    assert code == 3 and f"{poses}:7" in err and err.count("\n") == 1


def test_fewer_poses_than_frames_evaluates_the_overlap_with_a_warning(capsys, seq_copy):
    root, name = seq_copy
    poses = root / "poses" / f"{name}.txt"
    poses.write_text("\n".join(poses.read_text().splitlines()[:30]) + "\n")
    code, out, err, rd = _run(capsys, root, name)
    assert code == 0
    m = _metrics(rd)
    assert m["eval"]["n_gt"] == 30 and m["eval"]["n_matched"] <= 30
    assert "warning" in err and any("30" in n for n in m["notes"] + m["eval"]["notes"])


def test_left_right_size_mismatch_fails_stereo_but_not_mono(capsys, seq_copy):
    root, name = seq_copy
    right = root / "sequences" / name / "image_1" / "000000.png"
    img = cv2.imread(str(right), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(right), img[:-8])
    code, out, err, _ = _run(capsys, root, name, depth="stereo")
    assert code in (3, 4) and "000000.png" in err and err.count("\n") == 1
    code, out, err, rd = _run(capsys, root, name, "--frames", "0:10", depth="gt")
    assert code == 0, err


def _depth_folder(tmp_path, seq_dir: Path, fn) -> Path:
    d = tmp_path / "depthmaps"
    d.mkdir()
    from dsnvo.data.kitti_depth import read_depth_png

    for p in sorted((seq_dir / "depth_0").glob("*.png")):
        np.save(d / (p.stem + ".npy"), fn(read_depth_png(p).depth.astype(np.float32), int(p.stem)))
    return d


def test_invalid_depth_pixels_are_ignored(capsys, seq_copy, tmp_path):
    root, name = seq_copy
    rng = np.random.default_rng(0)

    def damage(d, i):
        d = d.copy()
        m = rng.random(d.shape)
        d[m < 0.05] = np.nan
        d[(m >= 0.05) & (m < 0.08)] = np.inf
        d[(m >= 0.08) & (m < 0.12)] = -3.0
        d[(m >= 0.12) & (m < 0.2)] = 0.0
        return d

    folder = _depth_folder(tmp_path, root / "sequences" / name, damage)
    code, out, err, rd = _run(capsys, root, name, "--frames", "0:25", depth=f"folder:{folder}")
    assert code == 0, err
    m = json.loads(next(rd.glob("folder-*/metrics.json")).read_text())
    assert m["frames"] == 25 and np.isfinite(np.loadtxt(next(rd.glob("folder-*/trajectory.kitti.txt")))).all()


@pytest.mark.parametrize("kind", ["millimetres", "inverse", "wrong_size"])
def test_depth_in_wrong_units_or_size_is_reported(capsys, seq_copy, tmp_path, kind):
    root, name = seq_copy
    fns = {
        "millimetres": lambda d, i: d * 1000.0,
        "inverse": lambda d, i: np.where(d > 0, 1.0 / np.maximum(d, 1e-6), 0.0),
        "wrong_size": lambda d, i: d[::2, ::2],
    }
    folder = _depth_folder(tmp_path, root / "sequences" / name, fns[kind])
    code, out, err, _ = _run(capsys, root, name, "--frames", "0:5", depth=f"folder:{folder}")
    assert code == 4 and err.count("\n") == 1
    assert "folder" in err
    if kind == "millimetres":
        assert "millimetre" in err
    if kind == "inverse":
        assert "inverse" in err


def test_duplicated_timestamps_warn_and_run(capsys, seq_copy):
    root, name = seq_copy
    times = root / "sequences" / name / "times.txt"
    t = times.read_text().splitlines()
    t[10] = t[9]
    times.write_text("\n".join(t) + "\n")
    code, out, err, rd = _run(capsys, root, name, "--frames", "0:20")
    assert code == 0 and "warning" in err and "times.txt" in err


def test_corrupt_checkpoint_and_torchscript_are_clear_errors(capsys, seq_copy, tmp_path):
    root, name = seq_copy
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    for spec in (f"dsn:{bad}", f"torchscript:{bad}"):
        code, out, err, _ = _run(capsys, root, name, "--frames", "0:3", depth=spec)
        assert code == 4 and str(bad) in err and err.count("\n") == 1


def test_photometric_faults_and_dropped_run_keep_the_trajectory_going(capsys, tmp_path):
    """Black frames, +-2 stop exposure jumps and 5 dropped frames in a row: weak/lost, then recovered."""
    faults = synthetic.PhotometricFaults(exposure_jumps=[(12, 2.0), (24, -2.0)], black_frames=[18])
    cfg = replace(synthetic.PRESETS["sim00"], n_frames=45, width=480, height=144, seed=21, photometric=faults)
    root = tmp_path / "root"
    seq = synthetic.synthesize_sequence(cfg, root)
    for i in range(30, 35):
        (seq / "image_0" / f"{i:06d}.png").unlink()
    code, out, err, rd = _run(capsys, root, seq.name)
    assert code == 0, err
    m = _metrics(rd)
    assert m["frames"] == 45 and m["dropped_frames"] == 5
    rows = [r.split(",") for r in (rd / "gt-ba-s0" / "frames.csv").read_text().splitlines()[1:]]
    status = [r[2] for r in rows]
    assert status[18] in ("WEAK", "LOST", "NEW_MAP", "RELOCALIZED")
    assert all(s == "DROPPED" for s in status[30:35])
    # Tracking is back after the faults: the last frames are tracked again.
    assert all(s in ("GOOD", "WEAK", "RELOCALIZED", "NEW_MAP", "INIT") for s in status[-5:])
    est = np.loadtxt(rd / "gt-ba-s0" / "trajectory.kitti.txt")
    assert est.shape == (45, 12) and np.isfinite(est).all()
