"""Training under DistributedDataParallel: 2 gloo ranks on CPU run ``dsnvo.depth.train.loop.train`` itself."""

from __future__ import annotations

import socket

import numpy as np
import pytest
import torch

WORLD = 2


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank(rank: int, port: int, data: str, out: str) -> None:
    """One rank: the environment torchrun would set, then the project's own ``train``."""
    import os

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(WORLD), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port), OMP_NUM_THREADS="1")
    if os.path.exists("/sys/class/net/lo"):
        os.environ["GLOO_SOCKET_IFNAME"] = "lo"  # loopback only, whatever the hostname resolves to
    from dsnvo.depth.train import loop as T

    built = []
    real_make_model = T.make_model

    def capture(cfg):  # keep a handle on the model train() builds, to read its weights afterwards
        built.append(real_make_model(cfg))
        return built[-1]

    T.make_model = capture
    cfg = T.TrainOptions(data=data, out=f"{out}/rank{rank}", dataset="synthetic", seqs=["sim00"], encoder="grasp",
                        decoder_width=32, loss="berhu", lr=1e-3, height=64, width=128, batch_size=1, epochs=1,
                        max_steps=2, seed=5, threads=1, save_every=1000, quiet=True)
    summary = T.train(cfg)
    torch.save({"params": {k: v.detach().clone() for k, v in built[0].named_parameters()},
                "state_dict": {k: v.detach().clone() for k, v in built[0].state_dict().items()},
                "summary": summary}, f"{out}/rank{rank}.pt")


def test_two_gloo_ranks_end_with_identical_weights_and_finite_loss(tmp_path):
    import torch.distributed as dist
    import torch.multiprocessing as mp

    if not dist.is_available() or not dist.is_gloo_available():
        pytest.skip("torch.distributed with the gloo backend is not available in this build")
    from dsnvo.data.synthetic import synthesize_sequence

    # 4 frames: each rank takes every 2nd sample of the epoch permutation, so the ranks see
    # different batches and only DDP's gradient all-reduce keeps their weights equal
    synthesize_sequence("sim00", tmp_path / "synth", n_frames=4, size=(128, 64), seed=3)
    mp.spawn(_rank, args=(_free_port(), str(tmp_path / "synth"), str(tmp_path)), nprocs=WORLD, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in range(WORLD))
    for r in (r0, r1):
        s = r["summary"]
        assert s["steps"] == 2 and np.isfinite(s["first_loss"]) and np.isfinite(s["last_loss"]), s
    # the ranks' losses differ (different samples), their parameters do not (all-reduced gradients).
    # Buffers are not compared: DDP broadcasts rank 0's BatchNorm running statistics at the start
    # of each forward, so after the last step each rank holds its own (rank 0's are the ones saved).
    assert r0["summary"]["first_loss"] != r1["summary"]["first_loss"]
    assert len(r0["params"]) == len(r1["params"]) > 10
    for k, a in r0["params"].items():
        assert torch.equal(a, r1["params"][k]), k
    # the weights moved from their initialisation, and rank 0 alone wrote the model
    from dsnvo.depth.train import loop as T

    torch.manual_seed(5)
    init = T.make_model(T.TrainOptions(data="-", out="-", encoder="grasp", decoder_width=32, height=64, width=128))
    moved = [not torch.equal(v, r0["params"][k]) for k, v in init.named_parameters()]
    assert sum(moved) > len(moved) // 2
    assert (tmp_path / "rank0" / "model.pt").is_file() and not (tmp_path / "rank1" / "model.pt").exists()
    from dsnvo.depth.net.checkpoint import load_checkpoint

    saved, _ = load_checkpoint(tmp_path / "rank0" / "model.pt")
    for k, v in saved.state_dict().items():
        assert torch.equal(v, r0["state_dict"][k]), k
