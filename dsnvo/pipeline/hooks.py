"""The pipeline's calls into :mod:`dsnvo.viz` at the end of a run and of a comparison.

Reports and recordings never stop a run: a failure becomes a note in ``metrics.json`` (or a
warning for a comparison).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

from dsnvo.core.errors import DsnvoError
from dsnvo.viz import Recorder, write_compare_report, write_run_report


def after_run(ds, vo, run_dir: Path, metrics: dict, recorder=None) -> None:
    """End of ``run_sequence``: finish the recording, write ``report.html`` (adds ``metrics['viz']``)."""
    info: dict = {}
    gt = None
    try:
        with warnings.catch_warnings():  # finish_run already reported them
            warnings.simplefilter("ignore")
            gt = ds.gt_trajectory()
    except Exception:  # no ground truth: the report shows the estimate alone
        gt = None
    if recorder is not None and isinstance(recorder, Recorder):
        try:
            info["record"] = recorder.finish(vo, run_dir, gt, metrics)
            if info["record"].get("error"):
                metrics.setdefault("notes", []).append(info["record"]["error"])
        except Exception as e:  # pragma: no cover - a broken recording never kills a finished run
            metrics.setdefault("notes", []).append(f"recording failed: {type(e).__name__}: {e}")
    try:
        path = write_run_report(run_dir, metrics=metrics, gt=gt)
        info["report"] = {"path": str(path), "bytes": path.stat().st_size}
    except Exception as e:  # the report never kills a finished run
        metrics.setdefault("notes", []).append(f"report failed: {type(e).__name__}: {e}")
    metrics["viz"] = info


def after_compare(out: Path, base_cfg, *, seqs, methods, tables: dict, results: list[dict], median_run) -> str | None:
    """End of ``compare``: ``OUT/report.html`` (cells' missing reports written first); returns its path.

    ``results``: the ``cells.json`` entries; ``median_run(seq, method)``: run directory of the median run or None.
    """
    from .sources import open_sequence

    gts: dict = {}

    def gt_for(seq):
        if seq not in gts:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    gts[seq] = open_sequence(base_cfg, seq).gt_trajectory()
            except DsnvoError:
                gts[seq] = None
        return gts[seq]

    try:
        for r in results:  # cells reused from runs older than the report
            rd = r.get("run_dir")
            if rd and (Path(rd) / "metrics.json").exists() and not (Path(rd) / "report.html").exists():
                write_run_report(Path(rd), gt=gt_for(r["cell"]["seq"]))
        return str(write_compare_report(Path(out), seqs=seqs, methods=methods, tables=tables, results=results,
                                        median_run=median_run, gt_for=gt_for))
    except Exception as e:  # the report never kills a finished comparison
        print(f"dsnvo: warning: compare report failed: {type(e).__name__}: {e}", file=sys.stderr)
        return None
