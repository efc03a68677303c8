"""Depth metrics (paper Eqs. eei-rmselog), crops and caps, and depth-eval on real KITTI Depth samples."""

from __future__ import annotations


import numpy as np
import pytest

from dsnvo.depth.eval.metrics import compute_metrics, crop_mask, depth_errors


def test_metrics_against_hand_computation():
    gt = np.array([10.0, 20.0, 40.0, 5.0])
    pred = np.array([11.0, 18.0, 40.0, 8.0])
    m = depth_errors(pred, gt)
    assert m["abs_rel"] == pytest.approx(np.mean([0.1, 0.1, 0.0, 0.6]))
    assert m["sq_rel"] == pytest.approx(np.mean([0.1, 0.2, 0.0, 1.8]))
    assert m["rmse"] == pytest.approx(np.sqrt(np.mean([1, 4, 0, 9])))
    assert m["mae"] == pytest.approx(1.5)
    h = np.log(pred / gt)
    assert m["rmse_log"] == pytest.approx(np.sqrt(np.mean(h**2)))
    assert m["silog"] == pytest.approx(100 * np.sqrt(np.mean(h**2) - np.mean(h) ** 2))
    assert m["log10"] == pytest.approx(np.mean(np.abs(np.log10(pred / gt))))
    assert (m["d1"], m["d2"], m["d3"]) == (0.75, 0.75, 1.0)


def test_silog_is_scale_invariant_and_abs_rel_is_not():
    rng = np.random.default_rng(0)
    gt = rng.uniform(2, 60, 500)
    pred = gt * rng.lognormal(0, 0.1, 500)
    a, b = depth_errors(pred, gt), depth_errors(2 * pred, gt)
    assert a["silog"] == pytest.approx(b["silog"])
    assert b["abs_rel"] > 0.8


def test_garg_crop_and_cap():
    m = crop_mask(375, 1242, "garg")
    rows, cols = np.where(m)
    assert rows.min() == 153 and rows.max() == 370 and cols.min() == 44 and cols.max() == 1196
    gt = np.zeros((375, 1242))
    gt[200, 600] = 70.0
    gt[200, 601] = 10.0
    gt[10, 600] = 10.0  # outside the crop
    pred = np.full_like(gt, 10.0)
    m80 = compute_metrics(pred, gt, cap=80)
    m50 = compute_metrics(pred, gt, cap=50)
    assert m80["n"] == 2 and m50["n"] == 1 and m50["abs_rel"] == 0.0
    assert crop_mask(480, 640, "eigen").sum() == (471 - 45) * (601 - 41)


def test_metrics_use_predicted_pixels_and_report_coverage():
    gt = np.full((40, 40), 10.0)
    pred = gt * 1.1
    pred[:, :20] = np.nan
    m = compute_metrics(pred, gt, crop="none")
    assert m["coverage"] == pytest.approx(0.5) and m["n"] == 800
    assert m["abs_rel"] == pytest.approx(0.1)


