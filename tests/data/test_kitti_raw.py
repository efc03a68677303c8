"""KITTI raw reader: the GPS/IMU -> camera chain on hand-computed motions, LiDAR projection,
partial drives, the drive names, and the real drive 0009 against pykitti and against the
same frames read as an Odometry tree."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from dsnvo.core.errors import DataError
from dsnvo.data.kitti_raw import (EARTH_RADIUS, KittiRaw, oxts_poses, project_lidar, read_raw_timestamps,
                                  resolve_raw_drive)

DATE = "2011_09_26"
DRIVE = f"{DATE}_drive_0009_sync"
# KITTI's velodyne -> camera axes (x forward, y left, z up -> x right, y down, z forward), no offset
R_VELO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _flat(a):
    return " ".join(f"{v:.12e}" for v in np.asarray(a, float).ravel())


def write_drive(root: Path, packets, *, n_images: int | None = None, size=(64, 32), right=True, oxts=True,
                lidar: dict | None = None, T_velo_cam=(0.0, 0.0, 0.0)) -> Path:
    """A small raw drive under ``root``: identity rectification, fx = 50, the given oxts packets."""
    day = root / DATE
    drive = day / DRIVE
    n = len(packets)
    w, h = size
    P0 = np.array([[50.0, 0, w / 2, 0], [0, 50.0, h / 2, 0], [0, 0, 1, 0]])
    P1 = P0.copy()
    P1[0, 3] = -50.0 * 0.5
    day.mkdir(parents=True, exist_ok=True)
    (day / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        f"R_rect_00: {_flat(np.eye(3))}\nP_rect_00: {_flat(P0)}\nP_rect_01: {_flat(P1)}\n"
        f"P_rect_02: {_flat(P0)}\nP_rect_03: {_flat(P1)}\n")
    (day / "calib_velo_to_cam.txt").write_text(f"calib_time: x\nR: {_flat(R_VELO_CAM)}\nT: {_flat(T_velo_cam)}\n")
    (day / "calib_imu_to_velo.txt").write_text(f"calib_time: x\nR: {_flat(np.eye(3))}\nT: 0 0 0\n")
    stamps = "".join(f"{DATE.replace('_', '-')} 13:08:{24 + 0.1 * i:012.9f}\n" for i in range(n))
    rng = np.random.default_rng(0)
    cams = ["image_00", "image_01"] if right else ["image_00"]
    for cam in cams:
        (drive / cam / "data").mkdir(parents=True, exist_ok=True)
        (drive / cam / "timestamps.txt").write_text(stamps)
        for i in range(n if n_images is None else n_images):
            cv2.imwrite(str(drive / cam / "data" / f"{i:010d}.png"), rng.integers(0, 255, (h, w), dtype=np.uint8))
    if oxts:
        (drive / "oxts" / "data").mkdir(parents=True)
        (drive / "oxts" / "timestamps.txt").write_text(stamps)
        for i, p in enumerate(packets):
            row = np.zeros(30)
            row[: len(p)] = p
            (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(" ".join(f"{v:.15g}" for v in row) + "\n")
    if lidar:
        (drive / "velodyne_points" / "data").mkdir(parents=True)
        for i, pts in lidar.items():
            np.asarray(pts, np.float32).tofile(drive / "velodyne_points" / "data" / f"{i:010d}.bin")
    return drive


LAT0, LON0 = 49.0, 8.4


def east(m: float) -> float:
    """Longitude step (degrees) that moves ``m`` metres east at LAT0 in the devkit's Mercator."""
    return m / (np.cos(np.radians(LAT0)) * np.pi * EARTH_RADIUS / 180.0)


