"""KITTI Odometry reader: real clips (06 stereo, 07 mono) and malformed trees built in tmp_path."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from dsnvo.core.errors import DataError
from dsnvo.core.types import Frame
from dsnvo.data.kitti import DroppedFrame, KittiOdometry, read_calib, read_times
from dsnvo.data.kitti_depth import write_depth_png


# --------------------------------------------------------------------------- real data
def test_real_stereo_06(kitti_root):
    seq = KittiOdometry(kitti_root, "06")
    times = np.loadtxt(kitti_root / "sequences/06/times.txt")
    assert seq.num_frames == len(seq) == len(times) == 51
    assert seq.has_right and not seq.has_depth
    # camera from calib.txt and from the image itself, not from constants
    calib = np.array(
        [
            [float(x) for x in line.split()[1:]]
            for line in (kitti_root / "sequences/06/calib.txt").read_text().splitlines()
            if line.strip()
        ]
    )
    img = cv2.imread(str(kitti_root / "sequences/06/image_0/000000.png"), cv2.IMREAD_GRAYSCALE)
    cam = seq.camera
    assert (cam.width, cam.height) == (img.shape[1], img.shape[0])
    assert cam.fx == calib[0, 0] and cam.fy == calib[0, 5] and cam.cx == calib[0, 2] and cam.cy == calib[0, 6]
    assert cam.baseline == pytest.approx(-calib[1, 3] / calib[1, 0], rel=1e-12)
    assert 0.5 < cam.baseline < 0.6
    gt = seq.gt_trajectory()
    assert len(gt) == 51
    np.testing.assert_allclose(gt.timestamps, times)
    assert gt.path_length() > 30.0  # ~1.2 m/frame
    frames = list(seq.iter_frames(10, 13))
    assert [f.index for f in frames] == [10, 11, 12]
    f = frames[0]
    assert isinstance(f, Frame) and f.image.dtype == np.uint8 and f.right.shape == f.image.shape
    assert f.timestamp == times[10]
    np.testing.assert_array_equal(f.image, cv2.imread(str(seq.image_path(10)), cv2.IMREAD_GRAYSCALE))


def test_real_mono_07(kitti_root):
    seq = KittiOdometry(kitti_root, 7)
    assert seq.num_frames == 160 and not seq.has_right
    assert seq.camera.baseline == 0.0
    assert len(seq.gt_trajectory()) == 160
    assert seq.frame(159).right is None
    with pytest.raises(DataError, match="image_1"):
        KittiOdometry(kitti_root, "07", stereo=True)
    with pytest.raises(DataError, match="image_2"):
        KittiOdometry(kitti_root, "07", color=True)


# --------------------------------------------------------------------------- malformed trees
P = "7.0e+02 0 3.1e+01 0 0 7.0e+02 1.2e+01 0 0 0 1 0"
P1 = "7.0e+02 0 3.1e+01 -3.78e+02 0 7.0e+02 1.2e+01 0 0 0 1 0"


def make_seq(root, n=5, w=48, h=24, stereo=True, name="00"):
    rng = np.random.default_rng(0)
    seq = root / "sequences" / name
    for cam in ("image_0", "image_1") if stereo else ("image_0",):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), rng.integers(0, 255, (h, w), dtype=np.uint8))
    (seq / "calib.txt").write_text(f"P0: {P}\nP1: {P1}\nP2: {P}\nP3: {P1}\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    (root / "poses").mkdir(exist_ok=True)
    rows = [np.hstack([np.eye(3), [[0], [0], [float(i)]]]).reshape(-1) for i in range(n)]
    (root / "poses" / f"{name}.txt").write_text("".join(" ".join(f"{x:g}" for x in r) + "\n" for r in rows))
    return seq


def test_tmp_tree_loads(tmp_path):
    make_seq(tmp_path)
    seq = KittiOdometry(tmp_path, "00")
    assert (seq.camera.width, seq.camera.height) == (48, 24)
    assert seq.camera.baseline == pytest.approx(0.54)
    assert len(list(seq.iter_frames())) == 5
    np.testing.assert_allclose(seq.gt_trajectory().positions[:, 2], np.arange(5.0))


def test_calib_wrong_column_count(tmp_path):
    seq = make_seq(tmp_path)
    (seq / "calib.txt").write_text(f"P0: {P}\nP1: {P1.rsplit(' ', 1)[0]}\n")
    with pytest.raises(DataError, match=r"calib\.txt:2: P1 must have 12 numbers, got 11"):
        read_calib(seq / "calib.txt")
    with pytest.raises(DataError, match=r"calib\.txt:2"):
        KittiOdometry(tmp_path, "00")
    (seq / "calib.txt").write_text(f"P1: {P1}\n")
    with pytest.raises(DataError, match=r"calib\.txt.*P0"):
        read_calib(seq / "calib.txt")


def test_poses_wrong_column_count(tmp_path):
    make_seq(tmp_path)
    pf = tmp_path / "poses" / "00.txt"
    lines = pf.read_text().splitlines()
    lines[2] = lines[2].rsplit(" ", 1)[0]
    pf.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"00\.txt:3: must have 12 entries per row, got 11"):
        KittiOdometry(tmp_path, "00").gt_trajectory()


def test_poses_count_mismatch_keeps_overlap(tmp_path):
    make_seq(tmp_path)
    pf = tmp_path / "poses" / "00.txt"
    pf.write_text("\n".join(pf.read_text().splitlines()[:3]) + "\n")
    with pytest.warns(UserWarning, match="00.txt"):
        gt = KittiOdometry(tmp_path, "00").gt_trajectory()
    assert len(gt) == 3 and gt.timestamps[-1] == pytest.approx(0.2)


def test_missing_frame_in_the_middle_is_dropped(tmp_path):
    seq = make_seq(tmp_path)
    (seq / "image_0" / "000002.png").unlink()
    ds = KittiOdometry(tmp_path, "00")
    items = list(ds.iter_frames())
    assert [type(x) for x in items] == [Frame, Frame, DroppedFrame, Frame, Frame]
    d = items[2]
    assert d.index == 2 and d.timestamp == pytest.approx(0.2) and d.path.name == "000002.png"
    assert "missing" in d.reason
    with pytest.raises(DataError, match="000002.png"):
        ds.frame(2)


def test_corrupt_png_is_dropped(tmp_path):
    seq = make_seq(tmp_path)
    (seq / "image_1" / "000003.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    ds = KittiOdometry(tmp_path, "00")
    items = list(ds.iter_frames(1))
    assert [x.index for x in items] == [1, 2, 3, 4]
    assert isinstance(items[2], DroppedFrame) and "image_1" in str(items[2].path) and "corrupt" in items[2].reason
    assert isinstance(items[3], Frame)


def test_left_right_size_mismatch_names_both(tmp_path):
    seq = make_seq(tmp_path)
    cv2.imwrite(str(seq / "image_1" / "000001.png"), np.zeros((20, 40), np.uint8))
    with pytest.raises(DataError) as ei:
        KittiOdometry(tmp_path, "00").frame(1)
    msg = str(ei.value)
    assert "image_1/000001.png" in msg and "image_0/000001.png" in msg


def test_empty_times(tmp_path):
    seq = make_seq(tmp_path)
    (seq / "times.txt").write_text("")
    with pytest.raises(DataError, match="times.txt"):
        KittiOdometry(tmp_path, "00")


def test_non_increasing_times_warn(tmp_path):
    seq = make_seq(tmp_path)
    (seq / "times.txt").write_text("0.0\n0.1\n0.1\n0.3\n0.2\n")
    with pytest.warns(UserWarning, match="times.txt"):
        t = read_times(seq / "times.txt")
    np.testing.assert_array_equal(t, [0.0, 0.1, 0.1, 0.3, 0.2])
    (seq / "times.txt").write_text("0.0\nabc\n")
    with pytest.raises(DataError, match=r"times\.txt:2"):
        read_times(seq / "times.txt")


def test_missing_dirs(tmp_path):
    with pytest.raises(DataError, match=r"no KITTI sequence at .*sequences[/\\]42.*sim00"):
        KittiOdometry(tmp_path, "42")
    seq = make_seq(tmp_path, stereo=False)
    for f in (seq / "image_0").iterdir():
        f.unlink()
    with pytest.raises(DataError, match=r"image_0"):
        KittiOdometry(tmp_path, "00")
    (seq / "image_0").rmdir()
    with pytest.raises(DataError, match=str(seq / "image_0").replace("\\", "\\\\")):
        KittiOdometry(tmp_path, "00")


def test_depth_folder_loaded(tmp_path):
    seq = make_seq(tmp_path, n=3)
    (seq / "depth_0").mkdir()
    truth = []
    for i in range(3):
        d = np.full((24, 48), 5.0 + i, np.float32)
        d[0, :] = 0.0
        write_depth_png(seq / "depth_0" / f"{i:06d}.png", d)
        truth.append(d)
    ds = KittiOdometry(tmp_path, "00")
    assert ds.has_depth
    f = ds.frame(2)
    np.testing.assert_array_equal(f.depth_gt.depth, truth[2])
    assert not f.depth_gt.valid()[0].any()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(ds.iter_frames())) == 3
