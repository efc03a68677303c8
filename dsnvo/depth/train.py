"""Training of the DSN (paper section "Implementation Details").

Separate pieces, composed by :func:`train`:

* :func:`load_samples` - the data: ``(rgb uint8 (H,W,3), depth float32 (H,W) m,
  intrinsics (fx,fy,cx,cy) px)`` at the training size, from synthetic /
  KITTI-odometry sequences (:class:`dsnvo.data.kitti.KittiOdometry`; target
  ``frame.depth_gt`` or SGBM stereo pseudo ground truth) or a KITTI-Depth folder;
* :func:`augment` - online augmentation: horizontal flip (p 0.5), rotation in
  +-1 deg outdoors / +-2.5 deg indoors, brightness [0.75, 1.25], colour
  [0.9, 1.1] and contrast [0.9, 1.1], each with p 0.5;
* :func:`make_batch` - batch tensors (+ sparse input, + GT normals);
* :func:`make_optimizer` - Adam (lr 1e-4, betas 0.9/0.999, eps 1e-8) with
  polynomial decay ``(1 - step/total)^0.9``;
* :func:`train_step` - one optimisation step with the chosen loss (or 2.5D loss);
* :mod:`dsnvo.depth.checkpoint` - resumable checkpoints.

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
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dsnvo.core.errors import ConfigError, DataError

from .checkpoint import model_meta, read_checkpoint, save_model, save_training
from .dsn import DSN, build_dsn
from .losses import get_loss
from .metrics import depth_errors


@dataclass
class TrainConfig:
    """Options of ``dsnvo train`` (defaults as in the paper where it gives them)."""

    data: str
    out: str
    dataset: str = "synthetic"
    seqs: list = field(default_factory=list)
    encoder: str = "model1"
    decoder_width: int | None = None
    loss: str = "silog+"
    attention: bool = False
    normals: bool = False
    psi: float = 1.0  #: weight of the normals term of the 2.5D loss
    sparse_input: int = 0  #: average number of sparse samples d (0 = RGB only)
    epochs: int = 50
    batch_size: int = 16
    lr: float = 1e-4
    height: int = 128
    width: int = 416
    max_depth: float = 80.0
    max_steps: int | None = None
    resume: bool = False
    init: str | None = None
    seed: int = 0
    threads: int | None = None
    target: str = "gt"  #: "gt" (frame.depth_gt), "stereo" (SGBM pseudo ground truth), "auto" (gt where present, else SGBM)
    max_frames: int | None = None  #: per sequence
    frame_step: int = 1
    save_every: int = 200  #: steps between resumable checkpoints
    half: bool = False  #: write model.pt weights as float16
    quiet: bool = False
    command: str = ""
    output: str = "log"  #: DSN output mapping: "log" (log-spaced, default) or "sigmoid" (the paper's sigmoid x max_depth)
    min_depth: float = 0.5  #: lower end of the "log" output (metres)
    uncertainty: bool = False  #: train the log-variance head with the Laplacian NLL (weight nll_weight)
    nll_weight: float = 1.0
    zoom: float = 1.0  #: max zoom of the scale augmentation (>1: zoom in by U(1, zoom), crop, depth / zoom)
    val_frac: float = 0.0  #: hold out the last fraction of every stereo-target (real) sequence for validation
    val_every: int = 250  #: steps between validations (val.csv; best.pt = lowest validation AbsRel)
    val_lidar: str | None = None  #: a KITTI-Depth folder (real LiDAR) also evaluated at every validation (never trained on)

    @property
    def indoor(self) -> bool:
        return self.max_depth <= 10.0


# --------------------------------------------------------------------------- data
@dataclass
class Sample:
    rgb: np.ndarray  #: (H, W, 3) uint8
    depth: np.ndarray  #: (H, W) float32 metres, 0 = invalid
    K: tuple  #: (fx, fy, cx, cy) px at this size


def _resize_pair(rgb, depth, cam, height, width):
    import cv2

    rgb_r = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    depth_r = cv2.resize(depth.astype(np.float32), (width, height), interpolation=cv2.INTER_NEAREST)
    c = cam.resized(width, height)
    return Sample(rgb_r, depth_r, (c.fx, c.fy, c.cx, c.cy))


def parse_seq_spec(spec: str) -> tuple[str, int]:
    """``SEQ`` or ``SEQ@STEP`` (use every STEP-th frame of that sequence, times ``--frame-step``)."""
    name, _, step = spec.partition("@")
    try:
        k = int(step) if step else 1
    except ValueError:
        raise ConfigError(f"--seqs entry {spec!r}: the stride after @ must be an integer") from None
    if k < 1 or not name:
        raise ConfigError(f"--seqs entry {spec!r}: expected SEQ or SEQ@STEP with STEP >= 1")
    return name, k


@dataclass
class SampleSet:
    """What :func:`load_samples` returns."""

    train: list
    val: list
    source: str
    trained_on: list  #: [{"root", "seq", "frames": [a, b], "target"}] (frame indices a <= i < b, before striding)
    kept: dict  #: per stereo sequence: mean fraction of pixels the SGBM filters keep


def load_samples(cfg: TrainConfig) -> SampleSet:
    """Samples at ``cfg.height x cfg.width``: training set, validation set and provenance.

    Real sequences (stereo targets) lose their last ``val_frac`` of frames to the
    validation set; synthetic sequences with ground truth are all training data.
    """
    from .providers import StereoProvider, frame_rgb

    if cfg.dataset == "kitti-depth":
        from dsnvo.data.kitti_depth import KittiDepthSamples

        ds = KittiDepthSamples(cfg.data)
        out = [_resize_pair(rgb, d.depth, cam, cfg.height, cfg.width) for _, rgb, d, cam in ds]
        return SampleSet(out, [], f"kitti-depth {cfg.data} ({len(out)} frames)",
                         [{"root": str(Path(cfg.data).resolve()), "seq": "kitti-depth", "frames": [0, len(out)], "target": "lidar"}], {})
    if cfg.dataset not in ("synthetic", "kitti-odometry"):
        raise ConfigError(f"unknown dataset {cfg.dataset!r}")
    if not cfg.seqs:
        raise ConfigError("--seqs is required for synthetic / kitti-odometry training")
    from dsnvo.data.kitti import KittiOdometry

    stereo = StereoProvider(max_depth=cfg.max_depth) if cfg.target in ("stereo", "auto") else None
    train_s: list[Sample] = []
    val_s: list[Sample] = []
    kinds: set[str] = set()
    trained_on, kept = [], {}
    for spec in cfg.seqs:
        seq, stride = parse_seq_spec(spec)
        ds = KittiOdometry(cfg.data, seq)
        cam = ds.camera
        n_total = len(ds)
        step = stride * max(1, cfg.frame_step)
        items, kinds_seq, fracs = [], set(), []
        for k, fr in enumerate(ds.iter_frames()):
            if cfg.max_frames is not None and len(items) >= cfg.max_frames:
                break
            if k % step or not hasattr(fr, "image"):
                continue  # skipped by stride, or a DroppedFrame
            if cfg.target == "auto" and fr.depth_gt is not None:
                target, kind = fr.depth_gt.depth, "ground-truth depth"
            elif stereo is not None:
                target, kind = stereo.predict(fr, cam).depth, "SGBM stereo depth"
                fracs.append(stereo.last_kept)
            elif fr.depth_gt is not None:
                target, kind = fr.depth_gt.depth, "ground-truth depth"
            else:
                raise DataError(f"{cfg.data}: sequence {seq} frame {fr.index} has no ground-truth depth (use --target stereo)")
            kinds_seq.add(kind)
            items.append((fr.index, _resize_pair(frame_rgb(fr), target, cam, cfg.height, cfg.width)))
        kinds |= kinds_seq
        if not items:
            continue
        n_val = int(round(cfg.val_frac * n_total)) if "SGBM stereo depth" in kinds_seq else 0
        cut = n_total - n_val
        tr = [smp for i, smp in items if i < cut]
        val_s += [smp for i, smp in items if i >= cut]
        train_s += tr
        last = max(i for i, _ in items if i < cut) + 1 if tr else 0
        trained_on.append({"root": str(Path(cfg.data).resolve()), "seq": seq, "seq_dir": str(ds.seq_dir.resolve()),
                           "frames": [0, last], "stride": step,
                           "target": " + ".join(sorted(kinds_seq))})
        if fracs:
            kept[seq] = float(np.mean(fracs))
    if not train_s:
        raise DataError(f"{cfg.data}: no frames in sequences {','.join(cfg.seqs)}")
    tgt = " + ".join(sorted(kinds))
    src = f"{cfg.dataset} {cfg.data} seqs {','.join(cfg.seqs)} ({len(train_s)} training + {len(val_s)} validation frames, target {tgt})"
    return SampleSet(train_s, val_s, src, trained_on, kept)


def zoom_crop(rgb: np.ndarray, depth: np.ndarray, K, z: float, rng: np.random.Generator):
    """Scale augmentation consistent with a fixed-focal network.

    The image is enlarged by ``z`` and cropped back to its size: it looks like the
    scene through a ``z`` times longer lens. A network that infers depth from
    apparent size for one focal length must then answer ``depth / z`` (an object
    of size S at depth Z spans ``z f S / Z = f S / (Z / z)`` pixels), which is
    also what the provider's ``f_in / f_train`` correction assumes. The crop keeps
    the horizon row (``cy``) within +-2 % of the height, so the ground plane
    still meets the image where a level camera sees it.
    """
    import cv2

    h, w = depth.shape
    fx, fy, cx, cy = K
    W, H = int(round(w * z)), int(round(h * z))
    big = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_LINEAR)
    dbig = cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)
    x0 = int(rng.integers(0, W - w + 1))
    y_c = int(round(cy * z - cy))  # keeps the principal point's row
    y0 = int(np.clip(y_c + rng.integers(-int(0.02 * h), int(0.02 * h) + 1), 0, H - h))
    rgb = big[y0 : y0 + h, x0 : x0 + w]
    depth = dbig[y0 : y0 + h, x0 : x0 + w] / z
    return rgb, depth, (fx * z, fy * z, cx * z - x0, cy * z - y0)


def augment(s: Sample, rng: np.random.Generator, indoor: bool = False, zoom: float = 1.0) -> Sample:
    """Online augmentation of the paper (flip, rotation, brightness, colour, contrast),
    plus the focal-consistent zoom of :func:`zoom_crop` when ``zoom > 1`` (p 0.5)."""
    import cv2

    rgb = s.rgb.astype(np.float32) / 255.0
    depth = s.depth
    fx, fy, cx, cy = s.K
    h, w = depth.shape
    if zoom > 1.0 and rng.random() < 0.5:
        rgb, depth, (fx, fy, cx, cy) = zoom_crop(rgb, depth, s.K, float(rng.uniform(1.0, zoom)), rng)
    if rng.random() < 0.5:
        rgb = rgb[:, ::-1]
        depth = depth[:, ::-1]
        cx = w - 1 - cx
    lim = 2.5 if indoor else 1.0
    angle = rng.uniform(-lim, lim)
    M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle, 1.0)
    rgb = cv2.warpAffine(np.ascontiguousarray(rgb), M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    depth = cv2.warpAffine(np.ascontiguousarray(depth), M, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
    if rng.random() < 0.5:
        rgb = rgb * rng.uniform(0.75, 1.25)
    if rng.random() < 0.5:
        rgb = rgb * rng.uniform(0.9, 1.1, size=3)[None, None, :]
    if rng.random() < 0.5:
        mean = rgb.mean()
        rgb = (rgb - mean) * rng.uniform(0.9, 1.1) + mean
    return Sample(np.clip(rgb, 0.0, 1.0).astype(np.float32), depth.astype(np.float32), (fx, fy, cx, cy))


def make_batch(samples: list[Sample], cfg: TrainConfig, rng: np.random.Generator, train: bool = True) -> dict:
    """Tensors: image (B,3,H,W) [0,1], depth (B,1,H,W) m, mask, K (B,4), sparse, normals."""
    from .normals import normals_from_depth
    from .sparse import sample_sparse

    items = [augment(s, rng, cfg.indoor, cfg.zoom) if train else s for s in samples]
    img = np.stack([(it.rgb if it.rgb.dtype == np.float32 else it.rgb.astype(np.float32) / 255.0) for it in items])
    dep = np.stack([it.depth for it in items])[:, None]
    batch = {
        "image": torch.from_numpy(np.ascontiguousarray(img)).permute(0, 3, 1, 2).contiguous(),
        "depth": torch.from_numpy(np.ascontiguousarray(dep)),
        "K": torch.tensor([it.K for it in items], dtype=torch.float32),
    }
    batch["mask"] = (batch["depth"] > 1e-3) & (batch["depth"] < cfg.max_depth)
    if cfg.sparse_input:
        sp = np.stack([sample_sparse(np.where(it.depth < cfg.max_depth, it.depth, 0), cfg.sparse_input, rng) for it in items])
        batch["sparse"] = torch.from_numpy(sp[:, None])
    if cfg.normals:
        ns = np.stack([normals_from_depth(it.depth, *it.K) for it in items])  # (B,H,W,3)
        nt = torch.from_numpy(np.nan_to_num(ns)).permute(0, 3, 1, 2).contiguous()
        batch["normals"] = nt
        batch["normals_mask"] = torch.from_numpy(np.all(np.isfinite(ns), -1))[:, None] & batch["mask"]
    return batch


# --------------------------------------------------------------------------- model / optimiser
def make_model(cfg: TrainConfig) -> DSN:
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


def make_optimizer(model, cfg: TrainConfig, total_steps: int):
    """Adam (paper: beta1 0.9, beta2 0.999, eps 1e-8) + polynomial decay with power 0.9."""
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, betas=(0.9, 0.999), eps=1e-8)
    total = max(1, int(total_steps))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: max(0.0, 1.0 - min(s, total) / total) ** 0.9 if s < total else 0.0)
    return opt, sched


def compute_loss(model, batch: dict, cfg: TrainConfig, loss_fn):
    """Loss of one batch: the chosen SIDE loss (or the 2.5D loss), plus the
    Laplacian NLL of the uncertainty head when the model has one."""
    from .losses import laplace_nll
    from .normals import loss_25d

    out = model(batch["image"], batch.get("sparse"), batch["K"], return_all=True)  # through DDP when wrapped
    depth = out["depth"]
    loss = loss_fn(depth, batch["depth"], batch["mask"])
    if cfg.normals:
        loss = loss_25d(loss, out["normals"], batch["normals"], batch["normals_mask"], cfg.psi)
    if out["log_b"] is not None:
        loss = loss + cfg.nll_weight * laplace_nll(depth, out["log_b"], batch["depth"], batch["mask"])
    return loss, depth


def train_step(model, optimizer, scheduler, batch: dict, cfg: TrainConfig, loss_fn) -> tuple[float, torch.Tensor]:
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
    m = batch["mask"]
    p = depth[m].float().cpu().numpy()
    g = batch["depth"][m].float().cpu().numpy()
    e = depth_errors(np.clip(p, 1e-3, None), g)
    return {"silog": e["silog"], "abs_rel": e["abs_rel"], "rmse": e["rmse"], "d1": e["d1"]}


# --------------------------------------------------------------------------- rng state
def rng_state() -> dict:
    import random

    st = random.getstate()
    return {"torch": torch.get_rng_state(), "python": [st[0], list(st[1]), st[2]]}


def set_rng_state(state: dict) -> None:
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
        if not self.on:
            return
        frac = step / max(1, self.total)
        bar = "#" * int(30 * frac)
        rate = step / max(1e-9, time.time() - self.t0)
        sys.stderr.write(f"\r[{bar:<30}] {step}/{self.total} {rate:.2f} it/s {text}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.on:
            sys.stderr.write("\n")


# --------------------------------------------------------------------------- validation
@torch.no_grad()
def predict_samples(model, samples: list, cfg: TrainConfig, batch_size: int = 8):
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

    def __init__(self, cfg: TrainConfig, val: list, path: Path, resume: bool):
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
            from .evaluate import evaluate_provider, kitti_depth_items
            from .providers import DSNProvider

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


def train(cfg: TrainConfig) -> dict:
    """Train (or resume) a DSN; returns a summary dict. Writes into ``cfg.out``:
    ``last.pt`` (resumable), ``model.pt`` (weights + metadata), ``log.csv``."""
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
    loss_fn = get_loss(cfg.loss, cfg.attention, beta=10.0 if cfg.indoor else 1.0)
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
        import torch.distributed as dist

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


def config_from_args(args) -> TrainConfig:
    seqs = [s.strip() for s in (args.seqs or "").split(",") if s.strip()]
    return TrainConfig(
        data=args.data,
        out=args.out,
        dataset=args.dataset,
        seqs=seqs,
        encoder=args.encoder,
        decoder_width=args.decoder_width,
        loss=args.loss,
        attention=args.attention,
        normals=args.normals,
        sparse_input=args.sparse_input,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        height=args.height,
        width=args.width,
        max_depth=args.max_depth,
        max_steps=args.max_steps,
        resume=args.resume,
        init=args.init,
        seed=args.seed,
        threads=getattr(args, "threads", None),
        target=getattr(args, "target", "gt"),
        max_frames=getattr(args, "max_frames", None),
        frame_step=getattr(args, "frame_step", 1),
        save_every=getattr(args, "save_every", 200),
        half=getattr(args, "half", False),
        output=getattr(args, "output", "log"),
        min_depth=getattr(args, "min_depth", 0.5),
        uncertainty=getattr(args, "uncertainty", False),
        nll_weight=getattr(args, "nll_weight", 1.0),
        zoom=getattr(args, "zoom", 1.0),
        val_frac=getattr(args, "val_frac", 0.0),
        val_every=getattr(args, "val_every", 250),
        val_lidar=getattr(args, "val_lidar", None),
        quiet=args.quiet,
        command=command_line(args),
    )


def command_line(args) -> str:
    """The ``dsnvo train`` command equivalent to the parsed ``args`` (recorded in checkpoints)."""
    parts = ["dsnvo", "train"]
    for k, v in sorted(vars(args).items()):
        if k in ("func", "command") or v is None or v is False:
            continue
        flag = "--" + k.replace("_", "-")
        parts += [flag] if v is True else [flag, shlex.quote(str(v))]
    return " ".join(parts)


def train_cli(args) -> str:
    """``dsnvo train``: validate options, train, return a summary."""
    cfg = config_from_args(args)
    if cfg.height % 32 or cfg.width % 32:
        raise ConfigError(f"--height/--width must be multiples of 32, got {cfg.height}x{cfg.width}")
    if cfg.batch_size < 1 or cfg.epochs < 0:
        raise ConfigError("--batch-size must be >= 1 and --epochs >= 0")
    if cfg.target not in ("gt", "stereo", "auto"):
        raise ConfigError(f"--target must be gt, stereo or auto, got {cfg.target!r}")
    r = train(cfg)
    return (
        f"trained {r['steps']} steps on {r['device']} ({r['source']}); loss {r['first_loss']:.4f} -> "
        f"{r['mean_last_10']:.4f} (mean of last 10); checkpoints in {r['out']}"
    )
