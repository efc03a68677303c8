"""The one module that wires data, depth, front end, back end and evaluation.

``run_sequence`` streams the frames of one sequence through
depth provider -> :class:`~dsnvo.frontend.vo.SemiDirectVO` -> GTSAM local BA,
appending the trajectory to disk as it is computed, and evaluates the result
against ground truth when the sequence has poses. ``compare`` runs a grid of
(sequence, depth, BA, run) cells on a local process pool or on Ray and writes
the paper-style table. ``demo`` is the embedded, download-free showcase.

Run directory layout (``OUT/<seq>/<run-name>/``)::

    config.toml            fully resolved configuration (re-run with --config)
    meta.json              dsnvo version, command, sequence, start/end time
    frames.csv             per frame: status, tracked features, keyframe, stage times
    trajectory.kitti.txt   all frames, KITTI 3x4 (appended while running)
    trajectory.tum.txt     all frames, TUM
    keyframes.kitti.txt    keyframes after BA, KITTI      (written at the end)
    keyframes.tum.txt      keyframes after BA, TUM
    metrics.json           ATE/RPE/t_rel/r_rel/scale, tracking and timing figures
    trajectory.png         top-down plot against ground truth
    map.ply                converged map points (Open3D)
    report.html            self-contained interactive report (dsnvo.viz.report)
    recording.rrd          Rerun recording, with --record (dsnvo.viz.record)
    state/snapshot.pkl     resume point (front-end state), removed when the run ends
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsnvo import __version__
from dsnvo.backend.ba import BAOptions
from dsnvo.core import config as cfgmod
from dsnvo.core.errors import ConfigError, DataError, DepthError, DsnvoError
from dsnvo.core.fileio import atomic_write_text
from dsnvo.core.snapshot import load_snapshot, save_snapshot
from dsnvo.core.types import TrackStatus, Trajectory
from dsnvo.frontend.options import FrontendOptions

FRAME_FIELDS = ["index", "timestamp", "status", "n_tracked", "keyframe", "t_read", "t_depth", "t_frontend", "t_ba"]


# ============================================================================ config
@dataclass
class DataConfig:
    root: str = ""
    """Dataset root in the KITTI Odometry layout (ROOT/sequences/NN); --data, then $DSNVO_DATA override it."""
    cache: str = ""
    """Directory for generated synthetic presets (default $DSNVO_CACHE or ~/.cache/dsnvo/synthetic)."""
    color: bool = False
    """Read the colour cameras (image_2/3) instead of the grey ones (image_0/1)."""


@dataclass
class DepthConfig:
    provider: str = "dsn"
    """Depth source: dsn[:CKPT], torchscript:FILE, folder:DIR, stereo, gt, none."""
    device: str = "cpu"
    """Torch device of network providers (cpu, cuda)."""
    check_units: bool = True
    """Stop when a provider's depth looks like millimetres or inverse depth."""
    camera_height: float = 0.0
    """Camera height above the road (m; KITTI 1.65). > 0 rescales network depth (dsn, torchscript, folder) so the
    road plane fitted in it lies at this height (dsnvo.depth.height); 0 = off. Also what 'scale=height' uses."""


@dataclass
class BackendConfig:
    enabled: bool = True
    """Local bundle adjustment after every new keyframe (--ba/--no-ba)."""
    window: int = 10
    """Keyframes in the local BA window."""
    depth_priors: bool = True
    """Add each point's predicted depth in its first keyframe as a factor."""
    final_ba: bool = False
    """Full BA over all keyframes at the end of the run (--final-ba)."""
    async_merge_frames: int = 0
    """0: BA inline after each keyframe (synchronous). K > 0: the keyframe's BA runs in a worker process and
    its result is merged just before frame keyframe+K is tracked (waiting for the worker if needed), so a run
    is identical for a given K whatever the machine speed. One BA in flight; a keyframe made meanwhile gets
    its BA at that merge."""
    ba: BAOptions = field(default_factory=BAOptions)
    """Optimiser options (noise, robust kernel, outlier threshold)."""


@dataclass
class RunConfig:
    seed: int = 0
    """Seed of every random generator (OpenCV RANSAC, torch, numpy)."""
    out: str = "runs"
    """Output root; a run writes OUT/<seq>/<run-name>/."""
    threads: int = 1
    """Threads for numpy/OpenCV/torch; fixed so results are reproducible."""
    frontend: str = "semidirect"
    """Front end: "semidirect" (dsnvo's CNN-SVO) or "classical" (OpenCV FAST+KLT+PnP baseline, no depth prior)."""
    snapshot_every: int = 5
    """Keyframes between resume snapshots (0: never)."""
    progress: bool = True
    """Progress bar on a terminal (never when stderr is not a tty)."""


@dataclass
class PipelineConfig:
    data: DataConfig = field(default_factory=DataConfig)
    """Where sequences are read from."""
    depth: DepthConfig = field(default_factory=DepthConfig)
    """Depth provider."""
    frontend: FrontendOptions = field(default_factory=FrontendOptions)
    """Semi-direct tracking and mapping."""
    backend: BackendConfig = field(default_factory=BackendConfig)
    """GTSAM bundle adjustment."""
    run: RunConfig = field(default_factory=RunConfig)
    """Run control."""


def load_config(file: str | None = None, overrides: list[str] | None = None, extra: dict | None = None) -> PipelineConfig:
    return cfgmod.resolve(PipelineConfig, file, overrides, extra)


