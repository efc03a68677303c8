"""Short synthetic runs shared by the viz tests (one recorded run, one two-method comparison)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from dsnvo.data import synthetic

FRAMES = 30


@pytest.fixture(scope="session")
def viz_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("viz_synth")
    cfg = replace(synthetic.PRESETS["sim00"], path="scurve", n_frames=FRAMES, width=480, height=144, seed=21)
    return root, synthetic.synthesize_sequence(cfg, root).name


@pytest.fixture(scope="session")
def recorded_run(viz_root, tmp_path_factory):
    """`dsnvo run --record` with ground-truth depth (so a depth map is logged too)."""
    from dsnvo.cli import main

    root, seq = viz_root
    out = tmp_path_factory.mktemp("viz_runs")
    assert main(["run", "--seq", seq, "--data", str(root), "--depth", "gt", "--out", str(out), "--quiet",
                 "--record", "--record-images", "3"]) == 0
    return out / seq / "gt-ba-s0"


@pytest.fixture(scope="session")
def compared(viz_root, tmp_path_factory):
    """`dsnvo compare` of gt and none depth (BA on, one run each): run reports + the compare report."""
    from dsnvo.cli import main

    root, seq = viz_root
    out = tmp_path_factory.mktemp("viz_compare")
    assert main(["compare", "--seqs", seq, "--data", str(root), "--depth", "gt,none", "--runs", "1", "--jobs", "1",
                 "--out", str(out), "--quiet"]) == 0
    return out / "compare", seq
