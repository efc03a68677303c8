"""The default pipeline on the real shared clips, at the accuracy it has: each bound is the value
measured at commit 9711efb (BA on, seed 0, the defaults) plus 30 % (the scale's distance from 1:
plus 30 % and 0.01). Disabling BA, or running without the depth prior, breaks them: 07 ``dsn``
without BA has a Sim(3) ATE of 1.45 m and 07 ``none`` 0.42 m against the 0.31 m bound of 07 ``dsn``.
"""

from __future__ import annotations

import pytest

#: (sequence, data folder under the shared data, depth) -> (Sim(3) ATE m, Sim(3) scale, SE(3) ATE m)
MEASURED = {
    ("06", "kitti", "dsn"): (0.032, 0.992, 0.139),
    ("07", "kitti", "dsn"): (0.241, 0.998, 0.245),
    ("2011_09_26/0009", "kitti_raw", "dsn"): (0.095, 1.026, 0.413),
    ("06", "kitti", "stereo"): (0.025, 0.993, 0.126),
    ("07", "kitti", "none"): (0.415, 0.995, 0.442),  # metric from the camera height alone
}


@pytest.mark.parametrize("seq, folder, depth", list(MEASURED), ids=[f"{s}-{d}" for s, _, d in MEASURED])
def test_default_pipeline_on_a_real_clip(shared_data, tmp_path, seq, folder, depth):
    from dsnvo.pipeline import build_config, run_sequence

    root = shared_data / folder
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    cfg = build_config()
    cfg.data.root, cfg.run.out, cfg.run.progress, cfg.depth.provider = str(root), str(tmp_path), False, depth
    m = run_sequence(cfg, seq)
    ate, scale, se3 = MEASURED[(seq, folder, depth)]
    got = (m.eval.ate_rmse, m.eval.ate_scale, (m.ate_se3 or {}).get("rmse"))
    print(f"{seq} {depth}: Sim(3) {got[0]:.4f} m, scale {got[1]:.4f}, SE(3) {got[2]:.4f} m")
    assert m.tracked_fraction == 1.0
    assert got[0] <= 1.3 * ate, (got, MEASURED[(seq, folder, depth)])
    assert abs(got[1] - 1) <= 1.3 * abs(scale - 1) + 0.01, got  # every provider here is metric
    assert got[2] <= 1.3 * se3, got


def test_trajectory_after_ba_keeps_the_scale_corrections_of_a_monocular_run(shared_data, tmp_path):
    """06 ``none``, seeds 2 and 3: the camera-height scale settles and then takes 5 % steps. The
    keyframes and every frame re-anchored on them (``trajectory_ba``) take the steps without a
    jump: no frame moves more than 1.2 times its online motion, and the after-BA trajectory's Sim(3)
    ATE is within twice the online one (seed 2: 0.065 against 0.200 m; seed 3, whose scale settled
    8 % off and is corrected from the window on: 0.299 against 0.181 m). A step where the window
    begins puts them at 2.6 and 5 times."""
    import numpy as np

    from dsnvo.pipeline import build_config, run_sequence

    root = shared_data / "kitti"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    stepped = 0
    for seed in (2, 3):
        cfg = build_config(overrides=["depth.provider=none", f"run.seed={seed}", f"run.out={tmp_path}",
                                      "run.progress=false", f"data.root={root}"])
        m = run_sequence(cfg, "06", name=f"s{seed}")
        if sum(k["correction"] != 1.0 for k in m.height_scale["keyframes"]) < 2:
            continue  # the settled scale alone: nothing to carry
        stepped += 1
        run = tmp_path / "06" / f"s{seed}"
        A = np.loadtxt(run / "trajectory.kitti.txt").reshape(-1, 3, 4)[:, :, 3]
        B = np.loadtxt(run / "trajectory_ba.kitti.txt").reshape(-1, 3, 4)[:, :, 3]
        ratio = np.linalg.norm(np.diff(B, axis=0), axis=1) / np.linalg.norm(np.diff(A, axis=0), axis=1)
        print(f"seed {seed}: online {m.eval.ate_rmse:.3f} m, after BA {m.eval_ba.ate_rmse:.3f} m, "
              f"largest motion ratio {ratio.max():.3f}")
        assert ratio.max() < 1.2
        assert m.eval_ba.ate_rmse <= 2.0 * m.eval.ate_rmse
    assert stepped, "neither seed took a step after the scale settled"
