"""Depth triangulated from ground-truth poses (dsnvo.depth.eval.pose_depth) and its use as
the reference of ``dsnvo depth-eval`` on monocular sequences."""

from __future__ import annotations

import numpy as np
import pytest

from dsnvo.core.errors import ConfigError, EvalError
from dsnvo.data.kitti import KittiOdometry
from dsnvo.data.synthetic import synthesize_sequence
from dsnvo.depth.eval.evaluate import depth_eval
from dsnvo.depth.eval.pose_depth import PoseDepthOptions, pose_triangulated_depth


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("posedepth")
    synthesize_sequence("sim00", root, n_frames=16, size=(640, 192), seed=3)
    return root


def _ratios(ds, k, options=None):
    images = [ds.frame(i).image for i in range(len(ds))]
    d = pose_triangulated_depth(images, ds.gt_trajectory().poses, ds.camera, k, options)
    gt = ds.frame(k).depth_gt.depth
    v = d > 0
    return d[v] / gt[v]


@pytest.mark.parametrize("k", [0, 15])  # 15: the last frame, tracked backwards
def test_triangulated_depth_matches_the_rendered_depth(synth_root, k):
    ds = KittiOdometry(synth_root, "sim00")
    r = _ratios(ds, k)
    assert len(r) >= 25
    assert abs(np.median(r) - 1.0) < 0.02
    assert np.mean(np.abs(r - 1.0) < 0.05) >= 0.6


def test_wrong_poses_give_wrong_depth(synth_root):
    """The depth comes from the poses: poses whose translations are doubled double it."""
    ds = KittiOdometry(synth_root, "sim00")
    poses = ds.gt_trajectory().poses.copy()
    poses[:, :3, 3] *= 2.0
    images = [ds.frame(i).image for i in range(len(ds))]
    d = pose_triangulated_depth(images, poses, ds.camera, 0, PoseDepthOptions(baseline=8.0))
    gt = ds.frame(0).depth_gt.depth
    v = d > 0
    assert v.sum() >= 25
    assert abs(np.median(d[v] / gt[v]) - 2.0) < 0.05


def test_depth_eval_with_the_pose_reference(synth_root):
    """The rendered depth evaluated against the pose-triangulated reference: small error, no bias."""
    rep = depth_eval(str(synth_root), dataset="synthetic", depth="gt", seq="sim00", reference="poses", frames="0:4",
                     crop="none")
    assert "triangulated" in rep.reference and "poses" in rep.reference
    m = rep.metrics
    assert m["frames"] == 4 and m["n"] >= 80
    assert m["abs_rel"] < 0.08
    near = [b for b in m["bins"] if b["n"] >= 20]
    assert near and all(abs(b["ratio"] - 1.0) < 0.03 for b in near)


def test_no_poses_or_no_right_images_is_a_clear_error(synth_root, tmp_path):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(synth_root / "sequences", root / "sequences")  # no poses/ folder
    for d in ("depth_0", "image_1"):
        shutil.rmtree(root / "sequences" / "sim00" / d, ignore_errors=True)
    with pytest.raises(EvalError, match=r"poses.*sim00\.txt|sim00\.txt.*poses"):
        depth_eval(str(root), dataset="kitti-odometry", depth="gt", seq="sim00", reference="poses")
    with pytest.raises(EvalError, match="no right images"):
        depth_eval(str(root), dataset="kitti-odometry", depth="gt", seq="sim00", reference="stereo")
    with pytest.raises(ConfigError, match="kitti-depth folder has its own"):
        depth_eval(str(root), dataset="kitti-depth", depth="gt", reference="poses")
    with pytest.raises(ConfigError, match="--reference must be one of"):
        depth_eval(str(root), dataset="kitti-odometry", depth="gt", seq="sim00", reference="lidar")


def test_on_kitti06_the_pose_reference_agrees_with_sgbm(data_root):
    """Real frames: SGBM and the pose-triangulated depth at the same corners agree in the median."""
    root = data_root / "kitti"
    if not (root / "poses" / "06.txt").exists() or not (root / "sequences" / "06" / "image_1").is_dir():
        pytest.skip(f"real KITTI 06 clip with poses not found under {root}")
    rep = depth_eval(str(root), dataset="kitti-odometry", depth="stereo,corners=0", seq="06", reference="poses",
                     frames="10:16")
    bins = [b for b in rep.metrics["bins"] if b["n"] >= 30]
    assert len(bins) >= 2
    assert all(0.95 < b["ratio"] < 1.06 for b in bins), bins


def test_depth_eval_command_line_takes_the_pose_reference(synth_root):
    from dsnvo.cli import build_parser
    from dsnvo.cli.depth import depth_eval_cli

    args = build_parser().parse_args(["depth-eval", "--data", str(synth_root), "--dataset", "synthetic", "--seq", "sim00",
                                      "--depth", "gt", "--reference", "poses", "--frames", "0:2", "--crop", "none",
                                      "--threads", "1"])
    out = depth_eval_cli(args)
    assert "triangulated at tracked corners from the ground-truth poses" in out
    assert "2 frames" in out and "per frame (median pred/true of each of" in out
