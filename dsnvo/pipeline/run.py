"""``run_sequence``: one sequence through depth provider -> front end -> bundle adjustment -> evaluation.

The frames stream through :class:`~dsnvo.frontend.vo.SemiDirectVO` (or the
classical baseline); the trajectory is appended to the run directory as it is
computed (:mod:`dsnvo.pipeline.rundir`), a resume snapshot is written every few
keyframes, and the run is evaluated at the end (:mod:`dsnvo.pipeline.finish`).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsnvo import __version__
from dsnvo.core import config as cfgmod
from dsnvo.core.errors import ConfigError, DataError, DepthError
from dsnvo.core.fileio import atomic_write_text
from dsnvo.core.lie import inverse_matrix
from dsnvo.core.snapshot import load_snapshot, save_snapshot
from dsnvo.core.types import TrackStatus

from .ba import BAJob, ba_scheduler, ba_step
from .config import DepthOptions, PipelineOptions
from .finish import FinishedRun, finish_run
from .results import RunMetrics
from dsnvo.data.rundir import HeldRows, RunWriters
from .sources import (depth_spec, make_depth_provider, open_sequence, parse_frames, provider_label, run_name,
                      set_threads)


#: the distributions whose versions a run's figures depend on (RANSAC, solvers, kernels, network)
RUN_PACKAGES = ("numpy", "scipy", "opencv-python-headless", "opencv-python", "gtsam", "numba", "torch", "evo", "open3d-cpu",
                "open3d")


def package_versions(names=RUN_PACKAGES) -> dict[str, str]:
    """``{distribution: version}`` of those of ``names`` that are installed (for ``meta.json``: two
    runs of one commit on different versions can differ: a chaotic step such as a RANSAC sample
    or a solver's last digit is enough)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for n in names:
        try:
            out[n] = version(n)
        except PackageNotFoundError:
            continue
    return out


class _Progress:
    """tqdm bar with fps, tracking state and keyframe count; silent off a terminal."""

    def __init__(self, total: int, enabled: bool, desc: str):
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True, file=sys.stderr)

    def update(self, status: str, n_kf: int, n_tracked: int) -> None:
        """Advance the bar by one frame and show the tracking status, keyframe and feature counts."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"{status} kf={n_kf} feat={n_tracked}", refresh=False)
            self.bar.update(1)

    def close(self):
        """Close the bar (no-op off a terminal)."""
        if self.bar is not None:
            self.bar.close()


@dataclass
class _RunState:
    """Everything needed to continue a run after a crash (pickled in ``state/snapshot.pkl``)."""

    next_index: int
    rows_written: int
    vo: object
    n_keyframes: int
    timing: dict
    ba_job: BAJob | None = None  # asynchronous BA in flight
    #: frame index -> (D, scale): the step ``T_output^-1 T_tracked`` from a keyframe's output pose to
    #: the pose the frames after it were tracked against (after its own inline BA), and the
    #: camera-height scale both were in; the reference of their offsets in ``trajectory_ba``
    kf_tracked: dict = field(default_factory=dict)


class _MemoDepth:
    """Zero-argument callable: the provider's depth of one frame, computed (and unit-checked)
    on the first call only; ``seconds`` is the time that took (0 when never called)."""

    def __init__(self, provider, item, camera, check_units: bool):
        self.provider, self.item, self.camera, self.check_units = provider, item, camera, check_units
        self.seconds = 0.0
        self._done = False
        self._value = None

    def __call__(self):
        if self._done:
            return self._value
        from dsnvo.depth.providers import check_depth_units

        t1 = time.perf_counter()
        depth = self.provider.predict(self.item, self.camera)
        item = self.item
        if depth is not None:
            if depth.shape != item.image.shape[:2]:
                raise DepthError(f"depth provider {self.provider.name!r} returned a {depth.shape[1]}x{depth.shape[0]} "
                                 f"map for a {item.image.shape[1]}x{item.image.shape[0]} frame {item.index}")
            if self.check_units and not getattr(self.provider, "sparse", False):  # sparse: metric by construction
                check_depth_units(depth, self.provider.name)
        self.seconds = time.perf_counter() - t1
        self._done, self._value = True, depth
        return depth

    @property
    def value(self):
        """The depth if it was computed, else None (never computes)."""
        return self._value if self._done else None


def _lazy_depth(provider, item, camera, depth: DepthOptions) -> _MemoDepth | None:
    """None for the ``none`` provider (no depth source), else a memoising callable."""
    if getattr(provider, "name", None) == "none":
        return None
    return _MemoDepth(provider, item, camera, depth.check_units)


def process_frame(vo, item, provider, camera, depth: DepthOptions):
    """``item`` through the front end with the provider's depth, computed where the front end
    consumes it (:attr:`~dsnvo.frontend.base.FrontEnd.lazy_depth`) or up front; ``(result, the
    memoised depth or None)``."""
    lazy = _lazy_depth(provider, item, camera, depth)
    res = vo.process(item, lazy if lazy is not None and vo.lazy_depth else (None if lazy is None else lazy()))
    return res, lazy


#: ``frontend`` options whose ``"learned"`` value the pipeline resolves: (value for network
#: depth, value otherwise).
_LEARNED = {
    "standby_with_depth": ("always", "never"),
    "first_map": ("two_view", "depth"),
    "init_ransac_method": ("usac_accurate", "ransac"),
}


def frontend_options(cfg: PipelineOptions, ds=None):
    """``cfg.frontend`` with the ``"learned"`` values resolved for this run's provider: for network
    depth (:data:`~dsnvo.depth.providers.base.NETWORK_KINDS`) ``standby_with_depth = "always"``,
    ``first_map = "two_view"`` and ``init_ransac_method = "usac_accurate"``, else "never", "depth"
    and "ransac"; ``ba_prior_range_provider = "learned"``: "always" for network depth and stereo
    (both have a sigma of their own and are least sure far away), else "never";
    ``ba_prior_mode = "learned"``: "point" for stereo (a sigma from its disparity model, errors
    independent per pixel), else "keyframe"; ``kf_min_dist = -1``: 0.06 for stereo, else 0.12
    (:data:`~dsnvo.frontend.mapping.KF_MIN_DIST`); ``height_settle = -1``: 7 for ``none``, else 5
    (:data:`~dsnvo.frontend.ground_scale.HEIGHT_SETTLE`); ``mono_standby_mode = "auto"``: "points"
    with the keyframe BA on, "swap" without; and ``camera_height = -1``: the reader's rig height
    (``ds.camera_height``; 0 = off where it has none) for network depth and ``none``; 0 (off) for the
    measured depth of ``stereo`` and ``gt``, whose scale is the sensor's (the plane fit adds noise)."""
    spec = depth_spec(cfg.depth.provider)
    o = cfg.frontend
    if o.camera_height < 0:
        h = 0.0 if spec.is_metric_sensor else float(getattr(ds, "camera_height", 0.0) or 0.0)
        o = dataclasses.replace(o, camera_height=h)
    if o.ba_prior_mode == "learned":
        o = dataclasses.replace(o, ba_prior_mode="point" if spec.kind == "stereo" else "keyframe")
    if o.ba_prior_range_provider == "learned":
        o = dataclasses.replace(o, ba_prior_range_provider="always" if spec.is_network or spec.kind == "stereo"
                                else "never")
    from dsnvo.frontend.ground_scale import HEIGHT_SETTLE
    from dsnvo.frontend.mapping import KF_MIN_DIST

    if o.kf_min_dist < 0:
        o = dataclasses.replace(o, kf_min_dist=KF_MIN_DIST.get(spec.kind, KF_MIN_DIST["default"]))
    if o.height_settle < 0:
        o = dataclasses.replace(o, height_settle=HEIGHT_SETTLE.get(spec.kind, HEIGHT_SETTLE["default"]))
    if o.mono_standby_mode == "auto":
        o = dataclasses.replace(o, mono_standby_mode="points" if cfg.backend.enabled else "swap")
    asked = [k for k in _LEARNED if getattr(o, k) == "learned"]
    if not asked:
        return o
    pick = 0 if spec.is_network else 1
    return dataclasses.replace(o, **{k: _LEARNED[k][pick] for k in asked})


