"""Adapters of ``dsnvo train``, ``depth-eval``, ``depth calibrate``, ``depth export`` and ``depth info``."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from pathlib import Path


def train_config_from_args(args: argparse.Namespace):
    """The :class:`~dsnvo.depth.train.config.TrainOptions` of a parsed ``dsnvo train`` command line.

    Every option of the ``train`` parser is a field of the same name (its default comes from
    there); ``--seqs`` is split at commas and the equivalent command line is recorded.
    """
    from dsnvo.depth.train.config import TrainOptions

    names = {f.name for f in dataclasses.fields(TrainOptions)}
    kw = {k: v for k, v in vars(args).items() if k in names and k not in ("seqs", "command")}
    kw["seqs"] = [s.strip() for s in (args.seqs or "").split(",") if s.strip()]
    return TrainOptions(**kw, command=command_line(args))


def command_line(args: argparse.Namespace) -> str:
    """The ``dsnvo train`` command equivalent to the parsed ``args`` (recorded in checkpoints)."""
    parts = ["dsnvo", "train"]
    for k, v in sorted(vars(args).items()):
        if k in ("func", "command") or v is None or v is False:
            continue
        flag = "--" + k.replace("_", "-")
        parts += [flag] if v is True else [flag, shlex.quote(str(v))]
    return " ".join(parts)


def train_cli(args: argparse.Namespace) -> str:
    """``dsnvo train``: check the options, train, return a summary."""
    from dsnvo.depth.train import loop as T

    cfg = train_config_from_args(args)
    cfg.check()
    r = T.train(cfg)
    return (
        f"trained {r['steps']} steps on {r['device']} ({r['source']}); loss {r['first_loss']:.4f} -> "
        f"{r['mean_last_10']:.4f} (mean of last 10); checkpoints in {r['out']}"
    )


def depth_eval_cli(args: argparse.Namespace) -> str:
    """``dsnvo depth-eval``: metrics of a provider against ground-truth depth (and ``--json``)."""
    import json

    from dsnvo.depth.eval.evaluate import depth_eval

    rep = depth_eval(args.data, dataset=args.dataset, depth=args.depth, seq=args.seq, cap=args.cap, crop=args.crop,
                     max_frames=args.max_frames, frames=args.frames, threads=args.threads,
                     reference=args.reference)
    text = rep.format()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rep.to_json(), indent=2) + "\n")
        text += f"\nwrote {args.json}"
    return text


def depth_calibrate_cli(args: argparse.Namespace) -> str:
    """``dsnvo depth calibrate``: fit a range calibration of a checkpoint on its training or validation frames."""
    import numpy as np

    from dsnvo.depth.train.loop import calibrate_checkpoint
    from dsnvo.depth.net.checkpoint import read_checkpoint
    from dsnvo.depth.train.config import TrainOptions

    meta = read_checkpoint(args.ckpt)["meta"]
    h, w = meta["input_size"]
    cfg = TrainOptions(data=args.data, out="", dataset=args.dataset, seqs=[s for s in args.seqs.split(",") if s],
                      target=args.target, val_frac=args.val_frac, height=int(h), width=int(w),
                      max_depth=float(meta["max_depth"]))
    cal = calibrate_checkpoint(args.ckpt, cfg, args.out, fit_on=args.fit_on, lo=args.min_fit_depth)
    knots = ", ".join(f"{np.exp(x):.1f}->{np.exp(y):.1f} m" for x, y in zip(cal["log_pred"], cal["log_true"]))
    return f"calibration (prediction -> true median per range bin): {knots}\nfitted on {cal['fitted_on']}; wrote {args.out}"


def depth_info_cli(args: argparse.Namespace) -> str:
    """``dsnvo depth info``: parameter counts against the paper's encoder table."""
    from dsnvo.depth.net.info import format_depth_info

    return format_depth_info(args.encoder, decoder_width=args.decoder_width, height=args.height, width=args.width)


def depth_export_cli(args: argparse.Namespace) -> str:
    """``dsnvo depth export``: the DSN as ONNX / TorchScript, checked against torch; the spec to run it."""
    from dsnvo.depth.net.export import export_network

    path, info = export_network(args.ckpt, args.format, args.out)
    w, h = info["dsnvo.size"].split("x")
    spec = f"onnx:{path}" if args.format == "onnx" else f"torchscript:{path},size={h}x{w},input={info['dsnvo.input']}"
    return (f"wrote {path} ({args.format}; {info['dsnvo.input']} input {info['dsnvo.size']}, outputs "
            f"{info['dsnvo.outputs']}: depth in metres at the training focal length"
            + (f" {float(info['dsnvo.fx_px']):.1f}px" if "dsnvo.fx_px" in info else "")
            + f"; max difference to torch {info['check_max_abs_m']:.2e} m)\nrun it with --depth {spec}")


def depth_list_cli(args: argparse.Namespace) -> str:
    """``dsnvo depth list``: the built-in provider specs and the entry-point providers of installed packages."""
    from dsnvo.depth.providers import PROVIDER_NAMES
    from dsnvo.depth.providers.plugin import ENTRY_POINT_GROUP, registered_providers

    lines = ["built in: " + ", ".join(PROVIDER_NAMES)]
    named = registered_providers()
    lines.append(f"registered ({ENTRY_POINT_GROUP}): " +
                 (", ".join(f"{k} ({v})" for k, v in sorted(named.items())) if named else "none installed"))
    return "\n".join(lines)
