"""Results tables (Markdown/CSV/LaTeX) and headless plots."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from dsnvo.core.errors import EvalError
from dsnvo.core.types import Trajectory
from dsnvo.eval import plots, tables

# Three rows of the paper's Table tab:slam (ATE RMSE, metres; "-" = tracking failed).
PAPER_ROWS = {
    "00": {"SVO": None, "CNN-SVO + BA": 17.5269, "CNN-SVO + BA + DSN": 16.9438, "ORB-SLAM": 77.9502},
    "01": {"SVO": None, "CNN-SVO + BA": None, "CNN-SVO + BA + DSN": None, "ORB-SLAM": None},
    "04": {"SVO": 58.3970, "CNN-SVO + BA": 2.4414, "CNN-SVO + BA + DSN": 2.3090, "ORB-SLAM": 0.9302},
}


def test_markdown_bold_min_and_dash():
    md = tables.to_markdown(PAPER_ROWS).splitlines()
    assert md[0] == "| Sequence | SVO | CNN-SVO + BA | CNN-SVO + BA + DSN | ORB-SLAM |"
    assert md[2] == "| 00 | - | 17.5269 | **16.9438** | 77.9502 |"
    assert md[3] == "| 01 | - | - | - | - |"
    assert md[4] == "| 04 | 58.3970 | 2.4414 | 2.3090 | **0.9302** |"
    assert "**58.3970**" in tables.to_markdown(PAPER_ROWS, best="max")
    assert "**" not in tables.to_markdown(PAPER_ROWS, best=None)
    with pytest.raises(EvalError):
        tables.to_markdown(PAPER_ROWS, best="median")


def test_latex_matches_paper_style():
    tex = tables.to_latex(PAPER_ROWS, caption="ATE RMSE [m]", label="tab:slam")
    assert "00 & - & 17.5269 & \\textbf{16.9438} & 77.9502 \\\\" in tex
    assert "04 & 58.3970 & 2.4414 & 2.3090 & \\textbf{0.9302} \\\\" in tex
    assert "\\label{tab:slam}" in tex and tex.count("\\begin{tabular}{c|c|c|c|c}") == 1
    assert "\\textbf{Sequence}" in tex
    assert tables.to_latex({"a_b": {"x&y": 1.0}}).count("a\\_b") == 1


def test_csv_and_results_table():
    rows = list(csv.reader(io.StringIO(tables.to_csv(PAPER_ROWS))))
    assert rows[0] == ["sequence", "SVO", "CNN-SVO + BA", "CNN-SVO + BA + DSN", "ORB-SLAM"]
    assert rows[1] == ["00", "-", "17.5269", "16.9438", "77.9502"]
    t = tables.ResultsTable(fmt="{:.2f}")
    t.add("07", "a", 2.0)
    t.add("07", "b", 1.5)
    t.add_result("07", "c", {"failed": True, "ate": {"rmse": 0.1}})  # failed run -> "-"
    t.add("07", "d", float("nan"))
    assert t.markdown().splitlines()[2] == "| 07 | 2.00 | **1.50** | - | - |"


def _circle(n=200, r=50.0, scale=1.0):
    a = np.linspace(0, 1.5 * np.pi, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = scale * r * np.cos(a)
    poses[:, 2, 3] = scale * r * np.sin(a)
    poses[:, 1, 3] = scale * 0.5 * np.sin(3 * a)
    return Trajectory(np.arange(n) * 0.1, poses)


@pytest.mark.parametrize("ext,magic", [(".png", b"\x89PNG"), (".pdf", b"%PDF")])
def test_plots_write_files(tmp_path, ext, magic):
    gt = _circle()
    est = _circle(scale=0.5)
    outs = [
        plots.plot_trajectories(gt, {"half": est, "same": gt}, tmp_path / f"traj{ext}", title="t"),
        plots.plot_scale_bars({"00": {"a": 1.07, "b": 1.4}, "01": {"a": None, "b": 1.2}}, tmp_path / f"sc{ext}"),
        plots.plot_error_over_distance(gt, est, tmp_path / "sub" / f"err{ext}"),
    ]
    for p in outs:
        data = p.read_bytes()
        assert p.suffix == ext and len(data) > 1000 and data.startswith(magic)


def test_plot_rejects_unknown_format(tmp_path):
    with pytest.raises(EvalError, match="plot format"):
        plots.plot_trajectories(_circle(), {}, tmp_path / "x.bmpx")
