"""Self-contained HTML reports (``report.html``) of a run and of a comparison.

One file, no external URL: plotly.js is inlined once per page (plotly from PyPI,
the same bundle ``include_plotlyjs=True`` writes), each figure is a ``<div>``
with its data. The page opens offline in any browser.

Run report (``RUN_DIR/report.html``): metrics table, top-down and side views of
the Sim(3)-aligned estimate against ground truth, translation error along the
path, per-frame status and tracked features, per-stage timing, scale drift over
distance. Compare report (``OUT/compare/report.html``): the paper-style tables
(ATE, scale, t_rel) with each cell linked to its run's report, and all methods
overlaid per sequence.
"""

from __future__ import annotations

import html
import json
import os
import warnings
from pathlib import Path

import numpy as np

from dsnvo.core.types import TrackStatus, Trajectory

from .html import fmt, page, rounded, table, write_page

REPORT_NAME = "report.html"

STATUS_COLORS = {
    "INIT": "#2ca02c", "GOOD": "#1f9e48", "WEAK": "#ffbf00", "RELOCALIZED": "#9467bd", "NEW_MAP": "#ff7f0e",
    "LOST": "#d62728", "DROPPED": "#7f7f7f", "INITIALIZING": "#17becf", "RECOVERED": "#8fd19e",
}
METHOD_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]
GT_STYLE = dict(color="#444", width=2, dash="dash")

# ============================================================================ data
def _read_frames(run_dir: Path) -> tuple[Trajectory, list[dict]]:
    from dsnvo.data.rundir import read_run_trajectory

    return read_run_trajectory(Path(run_dir))


def _aligned(gt: Trajectory, est: Trajectory):
    """(aligned tracked estimate, its associated GT, scale) or None when alignment is impossible."""
    from dsnvo.eval.metrics import align_trajectory, associate_tracked

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g, e = associate_tracked(gt, est)
            if len(g) < 3:
                return None
            al, s = align_trajectory(g, e, "sim3")
        return al, g, float(s)
    except Exception:
        return None


def _gt_span(gt: Trajectory | None, est: Trajectory) -> Trajectory | None:
    """Ground truth over the time span of the run (a run of frames A:B shows that part only)."""
    if gt is None or not len(gt) or not len(est):
        return gt
    t0, t1 = float(est.timestamps.min()) - 0.05, float(est.timestamps.max()) + 0.05
    keep = (gt.timestamps >= t0) & (gt.timestamps <= t1)
    return gt.subset(keep) if keep.sum() >= 2 else gt


def _distances(P: np.ndarray) -> np.ndarray:
    if len(P) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])


