"""Training of the DSN (paper section "Implementation Details").

Separate pieces, composed by :func:`train`:

* :class:`~dsnvo.depth.train.config.TrainOptions` - the options and their defaults;
* :mod:`dsnvo.depth.train.samples` - the data (:func:`load_samples`), online
  augmentation (:func:`augment`) and batch tensors (:func:`make_batch`);
* :func:`make_optimizer` - Adam (lr 1e-4, betas 0.9/0.999, eps 1e-8) with
  polynomial decay ``(1 - step/total)^0.9``;
* :func:`train_step` - one optimisation step with the chosen loss (or 2.5D loss);
* :mod:`dsnvo.depth.net.checkpoint` - resumable checkpoints.

Determinism: the epoch permutation comes from ``default_rng([seed, epoch])`` and
the augmentation / sparse sampling of step ``s`` from ``default_rng([seed, s])``,
so a resumed run sees exactly the batches an uninterrupted one would;
``torch.use_deterministic_algorithms(True, warn_only=True)`` and a fixed thread
count (``--threads``) make CPU runs repeatable.

Multi-GPU: under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped in
DistributedDataParallel and each rank takes every ``world``-th sample of the
permutation; rank 0 alone writes checkpoints and logs.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from dsnvo.core.errors import ConfigError, DataError

from ..net.checkpoint import model_meta, read_checkpoint, save_model, save_training
from ..net.dsn import DSN, build_dsn
from .losses import get_loss
from ..eval.metrics import depth_errors
from .samples import Sample, SampleSet, resize_pair, augment, load_samples, make_batch, parse_seq_spec, zoom_crop  # noqa: F401
from .config import TrainOptions


# --------------------------------------------------------------------------- model / optimiser
def make_model(cfg: TrainOptions) -> DSN:
    """The DSN of ``cfg`` (encoder, decoder width, heads, output mapping); ``cfg.init`` loads the weights that fit."""
    model = build_dsn(cfg.encoder, cfg.decoder_width, cfg.max_depth, bool(cfg.sparse_input), cfg.normals,
                      cfg.output, cfg.min_depth, cfg.uncertainty)
    if cfg.init:
        obj = read_checkpoint(cfg.init)
        own = model.state_dict()
        sd = {k: v.float() if v.is_floating_point() else v for k, v in obj["state_dict"].items()}
        fit = {k: v for k, v in sd.items() if k in own and own[k].shape == v.shape}
        if not fit:
            from dsnvo.core.errors import CheckpointError

            raise CheckpointError(f"{cfg.init}: no weight fits the {cfg.encoder} DSN being trained")
        model.load_state_dict(fit, strict=False)
    return model


def make_optimizer(model, cfg: TrainOptions, total_steps: int):
    """Adam (paper: beta1 0.9, beta2 0.999, eps 1e-8) + polynomial decay with power 0.9."""
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), eps=1e-8)
    total = max(1, int(total_steps))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: max(0.0, 1.0 - min(s, total) / total) ** 0.9 if s < total else 0.0)
    return opt, sched


def compute_loss(model, batch: dict, cfg: TrainOptions, loss_fn):
    """Loss of one batch: the chosen SIDE loss (or the 2.5D loss), plus the
    Laplacian NLL of the uncertainty head when the model has one, plus the stereo
    photometric term (``cfg.photometric``) on the samples with a stereo pair."""
    from .losses import laplace_nll
    from ..net.normals import loss_25d

    out = model(batch["image"], batch.get("sparse"), batch["K"], return_all=True)  # through DDP when wrapped
    depth = out["depth"]
    loss = loss_fn(depth, batch["depth"], batch["mask"])
    if cfg.normals:
        loss = loss_25d(loss, out["normals"], batch["normals"], batch["normals_mask"], cfg.psi)
    if out["log_b"] is not None:
        loss = loss + cfg.nll_weight * laplace_nll(depth, out["log_b"], batch["depth"], batch["mask"])
    if cfg.photometric > 0 and "pair" in batch:
        from .photometric import stereo_photometric_loss

        loss = loss + cfg.photometric * stereo_photometric_loss(
            depth, batch["image"], batch["pair"], batch["pair_shift"], batch["has_pair"])
    return loss, depth


def train_step(model, optimizer, scheduler, batch: dict, cfg: TrainOptions, loss_fn) -> tuple[float, torch.Tensor]:
    """One optimisation step; returns the loss and the predicted depth (B,1,H,W) m. A non-finite loss is a DataError."""
    model.train()
    optimizer.zero_grad(set_to_none=True)
    loss, depth = compute_loss(model, batch, cfg, loss_fn)
    if not torch.isfinite(loss):
        raise DataError(f"non-finite training loss {float(loss)} (check the ground truth in {cfg.data})")
    loss.backward()
    optimizer.step()
    scheduler.step()
    return float(loss.detach()), depth.detach()


def batch_metrics(depth: torch.Tensor, batch: dict) -> dict:
    """SILog, AbsRel, RMSE (m) and delta1 of a batch's prediction on its valid pixels (``log.csv``)."""
    m = batch["mask"]
    p = depth[m].float().cpu().numpy()
    g = batch["depth"][m].float().cpu().numpy()
    e = depth_errors(np.clip(p, 1e-3, None), g)
    return {"silog": e["silog"], "abs_rel": e["abs_rel"], "rmse": e["rmse"], "d1": e["d1"]}


