"""Typed results of the pipeline: a run's metrics, its evaluation, compare cells and tables.

Each class serialises (``to_json``) to exactly the dict the pipeline has always
written (``metrics.json``, ``cells.json``), keys in the same order, and reads
it back (``from_json``), so run directories written before stay readable and
the HTML report and Rerun readers (:mod:`dsnvo.viz`) see the same JSON.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass
class EvalReport:
    """Evaluation of one trajectory against ground truth (:func:`dsnvo.eval.metrics.evaluate`).

    Parameters
    ----------
    ate, rpe, kitti, scale_drift : dict
        The :mod:`dsnvo.eval.metrics` results (ATE in m, RPE, KITTI t_rel % / r_rel deg/100 m, scale drift).
    scale : float
        Sim(3) scale of the scale-drift fit.
    n_gt, n_est, n_matched : int
        Ground-truth poses, estimated poses, associated pairs.
    tracked_fraction : float
        Tracked share of the expected frames.
    failed : bool
        Tracked less than 95 % (tables print "-"), or the evaluation was impossible (``error``).
    align : str
        ``sim3`` or ``se3``.
    notes : list of str
        What the evaluation left out or could not do.
    error : str or None
        Why the evaluation was impossible (then only ``failed`` and ``error`` are set).
    extra : dict
        Keys this class does not know (kept for round trips).
    """

    ate: dict | None = None
    rpe: dict | None = None
    kitti: dict | None = None
    scale_drift: dict | None = None
    scale: float | None = None
    n_gt: int | None = None
    n_est: int | None = None
    n_matched: int | None = None
    tracked_fraction: float | None = None
    failed: bool = False
    align: str | None = None
    notes: list = field(default_factory=list)
    error: str | None = None
    extra: dict = field(default_factory=dict)

    @classmethod
    def impossible(cls, error: str) -> "EvalReport":
        """The report of an evaluation that raised: failed, with the error message."""
        return cls(failed=True, error=error)

    @property
    def ate_rmse(self) -> float | None:
        """ATE RMSE (m) for a table cell; None when the run failed or has no ATE."""
        if self.failed or not self.ate:
            return None
        return self.ate.get("rmse")

    @property
    def ate_scale(self) -> float | None:
        """Scale of the Sim(3) ATE alignment (None without ATE)."""
        return (self.ate or {}).get("scale")

    @property
    def t_rel(self) -> float | None:
        """KITTI translational error (%), None when no segment fits."""
        return (self.kitti or {}).get("t_rel")

    @property
    def r_rel(self) -> float | None:
        """KITTI rotational error (deg/100 m), None when no segment fits."""
        return (self.kitti or {}).get("r_rel")

    _KEYS = ("ate", "rpe", "kitti", "scale_drift", "scale", "n_gt", "n_est", "n_matched", "tracked_fraction",
             "failed", "align", "notes")

    def to_json(self) -> dict:
        """The ``metrics.json`` form (``{"failed": true, "error": ...}`` when impossible)."""
        if self.error is not None:
            return {"failed": True, "error": self.error, **self.extra}
        return {**{k: getattr(self, k) for k in self._KEYS}, **self.extra}

    @classmethod
    def from_json(cls, d: dict | None) -> "EvalReport | None":
        """Inverse of :meth:`to_json`; None for a missing or empty evaluation."""
        if not d:
            return None
        known = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        return cls(**{k: v for k, v in d.items() if k in known}, extra={k: v for k, v in d.items() if k not in known})


@dataclass
class RunMetrics:
    """Figures of one finished run (``metrics.json``).

    Parameters
    ----------
    sequence : str
        Sequence id.
    frames : int
        Frames written (rows of ``frames.csv``).
    frame_range : list of int
        ``[start, stop)`` frame indices run.
    keyframes : int
        Keyframes after the run.
    depth : str
        Depth provider spec.
    ba_enabled : bool
        Local BA on.
    seed : int
        Run seed.
    tracked_fraction : float
        Tracked share of the frames after initialisation.
    initializing_frames, lost_frames, dropped_frames, new_maps, relocalized : int
        Frames per tracking status.
    map_points : int
        Converged map points (``map.ply``).
    timing_ms_per_frame : dict
        Mean ms per frame of read, depth, frontend, ba.
    fps : dict
        ``frontend`` (None when untimed) and ``total`` frames per second.
    wall_s : float
        Wall time of the frame loop and final BA (s).
    ba : dict
        ``runs`` (BA count) and ``mean_final_px`` (mean final reprojection error, px, or None).
    notes : list of str
        Everything the run wants a reader to know (dropped frames, data and provider notes).
    dsnvo_version : str
        Version that wrote the run.
    eval, eval_ba : EvalReport or None
        Evaluation of the online trajectory and of ``trajectory_ba`` (None without ground truth).
    ate_se3, ate_keyframes : dict or None
        SE(3) ATE of the online trajectory; Sim(3) ATE of the keyframes after BA.
    depth_scale : dict or None
        Camera-height adapter's scale estimates.
    height_scale : dict or None
        The map's scale from the camera height (:mod:`dsnvo.frontend.ground_scale`): per keyframe the
        plane's height, the correction and the scale after it.
    depth_correction : dict or None
        The online range correction of the network's depth (:mod:`dsnvo.frontend.depth_correction`):
        the bins, the factor per bin and every update's residuals.
    depth_adapt : dict or None
        The online adaptation of the network (:mod:`dsnvo.depth.providers.adapt`): its options and one entry
        per job.
    extra : dict
        Keys added by others (``viz``) or unknown to this class, kept in order for round trips.
    """

    sequence: str
    frames: int
    frame_range: list
    keyframes: int
    depth: str
    ba_enabled: bool
    seed: int
    tracked_fraction: float
    initializing_frames: int
    lost_frames: int
    dropped_frames: int
    new_maps: int
    relocalized: int
    map_points: int
    timing_ms_per_frame: dict
    fps: dict
    wall_s: float
    ba: dict
    notes: list
    dsnvo_version: str
    eval: EvalReport | None = None
    eval_ba: EvalReport | None = None
    ate_se3: dict | None = None
    ate_keyframes: dict | None = None
    depth_scale: dict | None = None
    height_scale: dict | None = None
    depth_correction: dict | None = None
    depth_adapt: dict | None = None
    extra: dict = field(default_factory=dict)

    @property
    def ate_rmse(self) -> float | None:
        """ATE RMSE (Sim(3), m) of the run, None when it failed or has no ground truth."""
        return self.eval.ate_rmse if self.eval is not None else None

    def to_json(self) -> dict:
        """The ``metrics.json`` dict (optional parts only when present)."""
        out: dict = {}
        for f in dataclasses.fields(self):
            if f.name == "extra":
                continue
            v = getattr(self, f.name)
            if isinstance(v, EvalReport):
                v = v.to_json()
            elif v is None and f.default is None:
                continue
            out[f.name] = v
        out.update(self.extra)
        return out

    @classmethod
    def from_json(cls, d: dict) -> "RunMetrics":
        """Inverse of :meth:`to_json` (a ``metrics.json`` as read)."""
        known = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        kw = {k: v for k, v in d.items() if k in known}
        for k in ("eval", "eval_ba"):
            if k in kw:
                kw[k] = EvalReport.from_json(kw[k])
        return cls(**kw, extra={k: v for k, v in d.items() if k not in known})


#: the ``depth`` of a comparison cell that runs the OpenCV classical baseline (no depth, BA off)
CLASSICAL = "classical"


@dataclass(frozen=True)
class Cell:
    """One run of a comparison: sequence x depth source x BA x run number (``depth`` a provider
    spec or :data:`CLASSICAL`)."""

    seq: str
    depth: str
    ba: bool
    run: int

    @property
    def method(self) -> str:
        """Table column: ``<depth>`` or ``<depth> + BA``."""
        from dsnvo.eval.tables import method_label

        return method_label(self.depth, self.ba)

    def name(self) -> str:
        """Run directory name of the cell."""
        from .sources import provider_label

        label = CLASSICAL if self.depth == CLASSICAL else provider_label(self.depth)
        return f"{label}-{'ba' if self.ba else 'noba'}-r{self.run}"


@dataclass
class CellResult:
    """Summary of one compare cell (an entry of ``cells.json``).

    Parameters
    ----------
    cell : Cell
        What was run.
    failed : bool
        The run failed (tracking lost, no ground truth) or crashed.
    reused : bool
        A finished run directory was reused.
    ate, scale, tracked, t_rel, r_rel : float or None
        ATE RMSE (m), Sim(3) scale, tracked fraction, KITTI t_rel (%) and r_rel (deg/100 m).
    ate_se3 : float or None
        ATE RMSE after an SE(3) alignment (m): no scale correction, what a metric trajectory is judged by.
    ate_ba : float or None
        Sim(3) ATE RMSE (m) of ``trajectory_ba`` (the frames re-anchored on the keyframes as BA and
        the scale corrections left them); None where it was not evaluated.
    run_dir : str or None
        The run directory (None when the run raised).
    error : str or None
        Why the cell failed to run.
    traceback : str or None
        End of the traceback of a crash that was not a dsnvo error.
    """

    cell: Cell
    failed: bool
    reused: bool = False
    ate: float | None = None
    scale: float | None = None
    tracked: float | None = None
    t_rel: float | None = None
    r_rel: float | None = None
    ate_se3: float | None = None
    ate_ba: float | None = None
    run_dir: str | None = None
    error: str | None = None
    traceback: str | None = None

    @classmethod
    def from_metrics(cls, cell: Cell, m: RunMetrics, run_dir: str, reused: bool) -> "CellResult":
        """The summary of a finished run."""
        ev, eb = m.eval, m.eval_ba
        ok = ev is not None and not ev.failed
        return cls(cell=cell, failed=bool(ev.failed) if ev is not None else True, reused=reused, ate=m.ate_rmse,
                   scale=ev.ate_scale if ev else None, tracked=m.tracked_fraction,
                   t_rel=ev.t_rel if ev else None, r_rel=ev.r_rel if ev else None,
                   ate_se3=(m.ate_se3 or {}).get("rmse") if ok else None,
                   ate_ba=eb.ate_rmse if ok and eb is not None and not eb.failed else None, run_dir=run_dir)

    def to_json(self) -> dict:
        """The ``cells.json`` entry."""
        c = dataclasses.asdict(self.cell)
        if self.run_dir is None and self.traceback is None:  # a dsnvo error
            return {"cell": c, "failed": True, "error": self.error, "reused": False}
        if self.run_dir is None:  # a crash
            return {"cell": c, "failed": True, "reused": False, "error": self.error, "traceback": self.traceback}
        return {"cell": c, "failed": self.failed, "reused": self.reused, "ate": self.ate, "scale": self.scale,
                "tracked": self.tracked, "t_rel": self.t_rel, "r_rel": self.r_rel, "ate_se3": self.ate_se3,
                "ate_ba": self.ate_ba, "run_dir": self.run_dir}


@dataclass
class MethodSummary:
    """One cell of the compare tables: a method on a sequence, median over its runs.

    Parameters
    ----------
    seq, method : str
        Sequence and table column.
    ate, scale, t_rel, ate_se3, ate_ba : float or None
        Median ATE RMSE (m, Sim(3)), scale, t_rel (%), SE(3) ATE RMSE (m) and Sim(3) ATE RMSE of
        ``trajectory_ba`` (m); None ("-") when most runs failed.
    median_run : str or None
        Run directory of the median-ATE run.
    """

    seq: str
    method: str
    ate: float | None = None
    scale: float | None = None
    t_rel: float | None = None
    ate_se3: float | None = None
    ate_ba: float | None = None
    median_run: str | None = None


@dataclass
class CompareResult:
    """Everything :func:`dsnvo.pipeline.compare` produced.

    Parameters
    ----------
    seqs, methods : list of str
        Table rows and columns.
    summaries : list of MethodSummary
        One per (sequence, method).
    cells : list of CellResult
        Every run.
    tables : dict
        Markdown text of the ``ate``, ``scale`` and ``t_rel`` tables.
    out : str
        Output directory.
    report : str or None
        Path of ``report.html`` (None when it could not be written).
    """

    seqs: list
    methods: list
    summaries: list
    cells: list
    tables: dict = field(default_factory=dict)
    out: str = ""
    report: str | None = None

    def summary(self, seq: str, method: str) -> MethodSummary | None:
        """The table cell of ``method`` on ``seq``."""
        return next((s for s in self.summaries if s.seq == seq and s.method == method), None)

    def rows(self, kind: str) -> dict:
        """``{seq: {method: value}}`` of ``kind`` (``ate``, ``scale``, ``t_rel``, ``ate_se3``, ``ate_ba``), as
        :mod:`dsnvo.eval.tables` takes."""
        out: dict = {s: {} for s in self.seqs}
        for sm in self.summaries:
            out[sm.seq][sm.method] = getattr(sm, kind)
        return out

    @property
    def ate(self) -> dict:
        """ATE rows (median ATE RMSE, m)."""
        return self.rows("ate")

    @property
    def scale(self) -> dict:
        """Scale rows (median Sim(3) scale)."""
        return self.rows("scale")

    @property
    def t_rel(self) -> dict:
        """t_rel rows (median KITTI t_rel, %)."""
        return self.rows("t_rel")

    @property
    def reused(self) -> int:
        """Cells that reused a finished run."""
        return sum(c.reused for c in self.cells)

    def median_run(self, seq: str, method: str) -> str | None:
        """Run directory of the median run of ``method`` on ``seq`` (None when failed)."""
        sm = self.summary(seq, method)
        return sm.median_run if sm is not None else None
