"""Seeing a run: a Rerun recording (``record``) and a self-contained HTML report (``report``).

Renderers of trajectories, metrics and run folders only; they import nothing of the pipeline.
The pipeline opens a recorder (:func:`open_recorder`) before the frame loop, calls
``recorder.frame(...)`` once per frame, and its hooks (:mod:`dsnvo.pipeline.hooks`) finish the
recording and write the reports.
"""

from __future__ import annotations

from .record import NullRecorder, Recorder, RecordOptions, open_recorder, require_rerun, view  # noqa: F401
from .report import write_compare_report, write_run_report  # noqa: F401