#: ``--preset NAME``: a configuration layer between the defaults and the ``--config`` file.
#: "paper": CNN-SVO as the paper ran it (rpg_svo's vo_kitti.yaml of yan99033/CNN-SVO: 30 px
#: grid, 4 pyramid levels, 200 features, quality 50 / drop 150, keyframe distance 0.01,
#: Shi-Tomasi score 30, 2 px thresholds, 10 iterations everywhere, BA over 5 core
#: keyframes; CNN-SVO seed initialisation and convergence) and no depth priors in BA.
PRESETS: dict[str, dict] = {
    "paper": {
        "frontend": {
            "grid_size": 30, "n_pyr_levels": 4, "align_max_level": 3, "align_min_level": 2,
            "max_features": 200, "quality_min_good": 50, "quality_max_drop_fts": 150, "quality_max_drop": 1.0,
            "kf_min_dist": 0.01, "pose_outlier_px": 2.0, "align_max_iter": 10, "feature_align_max_iter": 10,
            "structure_max_iter": 10, "reproject_n_keyframes": 20, "seed_rule": "cnn", "seed_cnn_divisor": 6.0,
            "seed_convergence_rule": "cnn", "seed_convergence_cnn": 50.0, "weak_depth_points": False,
            "weak_seed_convergence_rel": 0.0, "corner_score": "shi_tomasi", "corner_min_score": 30.0,
        },
        "backend": {"window": 5, "depth_priors": False, "ba": {"max_iterations": 10}},
    },
}


def config_from_args(args) -> PipelineConfig:
    """Defaults <- --preset <- --config file <- explicit CLI flags <- --set overrides."""
    extra: dict = {}
    if getattr(args, "data", None):
        extra.setdefault("data", {})["root"] = args.data
    if getattr(args, "depth", None) and getattr(args, "command", None) != "compare":
        from dsnvo.depth.providers import split_depth_specs

        specs = split_depth_specs(args.depth)
        if len(specs) > 1:
            raise ConfigError(f"--depth {args.depth!r} names {len(specs)} providers; `dsnvo run` takes one "
                              f"(use `dsnvo compare --depth {args.depth}` to run several)")
        extra.setdefault("depth", {})["provider"] = specs[0]
    if getattr(args, "ba", None) is not None:
        extra.setdefault("backend", {})["enabled"] = bool(args.ba)
    if getattr(args, "final_ba", None):
        extra.setdefault("backend", {})["final_ba"] = True
    if getattr(args, "out", None):
        extra.setdefault("run", {})["out"] = args.out
    if getattr(args, "seed", None) is not None:
        extra.setdefault("run", {})["seed"] = args.seed
    if getattr(args, "quiet", False):
        extra.setdefault("run", {})["progress"] = False
    preset = getattr(args, "preset", None)
    if preset:
        if preset not in PRESETS:
            raise ConfigError(f"--preset: unknown preset {preset!r}; presets: {', '.join(sorted(PRESETS))}")
        data = cfgmod.merge({}, PRESETS[preset])
        if getattr(args, "config", None):
            data = cfgmod.merge(data, cfgmod.load_file(args.config))
        data = cfgmod.merge(data, extra)
        data = cfgmod.merge(data, cfgmod.parse_overrides(getattr(args, "set", None) or []))
        return cfgmod.build(PipelineConfig, data)
    return load_config(getattr(args, "config", None), getattr(args, "set", None), extra)


# ============================================================================ helpers
def _set_threads(n: int) -> None:
    import cv2

    cv2.setNumThreads(int(n))
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(int(n))
    except Exception:  # pragma: no cover - threadpoolctl missing
        pass


def parse_frames(spec: str | None, n: int) -> tuple[int, int]:
    """``"A:B"`` -> (start, stop) clipped to ``[0, n]``; empty -> whole sequence."""
    if not spec:
        return 0, n
    m = re.fullmatch(r"\s*(\d*)\s*:\s*(\d*)\s*", str(spec))
    if not m:
        raise ConfigError(f"--frames must look like A:B (e.g. 0:200), got {spec!r}")
    a = int(m.group(1)) if m.group(1) else 0
    b = int(m.group(2)) if m.group(2) else n
    b = min(b, n)
    if a >= b:
        raise ConfigError(f"--frames {spec}: empty range for a sequence of {n} frames")
    return a, b


def provider_label(spec: str) -> str:
    """File-system friendly short name of a provider spec (``dsn:/x/m.pt`` -> ``dsn-m``,
    ``dsn,scale=height`` -> ``dsn-scale_height``)."""
    head, _, opts = spec.partition(",")
    kind, _, arg = head.partition(":")
    label = kind if not arg else f"{kind}-{Path(arg).stem or 'x'}"
    if opts:
        label += "-" + opts.replace("=", "_").replace(",", "-")
    return re.sub(r"[^A-Za-z0-9_.-]", "_", label)


def run_name(cfg: PipelineConfig) -> str:
    return f"{provider_label(cfg.depth.provider)}-{'ba' if cfg.backend.enabled else 'noba'}-s{cfg.run.seed}"


def make_depth_provider(cfg: PipelineConfig, camera):
    """The run's depth provider: ``depth.provider``, wrapped in the camera-height
    scale adapter when ``depth.camera_height`` > 0 and the source is a network or
    a folder of maps (stereo and gt are metric by construction)."""
    from dsnvo.depth.height import CameraHeightScale
    from dsnvo.depth.providers import make_provider

    h = float(cfg.depth.camera_height or 0.0)
    p = make_provider(cfg.depth.provider, camera=camera, device=cfg.depth.device, threads=cfg.run.threads,
                      camera_height=h if h > 0 else None)
    kind = cfg.depth.provider.split(",")[0].split(":")[0]
    if h > 0 and not isinstance(p, CameraHeightScale) and kind in ("dsn", "torchscript", "folder"):
        p = CameraHeightScale(p, h)
    return p


def dataset_root(cfg: PipelineConfig, seq: str) -> Path:
    """Root for ``seq``: synthetic presets are generated on first use."""
    from dsnvo.data import synthetic

    root = cfg.data.root or os.environ.get("DSNVO_DATA", "")
    if seq in synthetic.PRESETS:
        if root and (Path(root) / "sequences" / seq).is_dir():
            # a sequence written under --data (e.g. a longer drive) wins over the cached preset
            warnings.warn(f"sequence {seq}: using {Path(root) / 'sequences' / seq} (found under the data root), not the cached preset")
            return Path(root)
        return Path(synthetic.ensure_preset(seq, cache_dir=cfg.data.cache or None))
    if not root:
        raise DataError(
            f"sequence {seq!r}: no dataset root given; pass --data ROOT (KITTI layout ROOT/sequences/{seq}/image_0) "
            f"or set $DSNVO_DATA, or run a synthetic preset instead (e.g. --seq sim00; presets: {', '.join(synthetic.PRESETS)})"
        )
    seq_dir = Path(root) / "sequences" / seq
    if not seq_dir.is_dir():
        raise DataError(
            f"no sequence at {seq_dir}: download KITTI Odometry (grey images, calibration, poses) into {root} "
            f"as sequences/{seq}/image_0, or run a synthetic preset (--seq sim00; presets: {', '.join(synthetic.PRESETS)})"
        )
    return Path(root)