# ============================================================================ run report
def _metrics_table(m: dict) -> str:
    ev = m.get("eval") or {}
    ate = ev.get("ate") or {}
    k = ev.get("kitti") or {}
    rpe = ev.get("rpe") or {}
    fps = m.get("fps") or {}
    rows = [
        ["ATE RMSE, Sim(3) aligned", fmt(ate.get("rmse"), suffix=" m")],
        ["ATE RMSE, SE(3) aligned", fmt((m.get("ate_se3") or {}).get("rmse"), suffix=" m")],
        ["ATE RMSE, keyframes (Sim(3))", fmt((m.get("ate_keyframes") or {}).get("rmse"), suffix=" m")],
        [f"RPE translation RMSE (delta {rpe.get('delta', '-')} {rpe.get('unit', '')})",
         fmt(rpe.get("trans_rmse"), suffix=" m")],
        ["RPE rotation RMSE", fmt(rpe.get("rot_rmse_deg"), "{:.3f}", " deg")],
        ["t_rel (KITTI segments)", fmt(k.get("t_rel"), "{:.3f}", " %")],
        ["r_rel (KITTI segments)", fmt(k.get("r_rel"), "{:.3f}", " deg/100 m")],
        ["scale (Sim(3) factor, 1 = metric)", fmt(ev.get("scale"), "{:.4f}")],
        ["tracked fraction", fmt(m.get("tracked_fraction"), "{:.1%}") if m.get("tracked_fraction") is not None else "-"],
        ["fps total (read+depth+front end+BA)", fmt(fps.get("total"), "{:.2f}")],
        ["fps front end", fmt(fps.get("frontend"), "{:.2f}")],
        ["frames / keyframes / map points", f"{m.get('frames', '-')} / {m.get('keyframes', '-')} / {m.get('map_points', '-')}"],
        ["lost / dropped / new maps / relocalised",
         f"{m.get('lost_frames', '-')} / {m.get('dropped_frames', '-')} / {m.get('new_maps', '-')} / {m.get('relocalized', '-')}"],
        ["BA runs / mean final reprojection error",
         f"{(m.get('ba') or {}).get('runs', '-')} / {fmt((m.get('ba') or {}).get('mean_final_px'), '{:.3f}', ' px')}"],
        ["depth / BA / seed", f"{html.escape(str(m.get('depth', '-')))} / {'on' if m.get('ba_enabled') else 'off'} / {m.get('seed', '-')}"],
    ]
    out = table(["metric", "value"], rows)
    if ev.get("failed"):
        out += "<p class='fail'>FAILED: tracking lost on too many frames; figures cover the tracked frames only.</p>"
    elif ev.get("error"):
        out += f"<p class='fail'>evaluation impossible: {html.escape(str(ev['error']))}</p>"
    return out


def _color(name: str, j: int, colors: dict | None) -> str:
    """A method keeps its colour in every figure of a page."""
    if colors:
        for key, c in colors.items():
            if name == key or name.startswith(key + " ("):
                return c
    return METHOD_COLORS[j % len(METHOD_COLORS)]


def _trajectory_figs(gt: Trajectory | None, ests: dict[str, Trajectory], title: str, colors: dict | None = None):
    """Top-down (x-z) and side (distance-height) figures of Sim(3)-aligned estimates against GT."""
    import plotly.graph_objects as go

    top, side = go.Figure(), go.Figure()
    if gt is not None and len(gt):
        P = gt.positions
        top.add_trace(go.Scatter(x=rounded(P[:, 0]), y=rounded(P[:, 2]), mode="lines", name="ground truth", line=GT_STYLE))
        side.add_trace(go.Scatter(x=rounded(_distances(P), 2), y=rounded(-P[:, 1]), mode="lines", name="ground truth",
                                  line=GT_STYLE))
    for j, (name, est) in enumerate(ests.items()):
        P = est.positions
        c = _color(name, j, colors)
        top.add_trace(go.Scatter(x=rounded(P[:, 0]), y=rounded(P[:, 2]), mode="lines", name=name, line=dict(color=c, width=2),
                                 text=[f"frame ts {t:.2f}s" for t in est.timestamps], hoverinfo="x+y+text+name"))
        side.add_trace(go.Scatter(x=rounded(_distances(P), 2), y=rounded(-P[:, 1]), mode="lines", name=name,
                                  line=dict(color=c, width=2)))
    top.update_layout(title=f"{title}: top-down (x-z, Sim(3) aligned)", xaxis_title="x [m]", yaxis_title="z [m]",
                      yaxis=dict(scaleanchor="x", scaleratio=1), margin=dict(l=50, r=20, t=50, b=40),
                      legend=dict(orientation="h", y=-0.22))
    side.update_layout(title=f"{title}: side (height along the path)", xaxis_title="distance along the path [m]",
                       yaxis_title="height -y [m]", margin=dict(l=50, r=20, t=50, b=40), legend=dict(orientation="h", y=-0.22))
    return top, side


