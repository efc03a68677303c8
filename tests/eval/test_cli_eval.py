"""`dsnvo eval` end to end on the real KITTI 00 ORB-SLAM estimate, and its error paths."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from dsnvo.cli import main


def test_dsnvo_eval_orb00_prints_metrics_writes_plot_and_json(kitti00, tmp_path, capsys):
    _, _, gp, ep = kitti00
    png, js = tmp_path / "orb00.png", tmp_path / "out" / "orb00.json"
    rc = main(["eval", "--gt", str(gp), "--est", str(ep), "--plot", str(png), "--json", str(js)])
    out = capsys.readouterr().out
    assert rc == 0
    for word in ("ATE", "RPE", "t_rel", "r_rel", "scale"):
        assert word in out, word
    # evo_ape kitti GT EST -as prints rmse 0.937709 (checked in test_metrics against the subprocess)
    rmse = float(re.search(r"ATE \(sim3\)\s*: rmse ([0-9.]+) m", out).group(1))
    assert rmse == pytest.approx(0.937709, abs=2e-6)
    assert png.read_bytes().startswith(b"\x89PNG") and png.stat().st_size > 10_000
    res = json.loads(js.read_text())
    assert res["ate"]["rmse"] == pytest.approx(rmse, abs=1e-6)
    assert res["n_matched"] == 4541 and res["failed"] is False
    assert 0.99 < res["scale"] < 1.02
    assert res["kitti"]["lengths_used"] == [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0]
    assert not list(js.parent.glob("*.tmp"))  # atomic write left no temporary file


def _write_tum(path, ts, xyz):
    with open(path, "w") as fh:
        for t, p in zip(ts, xyz):
            fh.write(f"{t:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} 0 0 0 1\n")


def test_dsnvo_eval_no_overlap_is_one_line_error(tmp_path, capsys):
    rng = np.random.default_rng(0)
    xyz = np.cumsum(rng.normal(size=(50, 3)), axis=0)
    _write_tum(tmp_path / "gt.tum", np.arange(50) * 0.1, xyz)
    _write_tum(tmp_path / "est.tum", 100.0 + np.arange(50) * 0.1, xyz)
    rc = main(["eval", "--gt", str(tmp_path / "gt.tum"), "--est", str(tmp_path / "est.tum"), "--format", "tum"])
    cap = capsys.readouterr()
    assert rc == 5  # EvalError.exit_code
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dsnvo: error:") and "no overlap" in err[0]


def test_dsnvo_eval_count_mismatch_warns(kitti00, tmp_path, capsys):
    _, _, gp, ep = kitti00
    short = tmp_path / "est_first600.txt"
    short.write_text("".join(ep.read_text().splitlines(keepends=True)[:600]))
    with pytest.warns(UserWarning, match="pose counts differ"):  # emitted as a warning ...
        rc = main(["eval", "--gt", str(gp), "--est", str(short), "--align", "se3"])
    cap = capsys.readouterr()
    assert rc == 0
    assert "pose counts differ: ground truth 4541, estimate 600" in cap.out  # ... and in the report
    assert "FAILED" in cap.out  # 600 of 4541 frames tracked
    assert "do not fit" in cap.out  # ~480 m of path: the long KITTI lengths are dropped, and said so


def test_dsnvo_eval_bad_file_names_it(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    rc = main(["eval", "--gt", str(bad), "--est", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "bad.txt" in err[0]


def test_evaluate_files_with_times_txt_and_sim3_copy(tmp_path):
    from dsnvo.core.lie import Sim3, so3_exp
    from dsnvo.eval.report import evaluate_files, format_report

    rng = np.random.default_rng(4)
    n = 120
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    gt = np.tile(np.eye(4), (n, 1, 1))
    p = np.zeros(3)
    for i in range(n):
        gt[i, :3, :3] = so3_exp([0.0, yaw[i], 0.0])
        p = p + gt[i, :3, :3] @ np.array([0.0, 0.02 * rng.normal(), 1.2])
        gt[i, :3, 3] = p
    S = Sim3(so3_exp([0.2, 0.4, -0.3]), np.array([5.0, 0.0, -2.0]), 0.25)
    est = gt.copy()
    est[:, :3, :3] = S.R @ gt[:, :3, :3]
    est[:, :3, 3] = (S.matrix()[:3, :3] @ gt[:, :3, 3].T).T + S.t
    np.savetxt(tmp_path / "gt.txt", gt[:, :3, :].reshape(n, 12))
    np.savetxt(tmp_path / "est.txt", est[:, :3, :].reshape(n, 12))
    np.savetxt(tmp_path / "times.txt", 0.1037 * np.arange(n))  # not the 0.1 s default
    res = evaluate_files(tmp_path / "gt.txt", tmp_path / "est.txt", times=tmp_path / "times.txt",
                         json_out=tmp_path / "m.json")
    assert res["ate"]["rmse"] < 1e-6 and res["scale"] == pytest.approx(4.0, rel=1e-6)
    assert res["rpe"]["trans_rmse"] < 1e-6 and res["kitti"]["t_rel"] < 1e-4
    assert "only" in res["kitti"]["note"]  # ~143 m path: only the 100 m segments fit, and it says so
    assert "note" in format_report(res)
    assert json.loads((tmp_path / "m.json").read_text())["n_matched"] == n
    np.savetxt(tmp_path / "short_times.txt", 0.1 * np.arange(n - 5))
    from dsnvo.core.errors import EvalError

    with pytest.raises(EvalError, match="short_times.txt"):
        evaluate_files(tmp_path / "gt.txt", tmp_path / "est.txt", times=tmp_path / "short_times.txt")
