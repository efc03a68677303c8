"""DSN checkpoints: a dict of tensors plus plain metadata, loadable with ``weights_only=True``.

Layout of a model checkpoint (``save_model``)::

    {"format": "dsnvo-dsn/1",
     "state_dict": {name: tensor},
     "meta": {"encoder": str, "decoder_width": int, "max_depth": float (m),
              "sparse_input": bool, "normals": bool,
              "output": "sigmoid" | "log", "min_depth": float (m), "uncertainty": bool
              (absent in old checkpoints: sigmoid, 0.5, False),
              "trained_on": [{"root", "seq", "frames": [a, b]}] (frames the net saw),
              "input_size": [H, W] (px, the training resolution),
              "normalisation": "rgb01-imagenet" (RGB in [0,1], ImageNet mean/std inside the net),
              "input_mode": "grey" | "rgb" (trained on grey replicated to 3 channels, or colour),
              "fx_px": float (mean focal length of the training images at input_size, px),
              "dsnvo_version": str, "command": str, "seed": int, ...}}

A training checkpoint (``save_training``) adds ``optimizer``, ``scheduler``,
``epoch``, ``step`` and ``rng`` (torch / numpy / python generator states as plain
tensors, ints and lists), so an interrupted ``dsnvo train --resume`` continues
bit-for-bit on CPU.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from dsnvo.core.errors import CheckpointError

FORMAT = "dsnvo-dsn/1"
META_KEYS = ("encoder", "decoder_width", "max_depth", "input_size")


def model_meta(model, input_size, command: str = "", seed: int | None = None, **extra) -> dict:
    """Checkpoint metadata of ``model``: its :meth:`~dsnvo.depth.net.dsn.DSN.config` plus the training input size,
    input normalisation, dsnvo version, command line and seed.

    Parameters
    ----------
    model : DSN
        The network (anything with a ``config()`` dict).
    input_size : tuple of int
        ``(height, width)`` of the training images, px.
    command : str
        The command line that trained it.
    seed : int, optional
        The training seed.
    **extra
        More keys, added last (they override).

    Returns
    -------
    dict
        JSON-serialisable metadata stored beside the weights (:func:`save_model`, :func:`save_training`).
    """
    from dsnvo import __version__

    meta = dict(model.config())
    meta.update(
        input_size=[int(input_size[0]), int(input_size[1])],
        normalisation="rgb01-imagenet",
        dsnvo_version=__version__,
        command=command,
        seed=seed,
    )
    meta.update(extra)
    return meta


def _atomic_save(obj, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_model(path, model, meta: dict, half: bool = False) -> Path:
    """Write the model's weights (float16 when ``half``, to save space) and metadata."""
    sd = {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone() for k, v in model.state_dict().items()}
    _atomic_save({"format": FORMAT, "state_dict": sd, "meta": dict(meta)}, Path(path))
    return Path(path)


def read_checkpoint(path) -> dict:
    """Load a checkpoint dict with ``weights_only=True``; anything odd is a CheckpointError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt zip, pickle with foreign classes, truncated file...
        reason = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable dsnvo checkpoint ({reason})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a dsnvo DSN checkpoint (missing format tag {FORMAT!r})")
    if not isinstance(obj.get("state_dict"), dict) or not isinstance(obj.get("meta"), dict):
        raise CheckpointError(f"{path}: dsnvo checkpoint lacks state_dict/meta")
    missing = [k for k in META_KEYS if k not in obj["meta"]]
    if missing:
        raise CheckpointError(f"{path}: checkpoint metadata lacks {', '.join(missing)}")
    return obj


def load_checkpoint(path, device: str = "cpu"):
    """``(model, meta)`` from a checkpoint written by :func:`save_model` or :func:`save_training`.

    The model is in eval mode, float32, on ``device``.
    """
    from .dsn import build_dsn

    obj = read_checkpoint(path)
    meta = obj["meta"]
    try:
        model = build_dsn(
            meta["encoder"],
            int(meta["decoder_width"]),
            float(meta["max_depth"]),
            bool(meta.get("sparse_input", False)),
            bool(meta.get("normals", False)),
            str(meta.get("output", "sigmoid")),
            float(meta.get("min_depth", 0.5)),
            bool(meta.get("uncertainty", False)),
        )
        sd = {k: v.float() if v.is_floating_point() else v for k, v in obj["state_dict"].items()}
        model.load_state_dict(sd, strict=True)
    except CheckpointError:
        raise
    except Exception as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: weights do not fit the DSN described by its metadata ({first})") from None
    model.eval().to(device)
    return model, dict(meta)


def save_training(path, model, optimizer, scheduler, epoch: int, step: int, rng: dict, meta: dict) -> Path:
    """Write a resumable training checkpoint atomically: weights (float32), metadata, optimiser and
    scheduler state, epoch, step and the random-generator states.

    Parameters
    ----------
    path : str or Path
        Destination (e.g. ``OUT/last.pt``); its folder is created.
    model, optimizer, scheduler
        The torch module, optimiser and learning-rate scheduler being trained.
    epoch, step : int
        Progress at the time of saving.
    rng : dict
        States of the random generators (restored on resume).
    meta : dict
        :func:`model_meta` of the model.

    Returns
    -------
    Path
        ``path``.
    """
    obj = {
        "format": FORMAT,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "meta": dict(meta),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "epoch": int(epoch),
        "step": int(step),
        "rng": rng,
    }
    _atomic_save(obj, Path(path))
    return Path(path)


def export_torchscript(model, path, height: int, width: int) -> Path:
    """Trace ``model`` (image (1,3,H,W) in [0,1] -> depth (1,1,H,W) m) to a TorchScript file.

    The file is what ``--depth torchscript:FILE`` loads (``output=depth``).
    """
    model = model.eval()
    example = torch.rand(1, 3, int(height), int(width))

    class _DepthOnly(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x):
            y = self.net(x)
            return y[0] if isinstance(y, tuple) else y

    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(_DepthOnly(model), example, check_trace=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    traced.save(str(path))
    return path