def _error_fig(gt: Trajectory | None, ests: dict[str, tuple], title: str, colors: dict | None = None):
    import plotly.graph_objects as go

    fig = go.Figure()
    for j, (name, (al, g)) in enumerate(ests.items()):
        err = np.linalg.norm(al.positions - g.positions, axis=1)
        fig.add_trace(go.Scatter(x=rounded(_distances(g.positions), 2), y=rounded(err), mode="lines", name=name,
                                 line=dict(color=_color(name, j, colors))))
    fig.update_layout(title=f"{title}: translation error along the path (Sim(3) aligned)",
                      xaxis_title="distance along the ground-truth path [m]", yaxis_title="|t_est - t_gt| [m]",
                      margin=dict(l=50, r=20, t=50, b=40), legend=dict(orientation="h", y=-0.22))
    return fig


def _status_fig(rows: list[dict]):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    idx = np.array([int(r["index"]) for r in rows])
    st = [r["status"] for r in rows]
    n = np.array([int(r["n_tracked"]) for r in rows])
    kf = np.array([r["keyframe"] == "1" for r in rows])
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, row_heights=[0.35, 0.65], vertical_spacing=0.06)
    names = [s.name for s in TrackStatus]
    for s in names:
        m = np.array([x == s for x in st])
        if m.any():
            fig.add_trace(go.Scatter(x=idx[m].tolist(), y=[s] * int(m.sum()), mode="markers", name=s,
                                     marker=dict(color=STATUS_COLORS.get(s, "#333"), symbol="line-ns-open", size=10)),
                          row=1, col=1)
    fig.add_trace(go.Scatter(x=idx.tolist(), y=n.tolist(), mode="lines", name="tracked features",
                             line=dict(color="#1f77b4")), row=2, col=1)
    if kf.any():
        fig.add_trace(go.Scatter(x=idx[kf].tolist(), y=n[kf].tolist(), mode="markers", name="keyframe",
                                 marker=dict(color="#ff7f0e", size=5)), row=2, col=1)
    present = [s for s in names if s in set(st)]  # only the statuses that occur, every one labelled
    fig.update_yaxes(categoryorder="array", categoryarray=present, tickmode="array", tickvals=present,
                     row=1, col=1)
    fig.update_yaxes(title_text="tracked features", row=2, col=1)
    fig.update_xaxes(title_text="frame", row=2, col=1)
    fig.update_layout(title="per-frame tracking status and tracked features", height=480,
                      margin=dict(l=90, r=20, t=50, b=40), legend=dict(orientation="h", y=-0.22))
    return fig


def _timing_fig(rows: list[dict]):
    import plotly.graph_objects as go

    idx = [int(r["index"]) for r in rows]
    fig = go.Figure()
    for key, label, c in (("t_read", "read", "#8c564b"), ("t_depth", "depth", "#9467bd"),
                          ("t_frontend", "front end", "#1f77b4"), ("t_ba", "BA", "#d62728")):
        v = np.array([float(r.get(key) or 0.0) for r in rows]) * 1000.0
        mean = float(v.mean()) if len(v) else 0.0
        fig.add_trace(go.Scatter(x=idx, y=rounded(v, 2), mode="lines", stackgroup="t", name=f"{label} ({mean:.1f} ms)",
                                 line=dict(color=c, width=0.5)))
    fig.update_layout(title="per-stage time per frame (stacked; mean in the legend)", xaxis_title="frame",
                      yaxis_title="ms", margin=dict(l=50, r=20, t=50, b=40), legend=dict(orientation="h", y=-0.22))
    return fig


