"""``--depth dsn,adapt=1`` end to end: the network is adapted during the run, its jobs are in
metrics.json and the adapted checkpoint in the run folder loads as a ``dsn:PATH`` network that
knows the frames it was adapted on."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dsnvo.cli import main

torch = pytest.importorskip("torch")


def test_adapting_run_logs_its_jobs_and_leaves_a_loadable_adapted_checkpoint(synth_root, tmp_path):
    from dsnvo.depth.net.checkpoint import load_checkpoint
    from dsnvo.depth.providers import DEFAULT_CHECKPOINT, make_provider, trained_overlap

    root, names = synth_root
    code = main(["run", "--seq", names[0], "--data", str(root), "--depth", "dsn,adapt=1,adapt_steps=1,adapt_every=1",
                 "--frames", "0:24", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    rd = next(tmp_path.glob(f"{names[0]}/dsn-adapt*"))
    m = json.loads((rd / "metrics.json").read_text())
    jobs = m["depth_adapt"]["jobs"]
    assert len(jobs) >= 2 and all(j["steps"] == 1 and np.isfinite(j["loss_first"]) and j["gain"] > 0 for j in jobs)
    assert any("adapted online" in n for n in m["notes"])
    model, meta = load_checkpoint(rd / "dsn_adapted.pt")
    ref, _ = load_checkpoint(DEFAULT_CHECKPOINT)
    moved = [k for k, v in model.state_dict().items() if v.dtype.is_floating_point
             and not torch.allclose(v.float(), ref.state_dict()[k].float())]
    assert moved, "the adapted checkpoint must differ from the shipped one"
    assert meta["adapted"]["keyframes"] and meta["trained_on"][-1]["seq"] == names[0]
    p = make_provider(f"dsn:{rd / 'dsn_adapted.pt'}", threads=1)
    assert trained_overlap(p, root, names[0], (0, 24))  # the run warns that these frames trained it