# --------------------------------------------------------------------------- rng state
def rng_state() -> dict:
    """Torch and Python random states, for a resumable checkpoint."""
    import random

    st = random.getstate()
    return {"torch": torch.get_rng_state(), "python": [st[0], list(st[1]), st[2]]}


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` returned (missing parts are left alone)."""
    import random

    if "torch" in state:
        torch.set_rng_state(state["torch"])
    if "python" in state:
        v, s, g = state["python"]
        random.setstate((v, tuple(s), g))


# --------------------------------------------------------------------------- progress
class Progress:
    """Minimal progress bar on stderr; silent when quiet or stderr is not a terminal."""

    def __init__(self, total: int, quiet: bool):
        self.total = total
        self.on = not quiet and sys.stderr.isatty()
        self.t0 = time.time()

    def update(self, step: int, text: str) -> None:
        """Show ``step`` of the total with ``text``."""
        if not self.on:
            return
        frac = step / max(1, self.total)
        bar = "#" * int(30 * frac)
        rate = step / max(1e-9, time.time() - self.t0)
        sys.stderr.write(f"\r[{bar:<30}] {step}/{self.total} {rate:.2f} it/s {text}")
        sys.stderr.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.on:
            sys.stderr.write("\n")


# --------------------------------------------------------------------------- validation
@torch.no_grad()
def predict_samples(model, samples: list, cfg: TrainOptions, batch_size: int = 8):
    """``model`` (eval mode, as it is) on un-augmented ``samples``: the predicted and target depth
    of every valid target pixel (1-D arrays) and the per-batch Laplacian NLL (empty without an
    uncertainty head)."""
    from .losses import laplace_nll

    dev = next(model.parameters()).device
    ps, gs, nll = [], [], []
    for i in range(0, len(samples), batch_size):
        b = make_batch(samples[i : i + batch_size], cfg, np.random.default_rng(0), train=False)
        b = {k: v.to(dev) for k, v in b.items()}
        out = model(b["image"], b.get("sparse"), b["K"], return_all=True)
        m = b["mask"]
        ps.append(out["depth"][m].cpu().numpy())
        gs.append(b["depth"][m].cpu().numpy())
        if out["log_b"] is not None:
            nll.append(float(laplace_nll(out["depth"], out["log_b"], b["depth"], m)))
    return np.concatenate(ps), np.concatenate(gs), nll


class Validator:
    """Validation during training, written to ``val.csv``.

    * the held-out frames (``val_frac``): AbsRel, delta1 and (with the
      uncertainty head) the Laplacian NLL against their targets at input size;
    * ``val_lidar``: a KITTI-Depth folder of real LiDAR, through the same
      provider code as ``dsnvo depth-eval`` (full resolution, Garg crop), with the
      median pred/true per range bin. It is reported, never used to pick a model:
      ``best.pt`` is the lowest AbsRel on the held-out frames.
    """

    def __init__(self, cfg: TrainOptions, val: list, path: Path, resume: bool):
        self.cfg, self.val = cfg, val
        self.best: dict | None = None
        self.path = path
        self.fields = ["step", "val_abs_rel", "val_d1", "val_nll", "lidar_abs_rel", "lidar_d1",
                       "lidar_ratio_0_10", "lidar_ratio_10_20", "lidar_ratio_20_40", "lidar_ratio_40_80"]
        if resume and path.exists():
            # a resumed run keeps the best model of before the interruption (best.pt is not overwritten by a worse one)
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if r.get("val_abs_rel")]
            if rows:
                r = min(rows, key=lambda r: float(r["val_abs_rel"]))
                self.best = {k: (int(v) if k == "step" else float(v)) for k, v in r.items() if v != ""}
        else:
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.fields).writeheader()

    @torch.no_grad()
    def run(self, model, meta: dict, step: int) -> bool:
        """Validate; True when this is the best model so far (held-out AbsRel)."""
        was = model.training
        model.eval()
        row: dict = {"step": step}
        if self.val:
            p, g, nll = predict_samples(model, self.val, self.cfg)
            e = depth_errors(np.clip(p, 1e-3, None), g)
            row.update(val_abs_rel=e["abs_rel"], val_d1=e["d1"], val_nll=float(np.mean(nll)) if nll else "")
        if self.cfg.val_lidar:
            from ..eval.evaluate import evaluate_provider, kitti_depth_items
            from ..providers import DSNProvider

            prov = DSNProvider.from_model(model, meta)
            m = evaluate_provider(prov, kitti_depth_items(self.cfg.val_lidar), bins=True)
            row.update(lidar_abs_rel=m["abs_rel"], lidar_d1=m["d1"])
            for b in m["bins"]:
                row[f"lidar_ratio_{int(b['lo'])}_{int(b['hi'])}"] = b["ratio"]
        model.train(was)
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields).writerow(
                {k: (f"{v:.5g}" if isinstance(v, float) else v) for k, v in row.items()})
        score = row.get("val_abs_rel")
        if score is None:
            return False
        if self.best is None or score < self.best["val_abs_rel"]:
            self.best = {k: v for k, v in row.items() if v != ""}
            return True
        return False


# --------------------------------------------------------------------------- main loop
def _dist_env():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    return world, rank, local


def train(cfg: TrainOptions) -> dict:
    """Train (or resume) a DSN; returns a summary dict. Writes into ``cfg.out``:
    ``last.pt`` (resumable), ``model.pt`` (weights + metadata), ``log.csv``."""
    cfg.check()
    world, rank, local = _dist_env()
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    if torch.cuda.is_available():
        device = torch.device("cuda", local if world > 1 else 0)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    if world > 1:
        import torch.distributed as dist

        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data = load_samples(cfg)
    samples, source = data.train, data.source
    per_rank = len(samples) // world
    steps_per_epoch = max(1, per_rank // cfg.batch_size)
    total = cfg.epochs * steps_per_epoch
    if cfg.max_steps is not None:
        total = min(total, int(cfg.max_steps)) if cfg.epochs else int(cfg.max_steps)

    model = make_model(cfg).to(device)
    opt, sched = make_optimizer(model, cfg, total)
    loss_fn = get_loss(cfg.loss, cfg.attention, beta=10.0 if cfg.indoor else 1.0, lam=cfg.silog_lambda)
    step = 0
    last = out / "last.pt"
    if cfg.resume:
        if not last.exists():
            raise ConfigError(f"{last}: nothing to resume (no checkpoint in --out)")
        obj = read_checkpoint(last)
        if obj["meta"].get("encoder") != cfg.encoder:
            raise ConfigError(f"{last}: checkpoint encoder {obj['meta'].get('encoder')} != --encoder {cfg.encoder}")
        model.load_state_dict(obj["state_dict"])
        opt.load_state_dict(obj["optimizer"])
        sched.load_state_dict(obj["scheduler"])
        step = int(obj["step"])
        set_rng_state(obj.get("rng", {}))
    net = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None)

    fx_mean = float(np.mean([np.sqrt(s.K[0] * s.K[1]) for s in samples]))
    grey = all(np.array_equal(s.rgb[..., 0], s.rgb[..., 1]) and np.array_equal(s.rgb[..., 0], s.rgb[..., 2]) for s in samples)
    meta = model_meta(
        model, (cfg.height, cfg.width), command=cfg.command, seed=cfg.seed, fx_px=fx_mean, loss=cfg.loss, data=source,
        input_mode="grey" if grey else "rgb", init=cfg.init, trained_on=data.trained_on,
        validation=f"last {cfg.val_frac:.0%} of each stereo-target sequence ({len(data.val)} frames)" if data.val else "none",
        sgbm_kept=data.kept,
    )
    validator = Validator(cfg, data.val, out / "val.csv", cfg.resume) if rank == 0 and (data.val or cfg.val_lidar) else None
    log_path = out / "log.csv"
    fields = ["step", "epoch", "loss", "lr", "silog", "abs_rel", "rmse", "d1", "seconds"]
    if rank == 0:
        new = not (cfg.resume and log_path.exists())
        logf = open(log_path, "w" if new else "a", newline="")
        writer = csv.DictWriter(logf, fieldnames=fields)
        if new:
            writer.writeheader()
    bar = Progress(total, cfg.quiet or rank != 0)
    t0 = time.time()
    losses = []
    try:
        while step < total:
            epoch = step // steps_per_epoch
            perm = np.random.default_rng([cfg.seed, epoch]).permutation(len(samples))[rank::world]
            k = step % steps_per_epoch
            idx = perm[k * cfg.batch_size : (k + 1) * cfg.batch_size]
            rng = np.random.default_rng([cfg.seed, step, rank])
            batch = {kk: v.to(device) for kk, v in make_batch([samples[i] for i in idx], cfg, rng).items()}
            loss, depth = train_step(net, opt, sched, batch, cfg, loss_fn)
            losses.append(loss)
            step += 1
            if rank == 0:
                row = {"step": step, "epoch": epoch, "loss": loss, "lr": opt.param_groups[0]["lr"], "seconds": time.time() - t0}
                row.update(batch_metrics(depth, batch))
                writer.writerow({k2: (f"{v:.6g}" if isinstance(v, float) else v) for k2, v in row.items()})
                logf.flush()
                bar.update(step, f"loss {loss:.4f}")
                if step % cfg.save_every == 0 or step == total:
                    save_training(last, model, opt, sched, epoch, step, rng_state(), meta)
                if validator is not None and (step % cfg.val_every == 0 or step == total):
                    if validator.run(model, meta, step):
                        save_model(out / "best.pt", model, meta | {"steps": step, "val": validator.best}, half=cfg.half)
    finally:
        bar.close()
        if rank == 0:
            logf.close()
    if rank == 0:
        save_training(last, model, opt, sched, step // steps_per_epoch, step, rng_state(), meta)
        save_model(out / "model.pt", model, meta | {"steps": step}, half=cfg.half)
    if world > 1:
        import gc

        import torch.distributed as dist

        # Teardown order: every rank done, then the DDP wrapper (its Reducer holds the process
        # group) freed while the group is still registered, then the group destroyed. Freeing the
        # Reducer last made ~ProcessGroupGloo join its worker thread with the GIL held while that
        # thread needed the GIL to free a finished all-reduce: a deadlock seen once in six CI runs
        # (tests/depth/test_train_ddp.py hung in pybind11 dealloc of the Reducer).
        dist.barrier()
        del net
        gc.collect()
        dist.destroy_process_group()
    return {
        "steps": step,
        "val": validator.best if validator is not None else None,
        "sgbm_kept": data.kept,
        "first_loss": losses[0] if losses else float("nan"),
        "last_loss": losses[-1] if losses else float("nan"),
        "mean_last_10": float(np.mean(losses[-10:])) if losses else float("nan"),
        "source": source,
        "out": str(out),
        "device": str(device),
    }


def calibrate_checkpoint(ckpt, cfg, out, fit_on: str = "train", lo: float = 2.0) -> dict:
    """Fit the calibration of ``ckpt`` on the frames of ``cfg`` (a TrainOptions) and write the
    checkpoint with ``meta["calibration"]`` to ``out``.

    ``fit_on="train"``: the training frames (the validation split left out): undoes a bias the
    network keeps on what it saw. ``fit_on="val"``: the held-out validation split of the real
    sequences (never trained on, never evaluation data): undoes the bias the network has on
    frames it has *not* seen, which is what it meets in use (a network that fits its training
    frames shows no bias there; see ``docs/models.md``). ``lo``: true depths
    below it are left out of the fit (below the first knot the map keeps its end factor)."""
    from ..net.calibration import fit_range_calibration
    from ..net.checkpoint import load_checkpoint, save_model

    if fit_on not in ("train", "val"):
        raise ValueError(f"fit_on must be 'train' or 'val', not {fit_on!r}")
    model, meta = load_checkpoint(ckpt)
    data = load_samples(cfg)
    samples = data.train if fit_on == "train" else data.val
    if not samples:
        raise ValueError(f"no {fit_on} frames to fit the calibration on (val needs a real sequence and --val-frac > 0)")
    pred, gt, _ = predict_samples(model, samples, cfg)
    cal = fit_range_calibration(pred, gt, lo=lo)
    cal["fitted_on"] = f"{fit_on} frames of {data.source}"
    meta = dict(meta, calibration=cal)
    save_model(out, model, meta)
    return cal