def _scale_fig(runs: dict[str, dict], colors: dict | None = None):
    """Scale drift: per-window Sim(3) scale over distance (from metrics.json's eval.scale_drift)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for j, (name, m) in enumerate(runs.items()):
        sd = ((m.get("eval") or {}).get("scale_drift") or {})
        per = sd.get("per_window") or []
        if not per:
            continue
        c = _color(name, j, colors)
        fig.add_trace(go.Scatter(x=[p[0] for p in per], y=[p[1] for p in per], mode="lines+markers",
                                 name=f"{name} (whole run {sd.get('scale', float('nan')):.3f})", line=dict(color=c)))
    title = "scale drift: Sim(3) scale per window"
    if runs:
        w = next(iter(((m.get("eval") or {}).get("scale_drift") or {}).get("window_m") for m in runs.values()), None)
        if w:
            title = f"scale drift: Sim(3) scale per {w:.0f} m (1 = metric)"
    fig.update_layout(title=title, xaxis_title="distance along the ground-truth path [m]", yaxis_title="scale",
                      margin=dict(l=50, r=20, t=50, b=40), legend=dict(orientation="h", y=-0.22))
    return fig


def _height_fig(hs: dict):
    """The camera-height scale per keyframe (metrics.json's ``height_scale``): the scale each road
    plane measured (camera height / plane height, in the scale of the corrections before it), the
    scale applied after it, and the keyframes without an accepted plane."""
    import plotly.graph_objects as go

    log = hs.get("keyframes") or []
    H = float(hs.get("camera_height") or 0.0)
    ok = [e for e in log if e.get("height")]
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=[e["frame"] for e in ok],
                             y=rounded([H / e["height"] * e["scale"] / e["correction"] for e in ok], 4),
                             mode="markers", name="measured (camera height / plane height)", marker=dict(color="#1f77b4")))
    fig.add_trace(go.Scatter(x=[e["frame"] for e in log], y=rounded([e["scale"] for e in log], 4), mode="lines",
                             line=dict(shape="hv", color="#d62728"), name="applied scale"))
    miss = [e for e in log if not e.get("height")]
    if miss:
        fig.add_trace(go.Scatter(x=[e["frame"] for e in miss], y=rounded([e["scale"] for e in miss], 4), mode="markers",
                                 name="no road plane / gated", marker=dict(color="#7f7f7f", symbol="x")))
    fig.update_layout(title=f"camera-height scale per keyframe (camera {H:.2f} m above the road)", xaxis_title="frame",
                      yaxis_title="map scale correction", margin=dict(l=50, r=20, t=50, b=40),
                      legend=dict(orientation="h", y=-0.22))
    return fig


def write_run_report(run_dir: Path, metrics: dict | None = None, gt: Trajectory | None = None,
                     compress: bool = True) -> Path:
    """Write ``RUN_DIR/report.html`` from the run's files (and ``gt`` when known); returns its path."""
    run_dir = Path(run_dir)
    if metrics is None:
        metrics = json.loads((run_dir / "metrics.json").read_text())
    est, rows = _read_frames(run_dir)
    seq = metrics.get("sequence", run_dir.parent.name)
    title = f"{seq} / {run_dir.name}"
    figs = []
    body = [f"<h1>dsnvo run {html.escape(title)}</h1>",
            f"<p class='sub'>dsnvo {html.escape(str(metrics.get('dsnvo_version', '')))} &middot; "
            f"{len(rows)} frames &middot; {html.escape(str(run_dir))}</p>",
            "<h2>Metrics</h2>", _metrics_table(metrics)]
    al = _aligned(gt, est) if gt is not None and len(gt) else None
    label = str(metrics.get("depth", "estimate"))
    body.append("<h2>Trajectory</h2>")
    if al is not None:
        ests = {f"{label} (Sim(3) aligned)": al[0]}
    else:
        tr = est.subset(est.tracked()) if len(est) else est
        ests = {f"{label} (raw, not aligned)": tr}
        if gt is None:
            body.append("<p class='note'>no ground truth: the raw estimate alone.</p>")
    top, side = _trajectory_figs(_gt_span(gt, est), ests, seq)
    body.append("<div class='grid'><div id='top' class='plot'></div><div id='side' class='plot'></div></div>")
    figs += [("top", top), ("side", side)]
    if al is not None:
        body.append("<h2>Error along the path</h2><div id='err' class='plot'></div>")
        figs.append(("err", _error_fig(gt, {label: (al[0], al[1])}, seq)))
    body.append("<h2>Tracking</h2><div id='status' class='plot'></div>")
    figs.append(("status", _status_fig(rows)))
    body.append("<h2>Timing</h2><div id='timing' class='plot'></div>")
    figs.append(("timing", _timing_fig(rows)))
    if ((metrics.get("eval") or {}).get("scale_drift") or {}).get("per_window"):
        body.append("<h2>Scale drift</h2><div id='scale' class='plot'></div>")
        figs.append(("scale", _scale_fig({label: metrics})))
        if label.split(":")[0] in ("none", "classical"):
            body.append("<p class='note'>no depth prior: the scale is arbitrary, only its drift is meaningful.</p>")
    hs = metrics.get("height_scale") or {}
    if hs.get("keyframes"):
        body.append("<h2>Camera-height scale</h2><div id='height' class='plot'></div>"
                    f"<p class='note'>{hs.get('accepted', 0)} keyframes with a road plane, {hs.get('rejected', 0)} "
                    f"without; final correction {float(hs.get('scale', 1.0)):.4f}.</p>")
        figs.append(("height", _height_fig(hs)))
    notes = metrics.get("notes") or []
    ev_notes = (metrics.get("eval") or {}).get("notes") or []
    if notes or ev_notes:
        body.append("<h2>Notes</h2><ul class='note'>" +
                    "".join(f"<li>{html.escape(str(n))}</li>" for n in list(notes)[:30] + list(ev_notes)[:20]) + "</ul>")
    if (run_dir / "recording.rrd").exists():
        body.append(f"<p class='note'>3-D recording: <code>dsnvo view {html.escape(str(run_dir))}</code> "
                    f"(or <code>rerun recording.rrd</code> in this folder).</p>")
    return write_page(run_dir / REPORT_NAME, page(f"dsnvo {title}", body, figs, compress=compress))


# ============================================================================ compare report
def _cell_table(rows: dict, methods: list[str], links: dict, fmt: str, best: str | None) -> str:
    from dsnvo.eval.tables import best_methods, is_number

    out = []
    for seq, row in rows.items():
        winners = best_methods(row, methods, best)
        cells = [html.escape(str(seq))]
        for m in methods:
            v = row.get(m)
            s = fmt.format(float(v)) if is_number(v) else "-"
            if m in winners:
                s = f"<b>{s}</b>"
            runs = links.get(seq, {}).get(m) or []
            if runs:
                main_link, *others = runs
                s = f"<a href='{html.escape(main_link)}' title='report of the median run'>{s}</a>"
                if others:
                    s += " <span class='note'>" + " ".join(
                        f"<a href='{html.escape(l)}'>r{i}</a>" for i, l in enumerate(runs)) + "</span>"
            cells.append(s)
        out.append(cells)
    return table(["Sequence"] + [html.escape(m) for m in methods], out)


def _ordered_links(runs: list, best: str | None, out: Path) -> list[str]:
    """Report links of one cell's runs (``[(run, link)]``) in run order, the median run's first."""
    order = [rel for _, rel in sorted(runs)]
    if best:
        b = os.path.relpath(Path(best) / REPORT_NAME, out)
        if b in order:
            order.remove(b)
            order.insert(0, b)
    return order


def cell_method(cell: dict) -> str:
    """The table column of a ``cells.json`` cell (:func:`dsnvo.eval.tables.method_label`)."""
    from dsnvo.eval.tables import method_label

    return method_label(cell["depth"], cell["ba"])


def write_compare_report(out: Path, *, seqs: list[str], methods: list[str], tables: dict, results: list[dict],
                         median_run, gt_for=None, compress: bool = True) -> Path:
    """``OUT/report.html``: the tables with links to each cell's report, all methods overlaid per sequence.

    ``tables``: {"ate": rows, "scale": rows, "t_rel": rows} as built by ``pipeline.compare``;
    ``median_run(seq, method)`` -> run directory of the median run (None for a failed cell);
    ``gt_for(seq)`` -> GT or None.
    """
    out = Path(out)
    links: dict = {}  # seq -> method -> [report links], the median run's first
    for r in results:
        rd = r.get("run_dir")
        if not rd:
            continue
        c = r["cell"]
        rel = os.path.relpath(Path(rd) / REPORT_NAME, out)
        links.setdefault(c["seq"], {}).setdefault(cell_method(c), []).append((c["run"], rel))
    for seq, per_method in links.items():
        for meth, lst in per_method.items():
            per_method[meth] = _ordered_links(lst, median_run(seq, meth), out)
    body = ["<h1>dsnvo compare</h1>",
            f"<p class='sub'>{len(seqs)} sequences &times; {len(methods)} methods, {len(results)} runs; "
            f"each number links to the report of the run behind it (the median run; r0.. all runs).</p>",
            "<h2>ATE RMSE [m], Sim(3) aligned, median over runs (best in bold; - = failed)</h2>",
            _cell_table(tables["ate"], methods, links, "{:.4f}", "min"),
            "<h2>Scale factor (Sim(3), 1 = metric)</h2>",
            _cell_table(tables["scale"], methods, links, "{:.3f}", None),
            "<h2>t_rel [%] (KITTI segments)</h2>",
            _cell_table(tables["t_rel"], methods, links, "{:.2f}", "min")]
    failed = [r for r in results if r.get("failed") and r.get("error")]
    if failed:
        body.append("<h2>Failed cells</h2><ul class='note'>" + "".join(
            f"<li>{html.escape(str(r['cell']))}: {html.escape(str(r['error'])[:300])}</li>" for r in failed) + "</ul>")
    figs = []
    cmap = {m: METHOD_COLORS[j % len(METHOD_COLORS)] for j, m in enumerate(methods)}
    for s in seqs:
        gt = gt_for(s) if gt_for else None
        ests, errs, runs = {}, {}, {}
        for meth in methods:
            rd = median_run(s, meth)
            label = meth
            if not rd:  # a failed cell: its first run that finished, drawn as failed
                rd = next((r["run_dir"] for r in results if r["cell"]["seq"] == s and cell_method(r["cell"]) == meth
                           and r.get("run_dir") and (Path(r["run_dir"]) / "metrics.json").exists()), None)
                label = f"{meth} (failed)"
            if not rd:
                continue
            try:
                est, _ = _read_frames(Path(rd))
                m = json.loads((Path(rd) / "metrics.json").read_text())
            except Exception:
                continue
            runs[label] = m
            al = _aligned(gt, est) if gt is not None and len(gt) else None
            if al is not None:
                ests[label] = al[0]
                errs[label] = (al[0], al[1])
            else:
                ests[f"{label} (raw)"] = est.subset(est.tracked())
        if not ests:
            continue
        sid = "s" + "".join(ch if ch.isalnum() else "_" for ch in s)
        body.append(f"<h2>Sequence {html.escape(s)}: all methods (median runs)</h2>")
        span = next(iter(ests.values()))
        top, side = _trajectory_figs(_gt_span(gt, span), ests, s, cmap)
        body.append(f"<div class='grid'><div id='{sid}_top' class='plot'></div><div id='{sid}_side' class='plot'></div></div>")
        figs += [(f"{sid}_top", top), (f"{sid}_side", side)]
        if errs:
            body.append(f"<div class='grid'><div id='{sid}_err' class='plot'></div><div id='{sid}_scale' class='plot'></div></div>")
            # scale drift of metric methods only: without a depth prior (none, classical) the scale is arbitrary
            metric = {k: v for k, v in runs.items() if k.split(" ")[0] not in ("none", "classical")}
            figs += [(f"{sid}_err", _error_fig(gt, errs, s, cmap)), (f"{sid}_scale", _scale_fig(metric, cmap))]
    return write_page(out / REPORT_NAME, page("dsnvo compare", body, figs, compress=compress))
