"""Adapters of ``dsnvo run``, ``compare``, ``demo`` and ``config show``: parsed arguments -> library call -> text.

The library functions (:mod:`dsnvo.pipeline`) take typed arguments; this module
is the only place that reads their ``argparse.Namespace``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dsnvo.core.errors import ConfigError


def pipeline_overrides(args: argparse.Namespace) -> dict:
    """Explicit CLI flags as a nested config dict (the layer between the config file and ``--set``).

    ``--depth`` of ``run`` must name one provider (several are an error that points to ``compare``);
    ``compare`` reads its ``--depth`` list itself.
    """
    ns = vars(args)
    extra: dict = {}
    if ns.get("data"):
        extra.setdefault("data", {})["root"] = args.data
    if ns.get("depth") and ns.get("command") != "compare":
        from dsnvo.depth.providers import split_depth_specs

        specs = split_depth_specs(args.depth)
        if len(specs) > 1:
            raise ConfigError(f"--depth {args.depth!r} names {len(specs)} providers; `dsnvo run` takes one "
                              f"(use `dsnvo compare --depth {args.depth}` to run several)")
        extra.setdefault("depth", {})["provider"] = specs[0]
    if ns.get("ba") is not None:
        extra.setdefault("backend", {})["enabled"] = bool(args.ba)
    if ns.get("final_ba"):
        extra.setdefault("backend", {})["final_ba"] = True
    if ns.get("out"):
        extra.setdefault("run", {})["out"] = args.out
    if ns.get("seed") is not None:
        extra.setdefault("run", {})["seed"] = args.seed
    if ns.get("quiet"):
        extra.setdefault("run", {})["progress"] = False
    if ns.get("strict"):
        extra.setdefault("run", {})["strict"] = True
    return extra


def config_from_args(args: argparse.Namespace):
    """The :class:`~dsnvo.pipeline.PipelineOptions` of a command line.

    Defaults <- ``--preset`` <- ``--config`` file <- explicit CLI flags <- ``--set`` overrides.
    """
    from dsnvo.pipeline import build_config

    ns = vars(args)
    return build_config(preset=ns.get("preset"), file=ns.get("config"), extra=pipeline_overrides(args),
                        overrides=ns.get("set") or None)


def run_cli(args: argparse.Namespace) -> str:
    """``dsnvo run``: one sequence; returns the run summary."""
    from dsnvo.pipeline import format_run_summary, run_name, run_sequence

    cfg = config_from_args(args)
    name = args.name or run_name(cfg)
    record = False
    if args.record:
        from dsnvo.viz import RecordOptions, require_rerun

        require_rerun()
        record = RecordOptions(image_every=args.record_images)
    m = run_sequence(cfg, args.seq, frames=args.frames, name=name, resume=args.resume, command=" ".join(sys.argv),
                     record=record)
    return format_run_summary(Path(cfg.run.out) / m.sequence / name, m)


def compare_cli(args: argparse.Namespace) -> str:
    """``dsnvo compare``: the grid of cells; returns the ATE and scale tables."""
    from dsnvo.depth.providers import split_depth_specs
    from dsnvo.pipeline import compare, parse_seqs

    cfg = config_from_args(args)
    depths = split_depth_specs(args.depth)
    ba_modes = {"on": [True], "off": [False], "both": [False, True]}[args.ba_mode]
    out = str(Path(cfg.run.out) / "compare")
    res = compare(cfg, seqs=parse_seqs(args.seqs), depths=depths, out=out, ba_modes=ba_modes, runs=args.runs,
                  frames=args.frames, executor=args.executor, jobs=args.jobs, address=args.address)
    return (f"ATE RMSE (m, Sim(3) aligned, median of {args.runs} runs)\n\n{res.tables['ate']}\n"
            f"scale factors (1 = metric)\n\n{res.tables['scale']}\n"
            f"ATE RMSE (m, SE(3) aligned: no scale correction)\n\n{res.tables['ate_se3']}\n"
            f"{len(res.cells)} cells ({res.reused} reused); tables and plots in {res.out}\n"
            f"report: {res.report}")


def demo_cli(args: argparse.Namespace) -> str:
    """``dsnvo demo``: the synthetic showcase; returns its tables and where the outputs are."""
    from dsnvo.pipeline import DEMO_SEQ, demo

    t0 = time.perf_counter()
    res = demo(args.out or "runs/demo", frames=args.frames, progress=not args.quiet)
    dt = time.perf_counter() - t0
    return (f"dsnvo demo on synthetic sequence {DEMO_SEQ} ({dt:.0f} s)\n\nATE RMSE (m, Sim(3) aligned)\n\n"
            f"{res.tables['ate']}\nscale factors (1 = metric)\n\n{res.tables['scale']}\n"
            f"ATE RMSE (m, SE(3) aligned: no scale correction)\n\n{res.tables['ate_se3']}\n"
            f"plots: {res.out}/trajectories_{DEMO_SEQ}.png, {res.out}/scale_drift.png; runs under {res.out}/{DEMO_SEQ}/\n"
            f"report: {res.report}")


def config_show_cli(args: argparse.Namespace) -> str:
    """``dsnvo config show``: the resolved configuration with each field's documentation."""
    from dsnvo.core import config as cfgmod
    from dsnvo.pipeline import load_config

    return cfgmod.describe(load_config(args.config, args.set))


def config_doc_cli(args: argparse.Namespace) -> str:
    """``dsnvo config doc``: the configuration reference generated from the option classes."""
    from dsnvo.pipeline.config import config_reference

    text = config_reference()
    if not args.out:
        return text.rstrip("\n")
    from dsnvo.core.fileio import atomic_write_text

    atomic_write_text(args.out, text)
    return f"wrote {args.out}"
