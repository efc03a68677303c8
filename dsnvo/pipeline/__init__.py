"""The package that wires data, depth, front end, back end and evaluation.

:func:`run_sequence` streams the frames of one sequence through
depth provider -> :class:`~dsnvo.frontend.vo.SemiDirectVO` -> GTSAM local BA,
appending the trajectory to disk as it is computed, and evaluates the result
against ground truth when the sequence has poses. :func:`compare` runs a grid of
(sequence, depth, BA, run) cells on a local process pool or on Ray and writes
the paper-style table. :func:`demo` is the embedded, download-free showcase.

Modules: :mod:`.config` (configuration tree, presets), :mod:`.sources` (sequence,
depth provider, run names), :mod:`.run` (the frame loop), :mod:`.ba` (inline and
asynchronous BA), :mod:`.rundir` (run-directory I/O), :mod:`.finish` (end of a run:
metrics, evaluation, summary), :mod:`.results` (typed results, serialised to the
JSON below), :mod:`.compare`, :mod:`.demo`. Argument parsing lives in :mod:`dsnvo.cli`.

Run directory layout (``OUT/<seq>/<run-name>/``)::

    config.toml            fully resolved configuration (re-run with --config)
    meta.json              dsnvo version, command, sequence, start/end time
    frames.csv             per frame: status, tracked features, keyframe, stage times
    trajectory.kitti.txt   all frames, KITTI 3x4 (appended while running)
    trajectory.tum.txt     all frames, TUM
    keyframes.kitti.txt    keyframes after BA, KITTI      (written at the end)
    keyframes.tum.txt      keyframes after BA, TUM
    trajectory_ba.*.txt    all frames re-anchored on the keyframes after BA
    metrics.json           ATE/RPE/t_rel/r_rel/scale, tracking and timing figures (RunMetrics)
    trajectory.png         top-down plot against ground truth
    map.ply                converged map points (Open3D)
    report.html            self-contained interactive report (dsnvo.viz.report)
    recording.rrd          Rerun recording, with --record (dsnvo.viz.record)
    state/snapshot.pkl     resume point (front-end state), removed when the run ends
"""

from __future__ import annotations

from .compare import CLASSICAL, compare, parse_seqs, run_cell
from .config import (BackendOptions, DataOptions, DepthOptions, PipelineOptions, RunOptions, build_config,
                     load_config, preset_layer, presets)
from .demo import DEMO_SEQ, demo
from .finish import format_run_summary
from .results import Cell, CellResult, CompareResult, EvalReport, MethodSummary, RunMetrics
from dsnvo.data.rundir import FRAME_FIELDS, read_run_trajectory, write_map
from .run import run_sequence
from .sources import dataset_root, make_depth_provider, open_sequence, parse_frames, provider_label, run_name

__all__ = [
    "BackendOptions", "CLASSICAL", "Cell", "CellResult", "CompareResult", "DEMO_SEQ", "DataOptions", "DepthOptions",
    "EvalReport", "FRAME_FIELDS", "MethodSummary", "PipelineOptions", "RunOptions", "RunMetrics",
    "build_config", "compare", "dataset_root", "demo", "format_run_summary", "load_config", "make_depth_provider",
    "open_sequence", "parse_frames", "parse_seqs", "preset_layer", "presets", "provider_label", "read_run_trajectory", "run_cell", "run_name",
    "run_sequence", "write_map",
]