def open_sequence(cfg: PipelineConfig, seq: str):
    from dsnvo.data.kitti import KittiOdometry

    root = dataset_root(cfg, seq)
    # Mono providers never read the right images (faster, and unaffected by a broken right camera).
    stereo = "stereo" in cfg.depth.provider
    return KittiOdometry(root, seq, color=cfg.data.color, stereo=stereo)


class _Progress:
    """tqdm bar with fps, tracking state and keyframe count; silent off a terminal."""

    def __init__(self, total: int, enabled: bool, desc: str):
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True, file=sys.stderr)

    def update(self, status: str, n_kf: int, n_tracked: int) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"{status} kf={n_kf} feat={n_tracked}", refresh=False)
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


# ============================================================================ run
@dataclass
class _RunState:
    """Everything needed to continue a run after a crash (pickled in state/)."""

    next_index: int
    rows_written: int
    vo: object
    n_keyframes: int
    timing: dict
    ba_job: tuple | None = None  # asynchronous BA: (problem, merge_at, map at submission, pending, next pid)


class _Writers:
    """Append-only outputs of a running sequence; each line flushed to disk."""

    def __init__(self, run_dir: Path, truncate_to: int | None):
        from dsnvo.data.trajio import TrajectoryAppender

        self.paths = {
            "kitti": run_dir / "trajectory.kitti.txt",
            "tum": run_dir / "trajectory.tum.txt",
            "csv": run_dir / "frames.csv",
        }
        for key, p in self.paths.items():
            keep = truncate_to if truncate_to is not None else 0
            _truncate_lines(p, keep + (1 if key == "csv" else 0))
        self.kitti = TrajectoryAppender(self.paths["kitti"], "kitti", append=True)
        self.tum = TrajectoryAppender(self.paths["tum"], "tum", append=True)
        new_csv = not self.paths["csv"].exists() or self.paths["csv"].stat().st_size == 0
        self.csv_f = open(self.paths["csv"], "a", newline="")
        self.csv = csv.writer(self.csv_f)
        if new_csv:
            self.csv.writerow(FRAME_FIELDS)
            self.csv_f.flush()

    def append(self, timestamp: float, T_w_c: np.ndarray, row: list) -> None:
        self.kitti.append(timestamp, T_w_c)
        self.tum.append(timestamp, T_w_c)
        self.csv.writerow(row)
        self.csv_f.flush()
        os.fsync(self.csv_f.fileno())

    def close(self):
        self.kitti.close()
        self.tum.close()
        self.csv_f.close()


def _truncate_lines(path: Path, n_lines: int) -> None:
    """Keep the first ``n_lines`` complete lines of ``path`` (drops a torn last line)."""
    if not path.exists():
        return
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    complete = lines[:-1]  # everything after the last newline is a torn write
    keep = b"".join(l + b"\n" for l in complete[:n_lines])
    if keep != data:
        with open(path, "wb") as f:
            f.write(keep)
            f.flush()
            os.fsync(f.fileno())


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
            if self.check_units:
                check_depth_units(depth, self.provider.name)
        self.seconds = time.perf_counter() - t1
        self._done, self._value = True, depth
        return depth

    @property
    def value(self):
        """The depth if it was computed, else None (never computes)."""
        return self._value if self._done else None


def _lazy_depth(provider, item, camera, cfg) -> _MemoDepth | None:
    """None for the ``none`` provider (no depth source), else a memoising callable."""
    if getattr(provider, "name", None) == "none":
        return None
    return _MemoDepth(provider, item, camera, cfg.depth.check_units)


def _ba_problem(vo, cfg: PipelineConfig, full: bool = False):
    window = 10**9 if full else cfg.backend.window
    # full BA: the active map only (retired keyframes would enter as free, barely observed poses)
    problem = vo.ba_problem(window=window, depth_priors=cfg.backend.depth_priors, retired=not full)
    if problem is None or problem.num_observations == 0:
        return None
    return problem


def _ba_info(result) -> dict:
    return {
        "initial_error": result.initial_error,
        "final_error": result.final_error,
        "rejected": int((~result.obs_inlier).sum()),
        "time_s": result.time_s,
    }


def _ba_step(vo, cfg: PipelineConfig, full: bool = False) -> dict | None:
    from dsnvo.backend.ba import full_ba, optimize

    problem = _ba_problem(vo, cfg, full)
    if problem is None:
        return None
    result = (full_ba if full else optimize)(problem, cfg.backend.ba)
    vo.apply_ba(problem, result)
    return _ba_info(result)


