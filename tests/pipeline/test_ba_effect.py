"""Through the whole pipeline: local BA lowers the ATE against --no-ba."""

import json

from dsnvo.cli import main


def _ate(out, seq, name):
    """ATE of the keyframe trajectory (what BA refines; written after the run)."""
    m = json.loads((out / seq / name / "metrics.json").read_text())
    return m["ate_keyframes"]["rmse"], m


def test_ba_lowers_ate_on_a_synthetic_sequence(synth_root, tmp_path, capsys):
    root, names = synth_root
    seq = names[0]
    for flag in ("--ba", "--no-ba"):
        assert main(["run", "--seq", seq, "--data", str(root), "--depth", "none", flag, "--out", str(tmp_path),
                     "--quiet"]) == 0
    with_ba, m_ba = _ate(tmp_path, seq, "none-ba-s0")
    without, m_no = _ate(tmp_path, seq, "none-noba-s0")
    print(f"keyframe ATE Sim(3): BA {with_ba:.4f} m, no BA {without:.4f} m; all frames: "
          f"BA {m_ba['eval']['ate']['rmse']:.4f} m, no BA {m_no['eval']['ate']['rmse']:.4f} m")
    assert m_ba["ba"]["runs"] > 0 and m_no["ba"]["runs"] == 0
    assert with_ba < without