def _resolved_note(asked, vo) -> str | None:
    """A note naming the ``frontend`` values this run resolved (``"learned"``, ``"auto"``,
    ``grid_size = 0``) as the front end uses them; None when none was or for the baseline."""
    used = getattr(vo, "o", None)
    if not isinstance(used, type(asked)):
        return None
    diffs = [f"{f} {getattr(asked, f)!r} -> {getattr(used, f)!r}" for f in asked.field_names()
             if getattr(asked, f) != getattr(used, f)]
    return "front end options resolved for this run: " + ", ".join(diffs) if diffs else None


def _open_data(cfg: PipelineOptions, seq: str):
    """Open ``seq``; the reader's warnings are printed and returned as notes."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = open_sequence(cfg, seq)
    data_notes = [str(w.message) for w in caught]
    for msg in data_notes:
        print(f"dsnvo: warning: {msg}", file=sys.stderr)
    return ds, data_notes


def _colour_for_provider(cfg: PipelineOptions, seq: str, ds, provider):
    """A network trained on colour gets ``image_2`` when the sequence has it, else a warning says it does not.

    Returns ``(cfg, ds, notes)``: ``cfg`` with ``data.color`` set and ``ds`` reopened when switched.
    """
    notes: list[str] = []
    if getattr(provider, "grey_input", True) is False and not cfg.data.color:
        if ds.colour_dir.is_dir():
            cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, color=True))
            ds = open_sequence(cfg, seq)
            notes.append(f"depth network {provider.name} takes colour: reading {ds.colour_dir.name}")
        else:
            msg = (f"depth network {provider.name} was trained on colour images but {seq} has no "
                   f"{ds.colour_dir.name}: it receives the grey image copied to 3 channels")
            if cfg.run.strict:
                raise DataError(f"{ds.colour_dir}: missing; {msg} (--strict)")
            notes.append(msg)
        print(f"dsnvo: warning: {notes[-1]}", file=sys.stderr)
    return cfg, ds, notes


def run_sequence(cfg: PipelineOptions, seq: str, *, frames: str | None = None, name: str | None = None,
                 resume: bool = False, command: str = "", record=False) -> RunMetrics:
    """Run one sequence end to end.

    Parameters
    ----------
    cfg : PipelineOptions
        The configuration (``run.out`` is the output root).
    seq : str
        KITTI id or synthetic preset.
    frames : str, optional
        Frame range ``A:B`` (default: all).
    name : str, optional
        Run directory name (default :func:`~dsnvo.pipeline.sources.run_name`).
    resume : bool
        Continue an interrupted run from its snapshot (a finished run is returned as it is).
    command : str
        Command line recorded in ``meta.json``.
    record : bool or dsnvo.viz.RecordOptions
        Also write a Rerun ``recording.rrd``.

    Returns
    -------
    RunMetrics
        The metrics, also written to ``OUT/<seq>/<name>/metrics.json``.
    """
    run = SequenceRun(cfg, seq, frames=frames, name=name, resume=resume, command=command)
    if run.finished is not None:
        return run.finished
    run.start(record)
    try:
        for item, t_read in run.frames():
            run.step(item, t_read)
        run.end_of_frames()
    finally:
        run.close()
    return run.finish()


class SequenceRun:
    """One run of :func:`run_sequence`: opened (or resumed) by the constructor, then :meth:`start`,
    :meth:`step` for every item of :meth:`frames`, :meth:`end_of_frames`, :meth:`close` (always) and
    :meth:`finish` (final BA, evaluation, metrics.json, report).

    ``finished`` is the metrics of a run that ``resume`` found already finished (nothing to do), else None.
    """

    def __init__(self, cfg: PipelineOptions, seq: str, *, frames: str | None = None, name: str | None = None,
                 resume: bool = False, command: str = ""):
        from dsnvo.frontend import make_frontend

        set_threads(cfg.run.threads)
        import cv2

        cv2.setRNGSeed(int(cfg.run.seed))
        np.random.seed(cfg.run.seed % 2**32)

        ds, self.data_notes = _open_data(cfg, seq)
        self.seq = seq = ds.seq  # a raw drive's short form (2011_09_26/0009) names its run by the drive
        self.start_index, self.stop_index = parse_frames(frames, ds.num_frames)
        self.run_dir = run_dir = Path(cfg.run.out) / seq / (name or run_name(cfg))
        run_dir.mkdir(parents=True, exist_ok=True)
        self.state_path = run_dir / "state" / "snapshot.pkl"
        self.metrics_path = run_dir / "metrics.json"

        self.provider = make_depth_provider(cfg, ds.camera)
        self.cfg, self.ds, self.colour_notes = _colour_for_provider(cfg, seq, ds, self.provider)
        cfg, ds = self.cfg, self.ds
        self.camera = ds.camera
        self.finished: RunMetrics | None = None

        state: _RunState | None = None
        if resume and self.metrics_path.exists() and not self.state_path.exists():
            self.finished = RunMetrics.from_json(json.loads(self.metrics_path.read_text()))
            return
        if resume and self.state_path.exists():
            state = load_snapshot(self.state_path)
            if not isinstance(state, _RunState):
                raise DataError(f"{self.state_path}: not a dsnvo run snapshot")
            state.__dict__.setdefault("kf_tracked", {})  # a snapshot of an earlier dsnvo version
        if not resume and self.state_path.exists():
            self.state_path.unlink()
        self.metrics_path.unlink(missing_ok=True)

        atomic_write_text(run_dir / "config.toml", cfgmod.dump_toml(cfg))
        self.meta = {"dsnvo_version": __version__, "sequence": seq, "frames": [self.start_index, self.stop_index],
                     "command": command, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "resumed": bool(state),
                     "packages": package_versions()}
        atomic_write_text(run_dir / "meta.json", json.dumps(self.meta, indent=2))

        if state is None:
            # the run seed reaches the front end's random choices (two-view RANSAC order) only from here
            vo = make_frontend(cfg.run.frontend, self.camera, frontend_options(cfg, ds), seed=int(cfg.run.seed))
            state = _RunState(next_index=self.start_index, rows_written=0, vo=vo, n_keyframes=0,
                              timing={"read": 0.0, "depth": 0.0, "frontend": 0.0, "ba": 0.0, "frames": 0})
        self.state = state
        self.vo = state.vo
        #: the network adapted online (:mod:`dsnvo.depth.providers.adapt`) is told every frame
        self.adapting = hasattr(self.provider, "after_frame")

    def start(self, record=False) -> None:
        """Open the outputs and the recording, note what this run is, start BA and the read-ahead."""
        from dsnvo import viz
        from dsnvo.depth.providers import trained_overlap

        from .prefetch import Prefetcher, read_ahead

        cfg, ds, vo, state, seq = self.cfg, self.ds, self.vo, self.state, self.seq
        # the semi-direct front end asks for depth only where it consumes it (keyframes, new maps)
        self.lazy_ok = vo.lazy_depth
        self.writers = RunWriters(self.run_dir, truncate_to=state.rows_written)
        self.held = HeldRows(self.writers)
        self.rec = viz.open_recorder(record, self.run_dir, self.camera, ds, name=f"{seq}/{self.run_dir.name}")
        self.notes = self.data_notes + self.colour_notes + list(getattr(self.provider, "notes", []) or [])
        seen = trained_overlap(self.provider, ds.root, seq, (self.start_index, self.stop_index), seq_dir=ds.seq_dir)
        if seen:
            self.notes.append(seen)
        resolved = _resolved_note(cfg.frontend, vo)
        if resolved:
            self.notes.append(resolved)
        self.ba_log: list[dict] = []
        self.progress = _Progress(self.stop_index - state.next_index, cfg.run.progress,
                                  f"{seq} {provider_label(cfg.depth.provider)}")
        self.ba = ba_scheduler(cfg.backend)
        if self.ba is not None:
            self.ba.restore(state, cfg.backend)
        if cfg.run.frontend == "semidirect":
            from dsnvo.frontend.warmup import warm_up

            warm_up()  # the numba kernels load here, not inside the first frames' timings
        if cfg.backend.enabled and cfg.backend.ba.solver == "schur":
            from dsnvo.backend.ba.solve import warm_up as warm_up_ba

            warm_up_ba()
        self.t_wall = self.t_snap = time.perf_counter()
        if cfg.run.prefetch < 0:
            raise ConfigError(f"run.prefetch must be >= 0, got {cfg.run.prefetch}")
        if cfg.run.snapshot_min_s < 0:
            raise ConfigError(f"run.snapshot_min_s must be >= 0, got {cfg.run.snapshot_min_s}")
        self.it = read_ahead(ds.iter_frames(state.next_index, self.stop_index), cfg.run.prefetch)
        self._prefetcher = isinstance(self.it, Prefetcher)
        if self._prefetcher and hasattr(vo, "peek_next"):
            vo.peek_next = self.it.peek  # the standby's KLT into the next frame can start early (same result)

    def frames(self):
        """The frames still to process, each as ``(item, seconds its reading took)``."""
        while True:
            t0 = time.perf_counter()
            try:
                item = next(self.it)
            except StopIteration:
                return
            yield item, time.perf_counter() - t0

    def step(self, item, t_read: float) -> None:
        """One frame (read in ``t_read`` s): due BA merges, the front end (with the provider's depth),
        the keyframe's BA, its output rows, timings, the recording and, at keyframes, the resume snapshot."""
        from dsnvo.data.kitti import DroppedFrame

        cfg, vo, state, sched = self.cfg, self.vo, self.state, self.ba
        t_depth, t_ba = 0.0, 0.0
        depth = info = None
        if sched is not None:  # merge a BA result due at this frame, before the frame is tracked
            t2 = time.perf_counter()
            self.ba_log += sched.step(vo, cfg.backend, state, item.index, None)
            t_ba += time.perf_counter() - t2
        if isinstance(item, DroppedFrame):
            res = vo.process_dropped(item.index, item.timestamp)
            self.notes.append(f"frame {item.index} dropped: {item.reason}")
        else:
            res, lazy = process_frame(vo, item, self.provider, self.camera, cfg.depth)
            t_depth = 0.0 if lazy is None else lazy.seconds
            depth = lazy.value if lazy is not None else None  # for the recording: only where it was computed
            if self.adapting:
                self.provider.after_frame(item, self.camera, res, vo)
            if res.is_keyframe:
                state.n_keyframes += 1
                if sched is not None:
                    t2 = time.perf_counter()
                    infos = sched.step(vo, cfg.backend, state, item.index, True)
                    t_ba += time.perf_counter() - t2
                    self.ba_log += infos
                    info = infos[-1] if infos else None
                kf = getattr(getattr(vo, "map", None), "keyframes", {}).get(res.index)
                if kf is not None:  # its BA's step from the output pose, and the scale both are in
                    state.kf_tracked[res.index] = (inverse_matrix(res.T_w_c) @ kf.T_w_c,
                                                   float(getattr(vo, "scale_correction", 1.0)))
        t_front = float(sum(res.timings.values())) if res.timings else 0.0
        if self.lazy_ok and t_depth > 0:  # depth computed inside the front end's stages
            t_front = max(t_front - t_depth, 0.0)
        row = [res.index, f"{res.timestamp:.6f}", TrackStatus(res.status).name, res.n_tracked,
               int(res.is_keyframe), f"{t_read:.5f}", f"{t_depth:.5f}", f"{t_front:.5f}", f"{t_ba:.5f}",
               f"{getattr(vo, 'scale_correction', 1.0):.6f}"]
        # fsync at keyframes, every line flushed; lines of frames awaiting a two-view map wait for their pose
        state.rows_written += self.held.add(res, row, getattr(vo, "recoverable_from", None),
                                            hold=getattr(vo, "scale_pending", False))
        self.rec.frame(item, depth, res, vo, times_s={"read": t_read, "depth": t_depth, "ba": t_ba}, ba=info)
        state.next_index = res.index + 1
        tm = state.timing
        tm["read"] += t_read
        tm["depth"] += t_depth
        tm["frontend"] += t_front
        tm["ba"] += t_ba
        tm["frames"] += 1
        self.progress.update(TrackStatus(res.status).name, state.n_keyframes, res.n_tracked)
        if (res.is_keyframe and cfg.run.snapshot_every > 0 and state.n_keyframes % cfg.run.snapshot_every == 0
                and time.perf_counter() - self.t_snap >= cfg.run.snapshot_min_s):
            save_snapshot(self.state_path, state)
            self.t_snap = time.perf_counter()

    def end_of_frames(self) -> None:
        """The BA still in flight is merged (and timed) before the end."""
        if self.ba is not None:
            t2 = time.perf_counter()
            self.ba_log += self.ba.finish(self.vo, self.cfg.backend, self.state)
            self.state.timing["ba"] += time.perf_counter() - t2

    def close(self) -> None:
        """After :meth:`start`: stop the read-ahead, the BA worker and the adaptation; flush the held
        rows and close the files (also after an error: what was computed stays written)."""
        if self._prefetcher:
            self.it.close()
        if hasattr(self.vo, "peek_next"):
            self.vo.peek_next = None
        self.progress.close()
        self.state.rows_written += self.held.flush()
        self.writers.close()
        if self.ba is not None:
            self.ba.close()
        if self.adapting:
            self.provider.close()

    def finish(self) -> RunMetrics:
        """The final BA, the evaluation, metrics.json, the report; the run's :class:`RunMetrics`."""
        from .hooks import after_run

        cfg, ds, vo, seq, run_dir, provider = self.cfg, self.ds, self.vo, self.seq, self.run_dir, self.provider
        if cfg.backend.final_ba:
            info = ba_step(vo, cfg.backend, full=True)
            if info:
                info["final"] = True
                self.ba_log.append(info)
        wall = time.perf_counter() - self.t_wall
        metrics = finish_run(FinishedRun(ds=ds, vo=vo, run_dir=run_dir, seq=seq, cfg=cfg, kf_tracked=self.state.kf_tracked,
                                         frame_range=(self.start_index, self.stop_index), timing=self.state.timing,
                                         notes=self.notes, ba_log=self.ba_log, wall_s=wall))
        if self.adapting:
            metrics.depth_adapt = provider.summary()["adapt"]
            provider.save(run_dir / "dsn_adapted.pt", {"root": str(ds.root), "seq": seq,
                                                       "frames": [self.start_index, self.stop_index],
                                                       **({"seq_dir": str(ds.seq_dir)} if ds.seq_dir else {})})
        elif hasattr(provider, "summary"):
            metrics.depth_scale = provider.summary()  # camera-height adapter: estimated factors (not resumed)
        if getattr(vo, "height", None) is not None:
            metrics.height_scale = vo.height.summary()  # the map's camera-height scale, per keyframe
        if getattr(vo, "correction", None) is not None:
            metrics.depth_correction = vo.correction.summary()  # the online range correction, per update
        doc = metrics.to_json()
        after_run(ds, vo, run_dir, doc, self.rec)  # report.html (+ closes recording.rrd); adds doc["viz"]
        atomic_write_text(self.metrics_path, json.dumps(doc, indent=2, default=float))
        self.state_path.unlink(missing_ok=True)
        self.meta["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        atomic_write_text(run_dir / "meta.json", json.dumps(self.meta, indent=2))
        return RunMetrics.from_json(doc)
