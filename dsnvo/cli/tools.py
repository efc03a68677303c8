"""Adapters of ``dsnvo eval``, ``data synth`` and ``view``."""

from __future__ import annotations

import argparse

from dsnvo.core.errors import ConfigError, DataError


def eval_cli(args: argparse.Namespace) -> str:
    """``dsnvo eval``: metrics of an estimated trajectory against ground truth."""
    from dsnvo.eval.report import evaluate_files, format_report

    result = evaluate_files(args.gt, args.est, fmt=args.format, align=args.align, plot=args.plot, json_out=args.json)
    return format_report(result)


def parse_size(spec: str | None) -> tuple[int, int] | None:
    """``WxH`` (e.g. ``1241x376``) -> ``(W, H)``; None when not given."""
    if not spec:
        return None
    try:
        w, h = (int(x) for x in spec.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must look like 1241x376, got {spec!r}") from None
    return w, h


def data_synth_cli(args: argparse.Namespace) -> str:
    """``dsnvo data synth``: render a synthetic sequence in the KITTI layout."""
    from dsnvo.data.synthetic import synthesize_sequence

    path = synthesize_sequence(args.seq, args.out, n_frames=args.frames, size=parse_size(args.size), seed=args.seed)
    return f"wrote {path}"


def data_check_cli(args: argparse.Namespace) -> str:
    """``dsnvo data check``: every sequence under ``--data`` with its frames, cameras, GT and depth."""
    from dsnvo.data.inspect import format_scan, scan_root

    rows = scan_root(args.data)
    text = format_scan(args.data, rows)
    if not rows:
        raise DataError(text)
    bad = [r["seq"] for r in rows if "error" in r]
    if bad:  # the table, then the one-line error and its exit code
        print(text)
        raise DataError(f"{args.data}: {len(bad)} of {len(rows)} sequences cannot be read: {', '.join(bad)}")
    return text


def view_cli(args: argparse.Namespace) -> str:
    """``dsnvo view``: open a run's Rerun recording (or the command that opens it)."""
    from dsnvo.viz import view

    return view(args.run_dir, spawn=not args.print_only)