def test_oxts_chain_hand_computed(tmp_path):
    """The car drives 10 m east (yaw 0: the IMU's x axis is east), then turns 90 degrees left in
    place: camera 0 moves 10 m along its optical axis (z), then turns about its y axis by -90
    degrees (y down: a left turn is a negative rotation about +y)."""
    packets = [[LAT0, LON0, 100.0, 0, 0, 0], [LAT0, LON0 + east(10.0), 100.0, 0, 0, 0],
               [LAT0, LON0 + east(10.0), 100.0, 0, 0, np.pi / 2]]
    drive = write_drive(tmp_path, packets)
    ds = KittiRaw(drive)
    gt = ds.gt_trajectory()
    assert gt is not None and len(gt) == 3
    np.testing.assert_allclose(gt.poses[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(gt.poses[1][:3, 3], [0.0, 0.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(gt.poses[1][:3, :3], np.eye(3), atol=1e-9)
    # after the left turn the optical axis (camera z) points where the camera's -x pointed
    R2 = gt.poses[2][:3, :3]
    np.testing.assert_allclose(R2 @ [0, 0, 1], [-1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(gt.poses[2][:3, 3], [0.0, 0.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(gt.timestamps, [0.0, 0.1, 0.2], atol=1e-6)


def test_oxts_poses_altitude_and_relative():
    P = oxts_poses(np.array([[LAT0, LON0, 100.0, 0, 0, 0], [LAT0, LON0, 103.5, 0, 0, 0]]))
    np.testing.assert_allclose(P[1][:3, 3], [0, 0, 3.5], atol=1e-9)  # the IMU's z is up
    with pytest.raises(DataError):
        oxts_poses(np.zeros((2, 3)))


def test_lidar_projection_nearest_wins():
    T = np.eye(4)
    T[:3, :3] = R_VELO_CAM
    P = np.array([[50.0, 0, 32, 0], [0, 50.0, 16, 0], [0, 0, 1, 0]])
    # two returns on the optical axis (velodyne x forward) at 10 m and 4 m, one behind, one off-image
    pts = np.array([[10.0, 0, 0, 0], [4.0, 0, 0, 0], [-5.0, 0, 0, 0], [1.0, 5.0, 0, 0]])
    d = project_lidar(pts, T, P, 64, 32)
    assert d[16, 32] == pytest.approx(4.0)
    assert (d > 0).sum() == 1
    # 1 m left of the axis at 10 m: u = 32 - 50 * 1 / 10 = 27
    d2 = project_lidar(np.array([[10.0, 1.0, 0.0, 0.0]]), T, P, 64, 32)
    assert d2[16, 27] == pytest.approx(10.0)


def test_lidar_depth_in_frames(tmp_path):
    pk = [[LAT0, LON0, 100.0, 0, 0, 0]] * 3
    drive = write_drive(tmp_path, pk, lidar={0: [[8.0, 0, 0, 1]], 2: [[6.0, 0, 0, 1]]})
    ds = KittiRaw(drive, lidar=True)
    assert ds.frame(0).depth_gt.depth[16, 32] == pytest.approx(8.0)
    assert ds.frame(1).depth_gt is None  # no scan for that frame
    assert ds.frame(2).depth_gt.depth[16, 32] == pytest.approx(6.0)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_partial_drive(tmp_path):
    """Fewer images than timestamps, no right camera, no oxts: read what is there, say what is not."""
    pk = [[LAT0, LON0, 100.0, 0, 0, 0]] * 6
    drive = write_drive(tmp_path, pk, n_images=4, right=False, oxts=False)
    (drive / "image_00" / "data" / f"{1:010d}.png").unlink()  # a hole in the middle
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = KittiRaw(drive)
    msgs = " ".join(str(w.message) for w in caught)
    assert ds.num_frames == 4 and not ds.has_right
    assert "oxts" in msgs and "no image on disk" in msgs
    assert ds.gt_trajectory() is None
    items = list(ds.iter_frames())
    assert [type(x).__name__ for x in items] == ["Frame", "DroppedFrame", "Frame", "Frame"]
    with pytest.raises(DataError, match="right camera"):
        KittiRaw(drive, stereo=True)
    with pytest.raises(DataError, match="LiDAR"):
        KittiRaw(drive, lidar=True)


def test_missing_camera_and_bad_calibration(tmp_path):
    pk = [[LAT0, LON0, 100.0, 0, 0, 0]] * 2
    drive = write_drive(tmp_path, pk)
    with pytest.raises(DataError, match="image_02.*has: image_00, image_01"):
        KittiRaw(drive, color=True)
    cal = drive.parent / "calib_cam_to_cam.txt"
    cal.write_text(cal.read_text().replace("P_rect_00", "P_rect_XX"))
    with pytest.raises(DataError, match="calib_cam_to_cam.txt: no P_rect_00"):
        KittiRaw(drive)


def test_timestamps_parse(tmp_path):
    p = tmp_path / "timestamps.txt"
    p.write_text("2011-09-26 13:08:24.973999360\n2011-09-26 13:08:25.077800192\n")
    np.testing.assert_allclose(read_raw_timestamps(p), [0.0, 0.103800832], atol=1e-9)
    p.write_text("2011-09-26 13:08:24\nnot a time\n")
    with pytest.raises(DataError, match="timestamps.txt:2"):
        read_raw_timestamps(p)


def test_resolve_drive_names(tmp_path):
    drive = write_drive(tmp_path, [[LAT0, LON0, 100.0, 0, 0, 0]] * 2)
    for root, seq in [(tmp_path, DRIVE), (tmp_path, f"{DATE}_drive_0009"), (tmp_path, f"{DATE}/0009"),
                      (tmp_path, f"{DATE}/9"), (tmp_path / DATE, DRIVE)]:
        assert resolve_raw_drive(root, seq) == drive, (root, seq)
    assert resolve_raw_drive(tmp_path, "07") is None
    assert resolve_raw_drive(tmp_path, f"{DATE}/0010") is None


# --------------------------------------------------------------------------- the real drive
@pytest.fixture(scope="module")
def raw_root(shared_data) -> Path:
    d = shared_data / "kitti_raw"
    if not (d / DATE / DRIVE).is_dir():
        pytest.skip(f"KITTI raw drive not found under {d}")
    return d


def test_real_drive_against_pykitti(raw_root):
    pykitti = pytest.importorskip("pykitti", reason="pykitti (the independent reference reader) is not installed")
    ds = KittiRaw(raw_root / DATE / DRIVE, lidar=True)
    ref = pykitti.raw(str(raw_root), DATE, "0009")
    T0 = ref.oxts[0].T_w_imu
    A = ref.calib.T_cam0_imu
    want = np.array([A @ np.linalg.inv(T0) @ o.T_w_imu @ np.linalg.inv(A) for o in ref.oxts])
    gt = ds.gt_trajectory()
    np.testing.assert_allclose(gt.poses, want, atol=1e-6)
    np.testing.assert_allclose(ds.camera.K, ref.calib.K_cam0, atol=1e-9)
    assert ds.camera.baseline == pytest.approx(ref.calib.b_gray, abs=1e-6)
    np.testing.assert_allclose(ds.T_cam_velo, ref.calib.T_cam0_velo, atol=1e-12)
    # the drive moves ~1.1 m per frame (10-11 m/s at 10 Hz); LiDAR depth is plausible
    assert 0.9 < np.mean(np.linalg.norm(np.diff(gt.poses[:, :3, 3], axis=0), axis=1)) < 1.3
    d = ds.frame(0).depth_gt.depth
    assert (d > 0).sum() > 5000 and 5 < np.median(d[d > 0]) < 40


def _odometry_copy(ds: KittiRaw, out: Path, n: int) -> Path:
    """The first ``n`` frames of a raw drive as a KITTI Odometry tree (sequence 'r9')."""
    seq = out / "sequences" / "r9"
    (seq / "image_0").mkdir(parents=True)
    for i in range(n):
        shutil.copy(ds.image_path(i), seq / "image_0" / f"{i:06d}.png")
    P = ds.P_left
    (seq / "calib.txt").write_text("".join(f"P{k}: {_flat(P)}\n" for k in range(4)))
    (seq / "times.txt").write_text("".join(f"{t:.6f}\n" for t in ds.timestamps[:n]))
    (out / "poses").mkdir()
    gt = ds.gt_trajectory()
    (out / "poses" / "r9.txt").write_text("".join(_flat(T[:3]) + "\n" for T in gt.poses[:n]))
    return out


def test_run_on_raw_drive_equals_odometry_copy(raw_root, tmp_path):
    """`dsnvo run` on the raw drive and on the same frames as an Odometry tree: the same ATE."""
    from dsnvo.pipeline import run_sequence
    from dsnvo.pipeline.config import build_config

    n = 20
    ds = KittiRaw(raw_root / DATE / DRIVE)
    odo = _odometry_copy(ds, tmp_path / "odo", n)
    out = []
    for root, seq in [(raw_root, f"{DATE}/0009"), (odo, "r9")]:
        cfg = build_config(overrides=[f"data.root={root}", "depth.provider=none", f"run.out={tmp_path / 'runs'}",
                                      "run.progress=false"])
        out.append(run_sequence(cfg, seq, frames=f"0:{n}"))
    raw, odom = out
    assert raw.sequence == DRIVE
    assert (tmp_path / "runs" / DRIVE / "none-ba-s0" / "metrics.json").exists()
    a, b = raw.eval.ate["rmse"], odom.eval.ate["rmse"]
    assert a == pytest.approx(b, rel=0.01)
    assert raw.height_scale["camera_height"] == pytest.approx(1.65)


def test_lidar_provider(tmp_path):
    """`lidar`: the projected scan where the frame has one, no depth (None) where it has none; on an
    Odometry tree (no scans) a one-line configuration error."""
    from dsnvo.core.errors import ConfigError
    from dsnvo.depth.providers import make_provider
    from dsnvo.pipeline.config import build_config
    from dsnvo.pipeline.sources import open_sequence

    pk = [[LAT0, LON0, 100.0, 0, 0, 0]] * 3
    write_drive(tmp_path, pk, lidar={0: [[8.0, 0, 0, 1]], 2: [[6.0, 0, 0, 1]]})
    cfg = build_config(overrides=[f"data.root={tmp_path}", "depth.provider=lidar"])
    ds = open_sequence(cfg, f"{DATE}/0009")
    p = make_provider("lidar,fill=0")
    assert p.metric and p.name == "lidar"
    d0 = p.predict(ds.frame(0), ds.camera)
    assert d0.depth[16, 32] == pytest.approx(8.0) and (d0.depth > 0).sum() == 1
    assert p.predict(ds.frame(1), ds.camera) is None
    # the default fills a 7 x 7 window around each scan point with its depth (the corners need one)
    filled = make_provider("lidar").predict(ds.frame(0), ds.camera).depth
    assert (filled > 0).sum() == 49 and np.allclose(filled[13:20, 29:36], 8.0)
    with pytest.raises(ConfigError, match="fill"):
        make_provider("lidar,fill=-1")
    odo = build_config(overrides=[f"data.root={tmp_path / 'elsewhere'}", "depth.provider=lidar"])
    with pytest.raises(ConfigError, match="not a KITTI raw drive"):
        open_sequence(odo, "06")


def test_depth_eval_on_raw_lidar(raw_root):
    """`dsnvo depth-eval --dataset kitti-raw`: the drive's LiDAR is the reference; SGBM stereo
    against it on real frames is close (a scale error would show in the per-range ratios)."""
    from dsnvo.depth.eval.evaluate import depth_eval

    rep = depth_eval(str(raw_root), dataset="kitti-raw", depth="stereo,corners=0", seq=f"{DATE}/0009", frames="0:3")
    m = rep.metrics
    print(f"stereo vs LiDAR on 0009 frames 0-2: AbsRel {m['abs_rel']:.3f}, d1 {m['d1']:.3f}")
    assert "LiDAR" in rep.reference
    assert m["abs_rel"] < 0.2 and m["d1"] > 0.8
    near = [b for b in m["bins"] if b["hi"] <= 20 and b["n"] > 100]
    assert near and all(0.9 < b["ratio"] < 1.1 for b in near)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_data_check_lists_what_is_read(tmp_path, capsys):
    """`dsnvo data check`: one row per drive with frames, cameras, GT and LiDAR; what a partial drive
    lacks in its notes; a drive its reader refuses is an error row and a non-zero exit."""
    from dsnvo.cli import main
    from dsnvo.data.inspect import scan_root

    pk = [[LAT0, LON0, 100.0, 0, 0, 0]] * 3
    drive = write_drive(tmp_path, pk, right=False, oxts=False, lidar={0: [[8.0, 0, 0, 1]]})
    (row,) = scan_root(tmp_path)
    assert (row["layout"], row["seq"], row["frames"], row["cameras"]) == ("kitti-raw", DRIVE, 3, ["image_00"])
    assert row["gt"] == "-" and row["depth"] == "LiDAR (1 scans)" and any("oxts" in n for n in row["notes"])
    assert main(["data", "check", "--data", str(tmp_path)]) == 0
    assert DRIVE in capsys.readouterr().out
    (drive.parent / "calib_cam_to_cam.txt").write_text("R_rect_00: 1 0 0\n")  # no P_rect_00
    assert main(["data", "check", "--data", str(tmp_path / DATE)]) != 0
    out = capsys.readouterr()
    assert "error: " + DRIVE in out.out and "cannot be read" in out.err


def test_train_samples_from_raw_lidar(raw_root):
    """`dsnvo train --dataset kitti-raw --target lidar|auto`: LiDAR targets (sparse, metric) from the
    real drive, the last val_frac held out, the drive recorded in trained_on (and recognised as seen)."""
    from dsnvo.depth.train.samples import load_samples
    from dsnvo.depth.train.config import TrainOptions

    cfg = TrainOptions(data=str(raw_root), out="", dataset="kitti-raw", seqs=[f"{DATE}/0009@10"], target="lidar",
                      height=96, width=320, val_frac=0.2)
    s = load_samples(cfg)
    assert len(s.train) == 5 and len(s.val) == 1  # frames 0, 10, .., 40 train; 50 is past the cut at 41
    d = s.train[0].depth
    assert d.shape == (96, 320) and 0.02 < (d > 0).mean() < 0.5 and d.max() <= 120.0  # sparse LiDAR
    t = s.trained_on[0]
    assert t["seq"] == DRIVE and t["target"] == "LiDAR depth" and t["frames"] == [0, 41]
    from dsnvo.depth.providers import trained_overlap

    class Net:
        meta = {"trained_on": s.trained_on}

    assert "not held-out" in trained_overlap(Net(), raw_root, DRIVE, (0, 20), seq_dir=raw_root / DATE / DRIVE)
    assert trained_overlap(Net(), raw_root, DRIVE, (45, 51), seq_dir=raw_root / DATE / DRIVE) is None


def test_compare_on_raw_drive_short_form(raw_root, tmp_path):
    """`dsnvo compare --seqs 2011_09_26/0009`: the cell's run is found under the drive's name."""
    from dsnvo.pipeline.compare import compare
    from dsnvo.pipeline.config import build_config

    cfg = build_config(overrides=[f"data.root={raw_root}", "run.progress=false"])
    res = compare(cfg, seqs=[f"{DATE}/0009"], depths=["none"], out=str(tmp_path), runs=1, frames="0:15", jobs=1)
    (cell,) = res.cells
    assert not cell.failed and DRIVE in cell.run_dir and (tmp_path / DRIVE / "none-ba-r0" / "frames.csv").exists()


def test_lidar_depth_runs_the_vo_on_the_real_drive(raw_root, tmp_path):
    """`--depth lidar` on drive 0009: every frame tracked and the trajectory metric (the filled scan
    gives the corners their depth; the sparse one left the first map without points)."""
    from dsnvo.pipeline import run_sequence
    from dsnvo.pipeline.config import build_config

    cfg = build_config(overrides=[f"data.root={raw_root}", "depth.provider=lidar", f"run.out={tmp_path}",
                                  "run.progress=false"])
    m = run_sequence(cfg, f"{DATE}/0009", frames="0:25")
    assert m.tracked_fraction == 1.0
    assert abs(m.eval.ate["scale"] - 1.0) < 0.05 and m.eval.ate["rmse"] < 0.2


def test_train_samples_mix_raw_drive_beside_sequences(tmp_path):
    """A mixed training root: a raw drive (LiDAR targets) beside an Odometry tree's sequences/,
    `SEQ@STEPxN` repeats that drive's samples N times; a bad spec is a ConfigError."""
    from dsnvo.core.errors import ConfigError
    from dsnvo.depth.train.samples import load_samples, parse_seq_spec
    from dsnvo.depth.train.config import TrainOptions

    pk = [[LAT0, LON0, 100.0, 0, 0, 0]] * 4
    write_drive(tmp_path, pk, size=(64, 32), lidar={i: [[8.0, 0, 0, 1]] for i in range(4)})
    seq = tmp_path / "sequences" / "00"
    (seq / "image_0").mkdir(parents=True)
    (seq / "image_1").mkdir()
    rng = np.random.default_rng(1)
    for i in range(4):
        for cam in ("image_0", "image_1"):
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), rng.integers(0, 255, (96, 320), dtype=np.uint8))
    P = "P0: 200 0 160 0 0 200 48 0 0 0 1 0\nP1: 200 0 160 -100 0 200 48 0 0 0 1 0\n"
    (seq / "calib.txt").write_text(P)
    (seq / "times.txt").write_text("".join(f"{0.1 * i}\n" for i in range(4)))
    cfg = TrainOptions(data=str(tmp_path), out="", dataset="kitti-odometry", seqs=["00", f"{DATE}/0009@1x3"],
                      target="auto", height=32, width=64, val_frac=0.25)
    s = load_samples(cfg)
    raw = [t for t in s.trained_on if t["seq"] == DRIVE][0]
    assert raw["target"] == "LiDAR depth" and raw["repeat"] == 3 and raw["frames"] == [0, 3]
    odo = [t for t in s.trained_on if t["seq"] == "00"][0]
    assert odo["target"] == "SGBM stereo depth" and "repeat" not in odo
    assert len(s.train) == 3 + 3 * 3 and len(s.val) == 1 + 1  # the last quarter of each held out, once
    assert parse_seq_spec("r26a") == ("r26a", 1, 1) and parse_seq_spec("sim00@4x2") == ("sim00", 4, 2)
    for bad in ("sim00@x2", "sim00@0", "sim00@2x0", "@3"):
        with pytest.raises(ConfigError):
            parse_seq_spec(bad)
