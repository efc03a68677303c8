"""Bundle adjustment in a worker process (asynchronous BA, ``backend.async_merge_frames``).

GTSAM's Python ``optimize()`` keeps the GIL for the whole C++ solve
(``benchmarks/ba_gil.py``: a thread running it stalls the main thread), so the
pipeline runs the BA in one spawned process. Only this small module and
:mod:`dsnvo.backend.ba` are imported there (no torch).
"""

from __future__ import annotations

import os


def init_worker() -> None:
    """Process initialiser: one BLAS / OpenMP thread, the BA imported and its compiled kernels loaded once."""
    os.environ["OMP_NUM_THREADS"] = "1"
    from dsnvo.backend.ba.solve import warm_up

    warm_up()


def ping() -> bool:
    """Do nothing in the worker and return True: submitted once so the process starts (and imports) early."""
    return True


def run_ba(problem, options):
    """``dsnvo.backend.ba.optimize(problem, options)`` in the worker."""
    from dsnvo.backend.ba import optimize

    return optimize(problem, options)
