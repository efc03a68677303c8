"""Options of ``dsnvo train``: the one place their defaults are written.

Torch-free, so the command-line parser (:mod:`dsnvo.cli.parser`) takes its
``train`` defaults and help from here without importing the network code. Each
field's documentation is the string literal after it (what
:func:`dsnvo.core.config.field_docs` reads).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from dsnvo.core.errors import ConfigError


@dataclass
class TrainConfig:
    """Options of ``dsnvo train`` (defaults as in the paper where it gives them)."""

    data: str
    """Training root (KITTI-Depth folder or KITTI Odometry / synthetic root)."""
    out: str
    """Checkpoint directory (last.pt, model.pt, best.pt, log.csv, val.csv)."""
    dataset: str = "synthetic"
    """Layout of the training data: kitti-depth, kitti-odometry or synthetic."""
    seqs: list = field(default_factory=list)
    """Sequences for kitti-odometry/synthetic (SEQ or SEQ@STEP)."""
    encoder: str = "model1"
    """DSN encoder (dsnvo.depth.encoders.ENCODERS; dsnvo depth info lists them)."""
    decoder_width: int | None = None
    """Decoder channels, a multiple of 16 (default: the encoder's width in the paper's table)."""
    loss: str = "silog+"
    """SIDE loss (dsnvo.depth.losses.LOSSES: silog, silog+, huber, berhu, silog+rb, l1, l2, l1+, ...)."""
    attention: bool = False
    """Wrap the loss in the attention loss L_a."""
    normals: bool = False
    """Surface-normals head and the 2.5D loss."""
    psi: float = 1.0
    """Weight of the normals term of the 2.5D loss."""
    sparse_input: int = 0
    """Average number of sparse depth samples d given to the network (0 = RGB only)."""
    epochs: int = 50
    """Training epochs."""
    batch_size: int = 16
    """Samples per batch."""
    lr: float = 1e-4
    """Adam learning rate (polynomial decay, power 0.9)."""
    height: int = 128
    """Training image height (px, multiple of 32)."""
    width: int = 416
    """Training image width (px, multiple of 32)."""
    max_depth: float = 80.0
    """Largest depth (m); <= 10 m counts as indoors (rotation +-2.5 deg, BerHu beta 10)."""
    max_steps: int | None = None
    """Stop after this many steps (default: epochs x steps per epoch)."""
    resume: bool = False
    """Continue from OUT/last.pt."""
    init: str | None = None
    """Initialise weights from this checkpoint (fine-tuning)."""
    seed: int = 0
    """Seed of the permutation, augmentation and torch."""
    threads: int | None = None
    """Torch CPU threads (fixed for repeatable runs)."""
    target: str = "gt"
    """Training target: gt (frame.depth_gt), stereo (SGBM pseudo ground truth), auto (gt where present, else SGBM)."""
    max_frames: int | None = None
    """Frames per sequence."""
    frame_step: int = 1
    """Use every N-th frame."""
    save_every: int = 200
    """Steps between resumable checkpoints."""
    half: bool = False
    """Store model.pt weights as float16."""
    quiet: bool = False
    """No progress bar."""
    command: str = ""
    """The command line, recorded in the checkpoints."""
    output: str = "log"
    """DSN output mapping: log (log-spaced between min_depth and max_depth) or sigmoid (the paper's sigmoid x max_depth)."""
    min_depth: float = 0.5
    """Lower end of the log output (m)."""
    uncertainty: bool = False
    """Train a per-pixel uncertainty head (log-variance, Laplacian NLL with weight nll_weight)."""
    nll_weight: float = 1.0
    """Weight of the uncertainty NLL term."""
    zoom: float = 1.0
    """Max zoom of the focal-consistent scale augmentation (> 1: zoom in by U(1, zoom), crop, depth / zoom; 1 = off)."""
    val_frac: float = 0.0
    """Hold out the last fraction of every stereo-target (real) sequence for validation."""
    val_every: int = 250
    """Steps between validations (val.csv; best.pt = lowest validation AbsRel)."""
    val_lidar: str | None = None
    """KITTI-Depth folder of real LiDAR evaluated at every validation (never trained on)."""

    @property
    def indoor(self) -> bool:
        """Indoor scene scale (``max_depth`` <= 10 m)."""
        return self.max_depth <= 10.0

    def check(self) -> None:
        """:class:`ConfigError` for options :func:`dsnvo.depth.train.train` cannot run with."""
        if self.height % 32 or self.width % 32:
            raise ConfigError(f"--height/--width must be multiples of 32, got {self.height}x{self.width}")
        if self.batch_size < 1 or self.epochs < 0:
            raise ConfigError("--batch-size must be >= 1 and --epochs >= 0")
        if self.target not in ("gt", "stereo", "auto"):
            raise ConfigError(f"--target must be gt, stereo or auto, got {self.target!r}")


def train_default(name: str):
    """Default of :class:`TrainConfig` field ``name`` (what the ``train`` parser shows and uses)."""
    f = TrainConfig.__dataclass_fields__[name]
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    raise KeyError(f"TrainConfig.{name} has no default")