def _eval_args(data, depth, **kw):
    """Parsed ``dsnvo depth-eval`` arguments (the parser's defaults), with ``kw`` set on top."""
    from dsnvo.cli import build_parser

    ns = build_parser().parse_args(["depth-eval", "--data", str(data), "--depth", depth, "--threads", "1"])
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def test_depth_eval_on_real_kitti_depth_samples(data_root, tmp_path):
    import cv2

    from dsnvo.cli.depth import depth_eval_cli

    root = data_root / "kitti_depth_samples"
    if not (root / "test_annotations.json").exists():
        pytest.skip(f"KITTI depth samples not found under {root}")
    out = depth_eval_cli(_eval_args(root, "gt", json=str(tmp_path / "m.json")))
    assert "KITTI Depth annotated LiDAR" in out and "1.0000" in out
    # a folder of maps 10 % too far: AbsRel exactly 0.1, delta1 = 1 (folder indices follow the sorted sample order)
    names = sorted(p.name for p in (root / "depth").glob("*.png"))
    fold = tmp_path / "maps"
    fold.mkdir()
    for i, n in enumerate(names):
        d = cv2.imread(str(root / "depth" / n), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
        np.save(fold / f"{i:06d}.npy", d * 1.1)
    out = depth_eval_cli(_eval_args(root, f"folder:{fold}", cap=50.0))
    vals = _metric_values(out)
    assert vals["abs_rel"] == pytest.approx(0.1, abs=2e-3)
    assert vals["d1"] == 1.0
    # per range bin: every populated bin has median pred/true 1.1 (hand-computed: maps are gt x 1.1)
    bins = _bin_rows(out, "all pixels")
    assert [b[0] for b in bins] == ["0-10", "10-20", "20-40", "40-80"]
    populated = [b for b in bins if b[1] > 0]
    assert len(populated) >= 3 and all(b[2] == pytest.approx(1.1, abs=2e-3) for b in populated)


def _metric_values(out: str) -> dict:
    lines = out.splitlines()
    i = next(k for k, l in enumerate(lines) if l.split()[:2] == ["silog", "abs_rel"])
    return dict(zip(lines[i].split(), map(float, lines[i + 1].split())))


def _bin_rows(out: str, what: str) -> list:
    """(range, n, ratio, abs_rel, d1) rows of the per-range table for ``what``."""
    lines = out.splitlines()
    i = next(k for k, l in enumerate(lines) if l.startswith(f"per range ({what})"))
    rows = []
    for l in lines[i + 1 : i + 5]:
        r, n, ratio, ar, d1 = l.split()
        rows.append((r.rstrip("m"), int(n), float(ratio), float(ar), float(d1)))
    return rows


def test_depth_eval_on_synthetic_and_real_odometry_names_its_reference(data_root, tmp_path):
    from dsnvo.data.synthetic import synthesize_sequence
    from dsnvo.cli.depth import depth_eval_cli

    synthesize_sequence("sim00", tmp_path / "synth", n_frames=2, size=(256, 96), seed=3)
    out = depth_eval_cli(_eval_args(tmp_path / "synth", "stereo", dataset="synthetic", seq="sim00"))
    assert "dataset ground-truth depth" in out
    vals = _metric_values(out)
    assert vals["abs_rel"] < 0.15 and 0.3 < vals["coverage"] <= 1.0  # SGBM against rendered depth
    kitti = data_root / "kitti"
    if not (kitti / "sequences" / "06" / "image_1").exists():
        pytest.skip(f"real KITTI 06 clip not found under {kitti}")
    out = depth_eval_cli(_eval_args(kitti, "stereo", dataset="kitti-odometry", seq="06", max_frames=1))
    assert "SGBM stereo depth (stereo provider) as pseudo ground truth" in out


def test_per_frame_ratio_shows_a_scale_that_changes_from_scene_to_scene():
    """A provider 20 % short on even frames and 20 % long on odd ones: the pooled bins
    hide it, the per-frame percentiles show it."""
    from dsnvo.core.types import DepthMap, Frame
    from dsnvo.depth.eval.evaluate import evaluate_provider, format_frame_ratio

    gt = np.full((60, 80), 10.0)

    class Swing:
        name = "swing"

        def predict(self, frame, cam):
            return DepthMap(gt * (0.8 if frame.index % 2 == 0 else 1.2))

    items = [(Frame(i, 0.0, np.zeros((60, 80), np.uint8)), None, gt) for i in range(10)]
    m = evaluate_provider(Swing(), items, crop="none")
    assert [f["index"] for f in m["per_frame"]] == list(range(10))
    assert [round(f["ratio"], 6) for f in m["per_frame"][:2]] == [0.8, 1.2]
    fr = m["frame_ratio"]
    assert fr["frames"] == 10
    assert fr["p10"] == pytest.approx(0.8) and fr["p90"] == pytest.approx(1.2)
    assert "p10 0.800" in format_frame_ratio(fr) and "p90 1.200" in format_frame_ratio(fr)
    assert m["abs_rel"] == pytest.approx(0.2)
