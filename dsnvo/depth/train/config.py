"""Options of ``dsnvo train``: the one place their defaults are written.

Torch-free, so the command-line parser (:mod:`dsnvo.cli.parser`) takes its
``train`` defaults and help from here without importing the network code. Each
field's documentation is a ``name : text`` entry of :class:`TrainOptions`'s
docstring (what :func:`dsnvo.core.config.field_docs` reads).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from dsnvo.core.errors import ConfigError


@dataclass
class TrainOptions:
    """Options of ``dsnvo train`` (defaults as in the paper where it gives them).

    data : Training root (KITTI-Depth folder or KITTI Odometry / synthetic root).
    out : Checkpoint directory (last.pt, model.pt, best.pt, log.csv, val.csv).
    dataset : Layout of the training data: kitti-depth, kitti-odometry, kitti-raw or synthetic.
    seqs : Sequences for kitti-odometry/synthetic, raw drives for kitti-raw (SEQ or SEQ@STEP).
    encoder : DSN encoder (dsnvo.depth.net.encoders.ENCODERS; dsnvo depth info lists them).
    decoder_width : Decoder channels, a multiple of 16 (default: the encoder's width in the paper's table).
    loss : SIDE loss (dsnvo.depth.train.losses.LOSSES: silog, silog+, huber, berhu, silog+rb, l1, l2, l1+, ...).
    attention : Wrap the loss in the attention loss L_a.
    normals : Surface-normals head and the 2.5D loss.
    psi : Weight of the normals term of the 2.5D loss.
    sparse_input : Average number of sparse depth samples d given to the network (0 = RGB only).
    epochs : Training epochs.
    batch_size : Samples per batch.
    lr : Adam learning rate (polynomial decay, power 0.9).
    height : Training image height (px, multiple of 32).
    width : Training image width (px, multiple of 32).
    max_depth : Largest depth (m); <= 10 m counts as indoors (rotation +-2.5 deg, BerHu beta 10).
    max_steps : Stop after this many steps (default: epochs x steps per epoch).
    resume : Continue from OUT/last.pt.
    init : Initialise weights from this checkpoint (fine-tuning).
    seed : Seed of the permutation, augmentation and torch.
    threads : Torch CPU threads (fixed for repeatable runs).
    target : Training target: gt (frame.depth_gt), lidar (a raw drive's projected LiDAR; frames without a scan
        are skipped; the same as gt there), stereo (SGBM pseudo ground truth), auto (gt / LiDAR where present,
        else SGBM).
    max_frames : Frames per sequence.
    frame_step : Use every N-th frame.
    save_every : Steps between resumable checkpoints.
    half : Store model.pt weights as float16.
    quiet : No progress bar.
    command : The command line, recorded in the checkpoints.
    output : DSN output mapping: log (log-spaced between min_depth and max_depth) or sigmoid (the paper's
        sigmoid x max_depth).
    min_depth : Lower end of the log output (m).
    uncertainty : Train a per-pixel uncertainty head (log-variance, Laplacian NLL with weight nll_weight).
    nll_weight : Weight of the uncertainty NLL term.
    zoom : Max zoom of the focal-consistent scale augmentation (> 1: zoom in by U(1, zoom), crop, depth / zoom;
        1 = off).
    aug_brightness : Largest gain of the brightness augmentation (:func:`~dsnvo.depth.train.samples.augment`;
        1.25 = the paper's U(0.75, 1.25)).
    aug_gamma : Largest gamma (and 1 / gamma) of the gamma augmentation (1 = off).
    silog_lambda : lambda of the scale-invariant losses (silog, silog+, silog+rb; the paper's 0.85):
        the weight ``1 - lambda`` of the squared mean log error, i.e. of a scale error of the whole
        batch; 0 penalises it as much as any per-pixel error (log-L2).
    val_frac : Hold out the last fraction of every real sequence (stereo or LiDAR target) for validation.
    val_every : Steps between validations (val.csv; best.pt = lowest validation AbsRel).
    val_lidar : KITTI-Depth folder of real LiDAR evaluated at every validation (never trained on).
    right_images : Also train on the right image of every stereo-target training frame (its SGBM depth from
        the mirrored pair): twice the real views.
    photometric : Weight of the stereo photometric self-supervision (:mod:`dsnvo.depth.train.photometric`) on the
        training frames that have a stereo pair (0 = off).
    """

    data: str
    out: str
    dataset: str = "synthetic"
    seqs: list = field(default_factory=list)
    encoder: str = "model1"
    decoder_width: int | None = None
    loss: str = "silog+"
    attention: bool = False
    normals: bool = False
    psi: float = 1.0
    sparse_input: int = 0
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
    target: str = "gt"
    max_frames: int | None = None
    frame_step: int = 1
    save_every: int = 200
    half: bool = False
    quiet: bool = False
    command: str = ""
    output: str = "log"
    min_depth: float = 0.5
    uncertainty: bool = False
    nll_weight: float = 1.0
    zoom: float = 1.0
    aug_brightness: float = 1.25
    aug_gamma: float = 1.0
    silog_lambda: float = 0.85
    val_frac: float = 0.0
    val_every: int = 250
    val_lidar: str | None = None
    right_images: bool = False
    photometric: float = 0.0

    @property
    def indoor(self) -> bool:
        """Indoor scene scale (``max_depth`` <= 10 m)."""
        return self.max_depth <= 10.0

    def check(self) -> None:
        """:class:`ConfigError` for options :func:`dsnvo.depth.train.loop.train` cannot run with."""
        if self.height % 32 or self.width % 32:
            raise ConfigError(f"--height/--width must be multiples of 32, got {self.height}x{self.width}")
        if self.batch_size < 1 or self.epochs < 0:
            raise ConfigError("--batch-size must be >= 1 and --epochs >= 0")
        if self.target not in ("gt", "lidar", "stereo", "auto"):
            raise ConfigError(f"--target must be gt, lidar, stereo or auto, got {self.target!r}")
        if not (self.aug_brightness >= 1.0 and self.aug_gamma >= 1.0):
            raise ConfigError(f"--aug-brightness and --aug-gamma must be >= 1, got {self.aug_brightness}, {self.aug_gamma}")
        if not 0.0 <= self.silog_lambda <= 1.0:
            raise ConfigError(f"--silog-lambda must be in [0, 1], got {self.silog_lambda}")
        if not self.photometric >= 0:
            raise ConfigError(f"--photometric must be >= 0, got {self.photometric}")


def train_default(name: str):
    """Default of :class:`TrainOptions` field ``name`` (what the ``train`` parser shows and uses)."""
    f = TrainOptions.__dataclass_fields__[name]
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    raise KeyError(f"TrainOptions.{name} has no default")
