"""``compare``: a grid of (sequence, depth, BA, run) cells on a local process pool or on Ray, and its tables."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
from pathlib import Path

import numpy as np

from dsnvo.core import config as cfgmod
from dsnvo.core.errors import ConfigError, DsnvoError
from dsnvo.core.fileio import atomic_write_text

from .config import PipelineOptions
from .finish import aligned_for_plot
from .results import CLASSICAL, Cell, CellResult, CompareResult, MethodSummary, RunMetrics
from dsnvo.data.rundir import read_run_trajectory
from .sources import open_sequence, validate_provider_spec


def parse_seqs(spec: str) -> list[str]:
    """Sequence list of ``--seqs``: ``00-10`` / ``06,07`` / ``sim00-sim02`` -> list of ids."""
    out: list[str] = []
    for part in [p.strip() for p in spec.split(",") if p.strip()]:
        m = re.fullmatch(r"([A-Za-z]*)(\d+)-([A-Za-z]*)(\d+)", part)
        if m and (m.group(1) == m.group(3) or not m.group(3)):
            prefix, a, b = m.group(1), m.group(2), m.group(4)
            width = len(a)
            out += [f"{prefix}{i:0{width}d}" for i in range(int(a), int(b) + 1)]
        else:
            out.append(part)
    if not out:
        raise ConfigError(f"--seqs {spec!r} names no sequence")
    return out


def _cell_config(base: dict, cell: Cell, out: Path) -> PipelineOptions:
    extra = {"run": {"frontend": "classical"}, "depth": {"provider": "none"}} if cell.depth == CLASSICAL else {}
    d = cfgmod.merge(base, {"depth": {"provider": cell.depth}, "backend": {"enabled": cell.ba},
                            "run": {"seed": int(base.get("run", {}).get("seed", 0)) + cell.run, "out": str(out),
                                    "progress": False}})
    return cfgmod.build(PipelineOptions, cfgmod.merge(d, extra))


def run_cell(base: dict, cell: Cell, out: str, frames: str | None) -> CellResult:
    """Run one compare cell, or reuse its finished run directory.

    Parameters
    ----------
    base : dict
        The base configuration as a plain dict (picklable for the pool and Ray).
    cell : Cell
        What to run; the run seed is ``run.seed + cell.run``.
    out : str
        Output root of the comparison.
    frames : str or None
        Frame range ``A:B``.

    Returns
    -------
    CellResult
        The summary; a cell that raised is a failed result, the sweep goes on.
    """
    from .run import run_sequence
    from .sources import run_seq_name

    out_p = Path(out)
    run_dir = out_p / run_seq_name((base.get("data") or {}).get("root"), cell.seq) / cell.name()
    mpath = run_dir / "metrics.json"
    if mpath.exists():
        m = RunMetrics.from_json(json.loads(mpath.read_text()))
        reused = True
    else:
        reused = False
        cfg = _cell_config(base, cell, out_p)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                m = run_sequence(cfg, cell.seq, frames=frames, name=cell.name(), resume=True)
        except DsnvoError as e:
            return CellResult(cell=cell, failed=True, error=str(e))
        except Exception as e:  # a crashed cell is a failed cell ("-"), the sweep goes on
            import traceback

            return CellResult(cell=cell, failed=True, error=f"{type(e).__name__}: {e}",
                              traceback=traceback.format_exc()[-2000:])
    return CellResult.from_metrics(cell, m, str(run_dir), reused)


def _run_ray(cells: list[Cell], base: dict, out: str, frames, jobs: int, address: str | None) -> list[CellResult]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install 'ray>=2.9'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:  # local instance bound to loopback, no dashboard, no open ports beyond loopback
            ray.init(num_cpus=jobs, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_cell)
        return ray.get([remote.remote(base, c, out, frames) for c in cells])
    finally:
        if started_here:
            ray.shutdown()


def _run_local(cells: list[Cell], base: dict, out: str, frames, jobs: int) -> list[CellResult]:
    if jobs <= 1:
        return [run_cell(base, c, out, frames) for c in cells]
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(run_cell, [base] * len(cells), cells, [out] * len(cells), [frames] * len(cells)))


def _summarise(seq: str, method: str, results: list[CellResult]) -> MethodSummary:
    """Median over the runs of ``method`` on ``seq``; "-" (None) when most of its runs failed, as in the paper."""
    rs = [r for r in results if r.cell.seq == seq and r.cell.method == method]
    ok = [r for r in rs if not r.failed and r.ate is not None]
    if len(ok) * 2 <= len(rs) - 1 or not ok:
        return MethodSummary(seq, method)
    ates = np.array([r.ate for r in ok])
    trel = [r.t_rel for r in ok if r.t_rel is not None]
    se3 = [r.ate_se3 for r in ok if r.ate_se3 is not None]
    after = [r.ate_ba for r in ok if r.ate_ba is not None]
    return MethodSummary(seq, method, ate=float(np.median(ates)), ate_se3=float(np.median(se3)) if se3 else None,
                         ate_ba=float(np.median(after)) if after else None,
                         scale=float(np.median([r.scale for r in ok if r.scale is not None] or [np.nan])),
                         t_rel=float(np.median(trel)) if trel else None,
                         median_run=ok[int(np.argsort(ates)[len(ates) // 2])].run_dir)


def compare(base_cfg: PipelineOptions, *, seqs: list[str], depths: list[str], out: str, ba_modes: list[bool] = (True,),
            runs: int = 1, frames: str | None = None, executor: str = "local", jobs: int | None = None,
            address: str | None = None) -> CompareResult:
    """Run every cell, take the median over runs, write tables and plots into ``out``.

    Parameters
    ----------
    base_cfg : PipelineOptions
        Configuration shared by every cell.
    seqs : list of str
        Sequences (table rows).
    depths : list of str
        Depth provider specs, or ``classical`` (the OpenCV baseline, BA off).
    out : str
        Output directory: ``table_{ate,scale,t_rel,ate_se3,ate_ba}.{md,csv,tex}``, ``cells.json``, plots,
        ``report.html``.
    ba_modes : list of bool
        BA off / on per depth source (default on only).
    runs : int
        Seeded runs per cell (seeds ``run.seed + 0 .. runs-1``).
    frames : str, optional
        Frame range ``A:B`` of every sequence.
    executor : str
        ``local`` (process pool of ``jobs``) or ``ray``.
    jobs : int, optional
        Parallel cells (default: cores, at most the number of cells).
    address : str, optional
        Ray cluster address (default: a local instance on loopback).

    Returns
    -------
    CompareResult
        Tables, per-cell results and the report path; finished cells in ``out`` are reused.
    """
    from dsnvo.eval import tables

    if runs < 1:
        raise ConfigError("--runs must be >= 1")
    for d in depths:
        if d != CLASSICAL:
            validate_provider_spec(d)
    # The classical baseline has no bundle adjustment: one BA-off cell per run.
    cells = [Cell(s, d, b, r) for s in seqs for d in depths for b in (list(ba_modes) if d != CLASSICAL else [False])
             for r in range(runs)]
    base = cfgmod.to_dict(base_cfg)
    jobs = jobs or max(1, min(len(cells), os.cpu_count() or 1))
    out_p = Path(out)
    out_p.mkdir(parents=True, exist_ok=True)
    if executor == "ray":
        results = _run_ray(cells, base, str(out_p), frames, jobs, address)
    else:
        results = _run_local(cells, base, str(out_p), frames, jobs)

    methods = list(dict.fromkeys(Cell("", d, b, 0).method for d in depths
                                 for b in (list(ba_modes) if d != CLASSICAL else [False])))
    res = CompareResult(seqs=list(seqs), methods=methods, cells=results, out=str(out_p),
                        summaries=[_summarise(s, meth, results) for s in seqs for meth in methods])
    for kind, fmt in (("ate", "{:.4f}"), ("scale", "{:.3f}"), ("t_rel", "{:.2f}"), ("ate_se3", "{:.4f}"),
                      ("ate_ba", "{:.4f}")):
        rows = res.rows(kind)
        best = None if kind == "scale" else "min"
        md = tables.to_markdown(rows, best=best, fmt=fmt)
        atomic_write_text(out_p / f"table_{kind}.md", md)
        atomic_write_text(out_p / f"table_{kind}.csv", tables.to_csv(rows, fmt=fmt))
        atomic_write_text(out_p / f"table_{kind}.tex", tables.to_latex(rows, best=best, fmt=fmt))
        res.tables[kind] = md
    cells_json = [r.to_json() for r in results]
    atomic_write_text(out_p / "cells.json", json.dumps(cells_json, indent=2, default=float))
    _compare_plots(res, base_cfg)
    from .hooks import after_compare

    res.report = after_compare(out_p, base_cfg, seqs=seqs, methods=methods,
                               tables={"ate": res.ate, "scale": res.scale, "t_rel": res.t_rel},
                               results=cells_json, median_run=res.median_run)
    return res


def _is_metric(method: str) -> bool:
    """Scale drift is a property of metric runs; ``none`` and the classical baseline have an arbitrary scale."""
    return method.split(" ")[0] not in ("none", CLASSICAL)


def _compare_plots(res: CompareResult, base_cfg: PipelineOptions) -> None:
    """``trajectories_<seq>.png`` (median runs, Sim(3) aligned) and ``scale_drift.png`` of metric methods."""
    from dsnvo.eval.plots import plot_scale_bars, plot_trajectories

    out_p = Path(res.out)
    for s in res.seqs:
        ests = {}
        for meth in res.methods:
            rd = res.median_run(s, meth)
            if rd:
                ests[meth] = read_run_trajectory(Path(rd))[0]
        if not ests:
            continue
        try:
            gt = open_sequence(base_cfg, s).gt_trajectory()
        except DsnvoError:
            gt = None
        if gt is not None:
            ests = {k: aligned_for_plot(gt, v) for k, v in ests.items()}
            plot_trajectories(gt, ests, out_p / f"trajectories_{s}.png", title=f"{s} (Sim(3) aligned)")
    scales = {s: {m: v for m, v in row.items() if _is_metric(m) and v is not None and np.isfinite(v)}
              for s, row in res.scale.items()}
    if any(scales.values()):
        plot_scale_bars(scales, out_p / "scale_drift.png")
