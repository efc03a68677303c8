"""``demo``: the embedded, download-free showcase on a synthetic sequence."""

from __future__ import annotations

from .compare import compare
from .config import PipelineOptions
from .results import CompareResult

DEMO_SEQ = "sim05"
"""Synthetic preset of the demo: turns, held out from the shipped DSN's training sequences (sim00-sim02)."""


def demo(out: str = "runs/demo", frames: int | None = None, progress: bool = True) -> CompareResult:
    """Compare ``dsn``, ``none`` and ``gt`` depth (with BA, one run) on :data:`DEMO_SEQ`.

    Parameters
    ----------
    out : str
        Output directory (runs, tables, plots, report).
    frames : int, optional
        Only the first ``frames`` frames.
    progress : bool
        Progress bars on a terminal.

    Returns
    -------
    CompareResult
        As :func:`dsnvo.pipeline.compare` returns it; the sequence is generated and cached on first use.
    """
    base = PipelineOptions()
    base.run.out = out
    base.run.progress = progress
    fr = f"0:{frames}" if frames else None
    return compare(base, seqs=[DEMO_SEQ], depths=["dsn", "none", "gt"], out=out, ba_modes=[True], runs=1, frames=fr,
                   jobs=1)