class _AsyncBA:
    """Keyframe BA in one worker process, merged at a fixed frame (``backend.async_merge_frames`` = K).

    A process, not a thread: GTSAM's ``optimize()`` holds the GIL (``benchmarks/ba_gil.py``).
    Deterministic schedule, independent of how fast the worker is:

    * keyframe at frame f, no BA in flight: snapshot the window (``vo.ba_problem``), submit it,
      merge it just before frame f + K is tracked (``vo.apply_ba``, waiting for the worker);
    * keyframe while a BA is in flight: remembered (``pending``); at that BA's merge frame a new
      problem is snapshotted from the merged map and submitted (merge K frames later);
    * a result whose map was replaced meanwhile (tracking lost, new map) is dropped;
    * end of the run: the job in flight is merged, a pending keyframe gets a synchronous BA.

    The job (problem, merge frame, map, pending, next point id) is kept in ``_RunState.ba_job`` so a resumed run
    resubmits it (the worker is deterministic) and continues identically.
    """

    def __init__(self, k: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from dsnvo.backend import worker

        self.k = int(k)
        self._worker = worker
        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=worker.init_worker)
        self.pool.submit(worker.ping)  # start the process (imports) while the first frames are tracked
        self.future = None

    def restore(self, state: "_RunState", cfg: PipelineConfig) -> None:
        if state.ba_job is not None and state.ba_job[0] is not None:
            self.future = self.pool.submit(self._worker.run_ba, state.ba_job[0], cfg.backend.ba)

    def submit(self, vo, cfg: PipelineConfig, state: "_RunState", index: int) -> None:
        problem = _ba_problem(vo, cfg)
        if problem is None:
            state.ba_job = None
            return
        self.future = self.pool.submit(self._worker.run_ba, problem, cfg.backend.ba)
        # the map's next point id: points created after the snapshot are moved at the merge
        state.ba_job = (problem, index + self.k, vo.map, False, getattr(vo.map, "_next_pid", None))

    def step(self, vo, cfg: PipelineConfig, state: "_RunState", index: int, is_keyframe: bool | None) -> list[dict]:
        """Before frame ``index`` is tracked (``is_keyframe`` None) merge a due job; after it, submit."""
        infos = []
        job = state.ba_job
        if is_keyframe is None:
            if job is not None and index >= job[1]:
                infos += self._merge(vo, state)
                if job[3]:  # a keyframe came while the merged BA was running
                    self.submit(vo, cfg, state, index)
            return infos
        if is_keyframe:
            if job is None:
                self.submit(vo, cfg, state, index)
            else:
                state.ba_job = job[:3] + (True,) + job[4:]
        return infos

    def _merge(self, vo, state: "_RunState") -> list[dict]:
        problem, _, map_at_submit, _, next_pid = state.ba_job
        result = self.future.result()
        self.future = None
        state.ba_job = None
        if getattr(vo, "map", None) is not map_at_submit:
            return []  # a new map was started since the snapshot: the result is for a map that is gone
        vo.apply_ba(problem, result, snapshot_next_pid=next_pid)
        return [_ba_info(result)]

    def finish(self, vo, cfg: PipelineConfig, state: "_RunState") -> list[dict]:
        infos = []
        if state.ba_job is not None:
            pending = state.ba_job[3]
            infos += self._merge(vo, state)
            if pending:
                info = _ba_step(vo, cfg)
                infos += [info] if info else []
        return infos

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def run_sequence(cfg: PipelineConfig, seq: str, *, frames: str | None = None, name: str | None = None,
                 resume: bool = False, command: str = "", record=False) -> dict:
    """Run one sequence end to end; returns the metrics dict (also in metrics.json).

    ``record``: True (or a :class:`dsnvo.viz.RecordOptions`) also writes a Rerun ``recording.rrd``."""
    from dsnvo.data.kitti import DroppedFrame
    from dsnvo.depth.providers import trained_overlap
    from dsnvo.frontend import make_frontend

    _set_threads(cfg.run.threads)
    import cv2

    cv2.setRNGSeed(int(cfg.run.seed))
    np.random.seed(cfg.run.seed % 2**32)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = open_sequence(cfg, seq)
    data_notes = [str(w.message) for w in caught]
    for msg in data_notes:
        print(f"dsnvo: warning: {msg}", file=sys.stderr)
    camera = ds.camera
    start, stop = parse_frames(frames, ds.num_frames)
    run_dir = Path(cfg.run.out) / seq / (name or run_name(cfg))
    run_dir.mkdir(parents=True, exist_ok=True)
    state_path = run_dir / "state" / "snapshot.pkl"
    metrics_path = run_dir / "metrics.json"

    provider = make_depth_provider(cfg, camera)
    colour_notes: list[str] = []
    if getattr(provider, "grey_input", True) is False and not cfg.data.color:
        # a network trained on colour: give it image_2 when the sequence has it, else say so
        if (Path(ds.seq_dir) / "image_2").is_dir():
            cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, color=True))
            ds = open_sequence(cfg, seq)
            camera = ds.camera
            colour_notes.append(f"depth network {provider.name} takes colour: reading image_2 (camera P2)")
        else:
            colour_notes.append(f"depth network {provider.name} was trained on colour images but {seq} has no "
                                "image_2: it receives the grey image copied to 3 channels")
        print(f"dsnvo: warning: {colour_notes[-1]}", file=sys.stderr)

    state: _RunState | None = None
    if resume and metrics_path.exists() and not state_path.exists():
        return json.loads(metrics_path.read_text())
    if resume and state_path.exists():
        state = load_snapshot(state_path)
        if not isinstance(state, _RunState):
            raise DataError(f"{state_path}: not a dsnvo run snapshot")
    if not resume and state_path.exists():
        state_path.unlink()
    metrics_path.unlink(missing_ok=True)

    atomic_write_text(run_dir / "config.toml", cfgmod.dump_toml(cfg))
    meta = {"dsnvo_version": __version__, "sequence": seq, "frames": [start, stop], "command": command,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "resumed": bool(state)}
    atomic_write_text(run_dir / "meta.json", json.dumps(meta, indent=2))

    if state is None:
        # the run seed reaches the front end's random choices (two-view RANSAC order) only from here
        vo = make_frontend(cfg.run.frontend, camera, cfg.frontend, seed=int(cfg.run.seed))
        state = _RunState(next_index=start, rows_written=0, vo=vo, n_keyframes=0,
                          timing={"read": 0.0, "depth": 0.0, "frontend": 0.0, "ba": 0.0, "frames": 0})
    vo = state.vo
    # the semi-direct front end asks for depth only where it consumes it (keyframes, new maps)
    lazy_ok = vo.lazy_depth
    writers = _Writers(run_dir, truncate_to=state.rows_written)
    from dsnvo import viz

    rec = viz.open_recorder(record, run_dir, camera, ds, name=f"{seq}/{run_dir.name}")
    notes: list[str] = data_notes + colour_notes + list(getattr(provider, "notes", []) or [])
    seen = trained_overlap(provider, ds.root, seq, (start, stop))
    if seen:
        notes.append(seen)
    ba_log: list[dict] = []
    progress = _Progress(stop - state.next_index, cfg.run.progress, f"{seq} {provider_label(cfg.depth.provider)}")
    if cfg.backend.async_merge_frames < 0:
        raise ConfigError(f"backend.async_merge_frames must be >= 0, got {cfg.backend.async_merge_frames}")
    async_ba = None
    if cfg.backend.enabled and cfg.backend.async_merge_frames > 0:
        async_ba = _AsyncBA(cfg.backend.async_merge_frames)
        async_ba.restore(state, cfg)
    t_wall = time.perf_counter()
    try:
        it = ds.iter_frames(state.next_index, stop)
        while True:
            t0 = time.perf_counter()
            try:
                item = next(it)
            except StopIteration:
                break
            t_read = time.perf_counter() - t0
            t_depth = t_ba = 0.0
            depth = info = None
            if async_ba is not None:  # merge a BA result due at this frame, before the frame is tracked
                t2 = time.perf_counter()
                ba_log += async_ba.step(vo, cfg, state, item.index, None)
                t_ba += time.perf_counter() - t2
            if isinstance(item, DroppedFrame):
                res = vo.process_dropped(item.index, item.timestamp)
                notes.append(f"frame {item.index} dropped: {item.reason}")
            else:
                lazy = _lazy_depth(provider, item, camera, cfg)
                res = vo.process(item, lazy if lazy is not None and lazy_ok else
                                 (None if lazy is None else lazy()))
                t_depth = 0.0 if lazy is None else lazy.seconds
                depth = lazy.value if lazy is not None else None  # for the recording: only where it was computed
                if res.is_keyframe:
                    state.n_keyframes += 1
                    if async_ba is not None:
                        t2 = time.perf_counter()
                        async_ba.step(vo, cfg, state, item.index, True)
                        t_ba += time.perf_counter() - t2
                    elif cfg.backend.enabled:
                        t2 = time.perf_counter()
                        info = _ba_step(vo, cfg)
                        t_ba = time.perf_counter() - t2
                        if info:
                            ba_log.append(info)
            t_front = float(sum(res.timings.values())) if res.timings else 0.0
            if lazy_ok and t_depth > 0:  # depth computed inside the front end's stages
                t_front = max(t_front - t_depth, 0.0)
            writers.append(res.timestamp, res.T_w_c, [res.index, f"{res.timestamp:.6f}", TrackStatus(res.status).name,
                                                      res.n_tracked, int(res.is_keyframe), f"{t_read:.5f}",
                                                      f"{t_depth:.5f}", f"{t_front:.5f}", f"{t_ba:.5f}"])
            rec.frame(item, depth, res, vo, times_s={"read": t_read, "depth": t_depth, "ba": t_ba}, ba=info)
            state.rows_written += 1
            state.next_index = res.index + 1
            tm = state.timing
            tm["read"] += t_read
            tm["depth"] += t_depth
            tm["frontend"] += t_front
            tm["ba"] += t_ba
            tm["frames"] += 1
            progress.update(TrackStatus(res.status).name, state.n_keyframes, res.n_tracked)
            if (res.is_keyframe and cfg.run.snapshot_every > 0 and state.n_keyframes % cfg.run.snapshot_every == 0):
                save_snapshot(state_path, state)
        if async_ba is not None:  # the BA still in flight is merged (and timed) before the end
            t2 = time.perf_counter()
            ba_log += async_ba.finish(vo, cfg, state)
            state.timing["ba"] += time.perf_counter() - t2
    finally:
        progress.close()
        writers.close()
        if async_ba is not None:
            async_ba.close()

    if cfg.backend.final_ba:
        info = _ba_step(vo, cfg, full=True)
        if info:
            info["final"] = True
            ba_log.append(info)
    wall = time.perf_counter() - t_wall
    metrics = _finish_run(ds, vo, run_dir, seq, state, notes, ba_log, start, stop, cfg, wall)
    if hasattr(provider, "summary"):
        metrics["depth_scale"] = provider.summary()  # camera-height adapter: estimated factors (not resumed)
    viz.after_run(ds, vo, run_dir, metrics, rec)  # report.html (+ closes recording.rrd)
    atomic_write_text(metrics_path, json.dumps(metrics, indent=2, default=float))
    state_path.unlink(missing_ok=True)
    meta["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    atomic_write_text(run_dir / "meta.json", json.dumps(meta, indent=2))
    return metrics


def read_run_trajectory(run_dir: Path) -> tuple[Trajectory, list[dict]]:
    """All-frame trajectory of a run directory with its timestamps, statuses and keyframe flags."""
    from dsnvo.data.trajio import read_kitti_poses

    with open(run_dir / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    est = read_kitti_poses(run_dir / "trajectory.kitti.txt", timestamps=np.array([float(r["timestamp"]) for r in rows]))
    est.status = np.array([int(TrackStatus[r["status"]]) for r in rows], np.int8)
    est.keyframe = np.array([r["keyframe"] == "1" for r in rows])
    return est, rows


def _finish_run(ds, vo, run_dir: Path, seq: str, state: _RunState, notes, ba_log, start, stop, cfg, wall) -> dict:
    from dsnvo.data.trajio import write_kitti_poses, write_tum

    est, rows = read_run_trajectory(run_dir)
    kf_poses = vo.keyframe_poses()
    kf_idx = sorted(kf_poses)
    ts_by_index = {int(r["index"]): float(r["timestamp"]) for r in rows}
    kf_traj = Trajectory(np.array([ts_by_index.get(i, i * 0.1) for i in kf_idx]),
                         np.stack([kf_poses[i] for i in kf_idx]) if kf_idx else np.zeros((0, 4, 4)),
                         keyframe=np.ones(len(kf_idx), bool))
    write_kitti_poses(run_dir / "keyframes.kitti.txt", kf_traj)
    write_tum(run_dir / "keyframes.tum.txt", kf_traj)
    est_ba = _reanchored_on_keyframes(est, rows, kf_poses)
    write_kitti_poses(run_dir / "trajectory_ba.kitti.txt", est_ba)
    write_tum(run_dir / "trajectory_ba.tum.txt", est_ba)
    _write_map(run_dir / "map.ply", vo.map_points())

    statuses = [r["status"] for r in rows]
    n = len(rows)
    tracked = sum(TrackStatus[s].tracked for s in statuses)
    initializing = sum(s == "INITIALIZING" for s in statuses)
    tm = state.timing
    frames_timed = max(tm["frames"], 1)
    metrics: dict = {
        "sequence": seq, "frames": n, "frame_range": [start, stop], "keyframes": len(kf_idx),
        "depth": cfg.depth.provider, "ba_enabled": cfg.backend.enabled, "seed": cfg.run.seed,
        "tracked_fraction": tracked / max(n - initializing, 1),
        "initializing_frames": int(initializing),
        "lost_frames": int(sum(s in ("LOST",) for s in statuses)),
        "dropped_frames": int(sum(s == "DROPPED" for s in statuses)),
        "new_maps": int(sum(s == "NEW_MAP" for s in statuses)),
        "relocalized": int(sum(s == "RELOCALIZED" for s in statuses)),
        "map_points": int(len(vo.map_points())),
        "timing_ms_per_frame": {k: 1000.0 * tm[k] / frames_timed for k in ("read", "depth", "frontend", "ba")},
        "fps": {
            "frontend": frames_timed / tm["frontend"] if tm["frontend"] > 0 else None,
            "total": frames_timed / max(tm["read"] + tm["depth"] + tm["frontend"] + tm["ba"], 1e-9),
        },
        "wall_s": wall,
        "ba": {"runs": len(ba_log), "mean_final_px": float(np.mean([b["final_error"] for b in ba_log])) if ba_log else None},
        "notes": notes[:50],
        "dsnvo_version": __version__,
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gt = ds.gt_trajectory()
    for w in caught:
        print(f"dsnvo: warning: {w.message}", file=sys.stderr)
        metrics["notes"].append(str(w.message))
    if gt is not None and len(gt):
        from dsnvo.eval.metrics import evaluate
        from dsnvo.eval.plots import plot_trajectories

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                ev = evaluate(gt, est, align="sim3", expected_frames=n)
                metrics["eval"] = ev
                # the same evaluation of the all-frame trajectory after BA (trajectory_ba.*)
                metrics["eval_ba"] = evaluate(gt, est_ba, align="sim3", expected_frames=n)
                metrics["ate_se3"] = _associated_ate(gt, est, "se3")
                if len(kf_traj) >= 3:
                    metrics["ate_keyframes"] = _associated_ate(gt, kf_traj, "sim3")
            except DsnvoError as e:
                metrics["eval"] = {"failed": True, "error": str(e)}
            try:
                plot_trajectories(gt, {provider_label(cfg.depth.provider): _aligned_for_plot(gt, est)},
                                  run_dir / "trajectory.png", title=f"{seq} {run_dir.name} (Sim(3) aligned)")
            except Exception as e:  # plotting never kills a finished run
                metrics["notes"].append(f"plot failed: {e}")
    return metrics


def _reanchored_on_keyframes(est: Trajectory, rows: list[dict], kf_poses: dict) -> Trajectory:
    """The all-frame trajectory after bundle adjustment: every frame keeps its online pose
    relative to its reference keyframe (the last keyframe at or before it) and follows that
    keyframe's BA-corrected pose, ``T_i' = T_kf_ba T_kf_online^-1 T_i``; frames before the first
    keyframe (and every keyframe without a BA pose) are unchanged."""
    poses = np.array(est.poses, dtype=float).copy()
    D = None
    for k, r in enumerate(rows):
        i = int(r["index"])
        if r["keyframe"] == "1" and i in kf_poses:
            D = kf_poses[i] @ np.linalg.inv(poses[k])
        if D is not None:
            poses[k] = D @ poses[k]
    return dataclasses.replace(est, poses=poses)


def _aligned_for_plot(gt: Trajectory, est: Trajectory) -> Trajectory:
    """Tracked poses of ``est`` Sim(3)-aligned onto ``gt`` (raw poses if alignment is impossible)."""
    from dsnvo.eval.metrics import align_trajectory, associate_tracked

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return align_trajectory(*associate_tracked(gt, est), "sim3")[0]
    except DsnvoError:
        return est


def _associated_ate(gt: Trajectory, est: Trajectory, align: str) -> dict:
    """ATE of the tracked poses of ``est`` matched to ``gt`` by timestamp."""
    from dsnvo.eval.metrics import associate_tracked, ate

    return ate(*associate_tracked(gt, est), align=align)


def _write_map(path: Path, points: np.ndarray) -> None:
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:  # Open3D refuses to write an empty cloud; an empty map is still a valid PLY
        atomic_write_text(path, "ply\nformat ascii 1.0\nelement vertex 0\nproperty double x\n"
                                "property double y\nproperty double z\nend_header\n")
        return
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    tmp = path.with_name(path.stem + ".tmp.ply")
    if not o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False):
        raise DataError(f"{path}: Open3D could not write the map")
    os.replace(tmp, path)


def ate_rmse(metrics: dict) -> float | None:
    """ATE RMSE (Sim(3)) of a finished run, None when it failed or has no GT."""
    ev = metrics.get("eval") or {}
    if not ev or ev.get("failed"):
        return None
    a = ev.get("ate") or {}
    return a.get("rmse")


def format_run_summary(run_dir: Path, m: dict) -> str:
    lines = [f"{m['sequence']}: {m['frames']} frames, {m['keyframes']} keyframes, "
             f"tracked {100 * m['tracked_fraction']:.1f}% (lost {m['lost_frames']}, dropped {m['dropped_frames']}, "
             f"new maps {m['new_maps']}), front end {m['fps']['frontend'] or 0:.1f} fps"]
    ev = m.get("eval") or {}
    if ev.get("ate"):
        a = ev["ate"]
        flag = "  [FAILED: tracking lost, figures cover the tracked frames only]" if ev.get("failed") else ""
        se3 = m.get("ate_se3", {}).get("rmse", float("nan"))
        lines.append(f"ATE (Sim3) rmse {a['rmse']:.4f} m, scale {a.get('scale', float('nan')):.4f}; "
                     f"ATE (SE3) rmse {se3:.4f} m{flag}")
        k = ev.get("kitti") or {}
        if k.get("t_rel") is not None:
            lines.append(f"t_rel {k['t_rel']:.3f} %  r_rel {k['r_rel']:.3f} deg/100m")
        b = (m.get("eval_ba") or {}).get("ate")
        if b:
            lines.append(f"after BA (trajectory_ba, frames re-anchored on keyframes): ATE (Sim3) rmse {b['rmse']:.4f} m, "
                         f"scale {b.get('scale', float('nan')):.4f}")
    elif ev.get("error"):
        lines.append(f"evaluation impossible: {ev['error']}")
    lines.append(f"outputs: {run_dir}")
    return "\n".join(lines)


def run_cli(args) -> str:
    cfg = config_from_args(args)
    name = args.name or run_name(cfg)
    record = False
    if getattr(args, "record", False):
        from dsnvo.viz import RecordOptions, require_rerun

        require_rerun()
        record = RecordOptions(image_every=args.record_images)
    m = run_sequence(cfg, args.seq, frames=args.frames, name=name, resume=args.resume, command=" ".join(sys.argv),
                     record=record)
    return format_run_summary(Path(cfg.run.out) / args.seq / name, m)


# ============================================================================ compare
def parse_seqs(spec: str) -> list[str]:
    """``00-10`` / ``06,07`` / ``sim00-sim02`` -> list of ids."""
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


@dataclass(frozen=True)
class Cell:
    seq: str
    depth: str
    ba: bool
    run: int

    @property
    def method(self) -> str:
        return f"{self.depth}{' + BA' if self.ba else ''}"

    def name(self) -> str:
        return f"{provider_label(self.depth)}-{'ba' if self.ba else 'noba'}-r{self.run}"


CLASSICAL = "classical"
"""Pseudo depth source of ``compare``: the OpenCV baseline VO (no depth prior, no BA)."""


def _cell_config(base: dict, cell: Cell, out: Path) -> PipelineConfig:
    extra = {"run": {"frontend": "classical"}, "depth": {"provider": "none"}} if cell.depth == CLASSICAL else {}
    d = cfgmod.merge(base, {"depth": {"provider": cell.depth}, "backend": {"enabled": cell.ba},
                            "run": {"seed": int(base.get("run", {}).get("seed", 0)) + cell.run, "out": str(out),
                                    "progress": False}})
    return cfgmod.build(PipelineConfig, cfgmod.merge(d, extra))


def run_cell(base: dict, cell: Cell, out: str, frames: str | None) -> dict:
    """One compare cell; reuses a finished run. Returns a small summary dict."""
    out_p = Path(out)
    run_dir = out_p / cell.seq / cell.name()
    mpath = run_dir / "metrics.json"
    if mpath.exists():
        m = json.loads(mpath.read_text())
        reused = True
    else:
        reused = False
        cfg = _cell_config(base, cell, out_p)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                m = run_sequence(cfg, cell.seq, frames=frames, name=cell.name(), resume=True)
        except DsnvoError as e:
            return {"cell": dataclasses.asdict(cell), "failed": True, "error": str(e), "reused": False}
        except Exception as e:  # a crashed cell is a failed cell ("-"), the sweep goes on
            import traceback

            return {"cell": dataclasses.asdict(cell), "failed": True, "reused": False,
                    "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:]}
    ev = m.get("eval") or {}
    return {"cell": dataclasses.asdict(cell), "failed": bool(ev.get("failed", not ev)), "reused": reused,
            "ate": ate_rmse(m), "scale": (ev.get("ate") or {}).get("scale"), "tracked": m.get("tracked_fraction"),
            "t_rel": (ev.get("kitti") or {}).get("t_rel"), "r_rel": (ev.get("kitti") or {}).get("r_rel"),
            "run_dir": str(run_dir)}


def _execute(cells: list[Cell], base: dict, out: str, frames, executor: str, jobs: int, address: str | None):
    if executor == "ray":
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
    if jobs <= 1:
        return [run_cell(base, c, out, frames) for c in cells]
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(run_cell, [base] * len(cells), cells, [out] * len(cells), [frames] * len(cells)))


def compare(base_cfg: PipelineConfig, seqs: list[str], depths: list[str], ba_modes: list[bool], runs: int, out: str,
            *, frames: str | None = None, executor: str = "local", jobs: int | None = None,
            address: str | None = None) -> dict:
    """Run every cell, take the median over runs, write tables and plots into ``out``."""
    from dsnvo.eval import tables
    from dsnvo.eval.plots import plot_scale_bars, plot_trajectories

    if runs < 1:
        raise ConfigError("--runs must be >= 1")
    for d in depths:
        if d != CLASSICAL:
            _validate_provider_spec(d)
    # The classical baseline has no bundle adjustment: one BA-off cell per run.
    cells = [Cell(s, d, b, r) for s in seqs for d in depths for b in (ba_modes if d != CLASSICAL else [False])
             for r in range(runs)]
    base = cfgmod.to_dict(base_cfg)
    jobs = jobs or max(1, min(len(cells), os.cpu_count() or 1))
    out_p = Path(out)
    out_p.mkdir(parents=True, exist_ok=True)
    results = _execute(cells, base, str(out_p), frames, executor, jobs, address)

    methods = list(dict.fromkeys(Cell("", d, b, 0).method for d in depths
                                 for b in (ba_modes if d != CLASSICAL else [False])))
    ate_rows: dict = {s: {} for s in seqs}
    scale_rows: dict = {s: {} for s in seqs}
    trel_rows: dict = {s: {} for s in seqs}
    best_run: dict = {}
    for s in seqs:
        for meth in methods:
            rs = [r for r in results if r["cell"]["seq"] == s and Cell(**r["cell"]).method == meth]
            ok = [r for r in rs if not r["failed"] and r["ate"] is not None]
            # A cell is failed ("-") when most of its runs failed, as in the paper's table.
            if len(ok) * 2 <= len(rs) - 1 or not ok:
                ate_rows[s][meth] = scale_rows[s][meth] = trel_rows[s][meth] = None
                continue
            ates = np.array([r["ate"] for r in ok])
            ate_rows[s][meth] = float(np.median(ates))
            scale_rows[s][meth] = float(np.median([r["scale"] for r in ok if r["scale"] is not None] or [np.nan]))
            trel = [r["t_rel"] for r in ok if r["t_rel"] is not None]
            trel_rows[s][meth] = float(np.median(trel)) if trel else None
            best_run[(s, meth)] = ok[int(np.argsort(ates)[len(ates) // 2])]["run_dir"]

    files = {}
    for kind, rows, fmt in (("ate", ate_rows, "{:.4f}"), ("scale", scale_rows, "{:.3f}"), ("t_rel", trel_rows, "{:.2f}")):
        best = None if kind == "scale" else "min"
        md = tables.to_markdown(rows, best=best, fmt=fmt)
        atomic_write_text(out_p / f"table_{kind}.md", md)
        atomic_write_text(out_p / f"table_{kind}.csv", tables.to_csv(rows, fmt=fmt))
        atomic_write_text(out_p / f"table_{kind}.tex", tables.to_latex(rows, best=best, fmt=fmt))
        files[kind] = md
    atomic_write_text(out_p / "cells.json", json.dumps(results, indent=2, default=float))
    _compare_plots(seqs, methods, best_run, base_cfg, out_p, scale_rows, plot_trajectories, plot_scale_bars)
    from dsnvo.viz import after_compare

    report = after_compare(out_p, base_cfg, seqs, methods, {"ate": ate_rows, "scale": scale_rows, "t_rel": trel_rows},
                           results, best_run)
    return {"report": report, "ate": ate_rows, "scale": scale_rows, "t_rel": trel_rows, "tables": files, "results": results,
            "reused": sum(r.get("reused", False) for r in results), "out": str(out_p)}


def _compare_plots(seqs, methods, best_run, base_cfg, out_p, scale_rows, plot_trajectories, plot_scale_bars):
    for s in seqs:
        ests = {}
        for meth in methods:
            rd = best_run.get((s, meth))
            if rd:
                ests[meth] = read_run_trajectory(Path(rd))[0]
        if not ests:
            continue
        try:
            gt = open_sequence(base_cfg, s).gt_trajectory()
        except DsnvoError:
            gt = None
        if gt is not None:
            ests = {k: _aligned_for_plot(gt, v) for k, v in ests.items()}
            plot_trajectories(gt, ests, out_p / f"trajectories_{s}.png", title=f"{s} (Sim(3) aligned)")
    # Scale drift is a property of metric runs; `none` and the classical baseline have an arbitrary scale.
    def metric(method: str) -> bool:
        return method.split(" ")[0] not in ("none", CLASSICAL)

    scales = {s: {m: v for m, v in row.items() if metric(m) and v is not None and np.isfinite(v)}
              for s, row in scale_rows.items()}
    if any(scales.values()):
        plot_scale_bars(scales, out_p / "scale_drift.png")


def _validate_provider_spec(spec: str) -> None:
    from dsnvo.depth.providers import PROVIDER_KINDS

    kind = re.split("[:,]", spec)[0]
    if kind not in PROVIDER_KINDS:
        raise ConfigError(f"unknown depth provider {spec!r} (known: {', '.join(PROVIDER_KINDS)})")


def compare_cli(args) -> str:
    cfg = config_from_args(args)
    from dsnvo.depth.providers import split_depth_specs

    depths = split_depth_specs(args.depth)
    ba_modes = {"on": [True], "off": [False], "both": [False, True]}[args.ba_mode]
    out = str(Path(cfg.run.out) / "compare")
    res = compare(cfg, parse_seqs(args.seqs), depths, ba_modes, args.runs, out, frames=args.frames,
                  executor=args.executor, jobs=args.jobs, address=args.address)
    return (f"ATE RMSE (m, Sim(3) aligned, median of {args.runs} runs)\n\n{res['tables']['ate']}\n"
            f"scale factors\n\n{res['tables']['scale']}\n"
            f"{len(res['results'])} cells ({res['reused']} reused); tables and plots in {res['out']}\n"
            f"report: {res['report']}")


# ============================================================================ demo
DEMO_SEQ = "sim05"  # turns, held out from the shipped DSN's training sequences (sim00-sim02)


def demo(out: str = "runs/demo", frames: int | None = None, progress: bool = True) -> dict:
    """Synthetic sequence (generated and cached on first use) with dsn, none and gt depth."""
    base = PipelineConfig()
    base.run.out = out
    base.run.progress = progress
    fr = f"0:{frames}" if frames else None
    res = compare(base, [DEMO_SEQ], ["dsn", "none", "gt"], [True], 1, out, frames=fr, jobs=1)
    return res


def demo_cli(args) -> str:
    t0 = time.perf_counter()
    res = demo(args.out or "runs/demo", frames=args.frames, progress=not args.quiet)
    dt = time.perf_counter() - t0
    return (f"dsnvo demo on synthetic sequence {DEMO_SEQ} ({dt:.0f} s)\n\nATE RMSE (m, Sim(3) aligned)\n\n"
            f"{res['tables']['ate']}\nscale factors\n\n{res['tables']['scale']}\n"
            f"plots: {res['out']}/trajectories_{DEMO_SEQ}.png, {res['out']}/scale_drift.png; runs under {res['out']}/{DEMO_SEQ}/\n"
            f"report: {res['report']}")


def config_show_cli(args) -> str:
    cfg = load_config(getattr(args, "config", None), getattr(args, "set", None))
    return cfgmod.describe(cfg)
