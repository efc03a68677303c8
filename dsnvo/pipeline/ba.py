"""Keyframe bundle adjustment glue: the front end's BA problem to GTSAM and back, inline or in a worker."""

from __future__ import annotations

from dataclasses import dataclass

from .config import BackendOptions


def ba_problem(vo, backend: BackendOptions, full: bool = False):
    """The front end's BA problem (local window, or every active keyframe when ``full``); None when empty."""
    window = 10**9 if full else backend.window
    # full BA: the active map only (retired keyframes would enter as free, barely observed poses)
    problem = vo.ba_problem(window=window, depth_priors=backend.depth_priors, retired=not full)
    if problem is None or problem.num_observations == 0:
        return None
    return problem


def ba_info(result) -> dict:
    """One BA's entry of the run's BA log: errors before/after (px), rejected observations, time (s)."""
    return {
        "initial_error": result.initial_error,
        "final_error": result.final_error,
        "rejected": int((~result.obs_inlier).sum()),
        "time_s": result.time_s,
    }


def ba_step(vo, backend: BackendOptions, full: bool = False) -> dict | None:
    """Synchronous BA (local, or full when ``full``) applied to ``vo``; its :func:`ba_info`, None when nothing to do."""
    from dsnvo.backend.ba import full_ba, optimize

    problem = ba_problem(vo, backend, full)
    if problem is None:
        return None
    result = (full_ba if full else optimize)(problem, backend.ba)
    vo.apply_ba(problem, result)
    return ba_info(result)


@dataclass
class BAJob:
    """The asynchronous BA in flight (kept in the resume snapshot).

    Parameters
    ----------
    problem : object
        The submitted BA problem (the worker is deterministic: a resumed run resubmits it).
    merge_at : int
        Frame index before whose tracking the result is merged.
    map_at_submit : object
        The front end's map when the problem was snapshotted (a result for a replaced map is dropped).
    pending : bool
        A keyframe was made while this BA was running: it gets its BA at the merge.
    next_pid : int or None
        The map's next point id at the snapshot (points created after it are moved at the merge).
    """

    problem: object
    merge_at: int
    map_at_submit: object
    pending: bool = False
    next_pid: int | None = None


class InlineBA:
    """Keyframe BA in the run's own thread, at every keyframe: the scheduler interface of :class:`AsyncBA`."""

    def restore(self, state, backend: BackendOptions) -> None:
        """Nothing is in flight between frames."""

    def step(self, vo, backend: BackendOptions, state, index: int, is_keyframe: bool | None) -> list[dict]:
        """After a keyframe (``is_keyframe`` True) the window BA, applied at once; its log entry."""
        if not is_keyframe:
            return []
        info = ba_step(vo, backend)
        return [info] if info else []

    def finish(self, vo, backend: BackendOptions, state) -> list[dict]:
        """Nothing is left at the end."""
        return []

    def close(self) -> None:
        """No worker to stop."""


def ba_scheduler(backend: BackendOptions):
    """The run's keyframe BA: :class:`AsyncBA` with ``backend.async_merge_frames`` > 0, else
    :class:`InlineBA`; None with BA off."""
    from dsnvo.core.errors import ConfigError

    if backend.async_merge_frames < 0:
        raise ConfigError(f"backend.async_merge_frames must be >= 0, got {backend.async_merge_frames}")
    if not backend.enabled:
        return None
    return AsyncBA(backend.async_merge_frames) if backend.async_merge_frames > 0 else InlineBA()


class AsyncBA:
    """Keyframe BA in one worker process, merged at a fixed frame (``backend.async_merge_frames`` = K).

    A process, not a thread: GTSAM's ``optimize()`` holds the GIL (``benchmarks/ba_gil.py``).
    Deterministic schedule, independent of how fast the worker is:

    * keyframe at frame f, no BA in flight: snapshot the window (``vo.ba_problem``), submit it,
      merge it just before frame f + K is tracked (``vo.apply_ba``, waiting for the worker);
    * keyframe while a BA is in flight: remembered (``pending``); at that BA's merge frame a new
      problem is snapshotted from the merged map and submitted (merge K frames later);
    * a result whose map was replaced meanwhile (tracking lost, new map) is dropped;
    * end of the run: the job in flight is merged, a pending keyframe gets a synchronous BA.

    The job (:class:`BAJob`) is kept in the run state's ``ba_job`` so a resumed run resubmits
    it and continues identically.

    Parameters
    ----------
    k : int
        Frames between a keyframe and the merge of its BA (> 0).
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

    def restore(self, state, backend: BackendOptions) -> None:
        """Resubmit the job of a resumed run's state."""
        if state.ba_job is not None and state.ba_job.problem is not None:
            self.future = self.pool.submit(self._worker.run_ba, state.ba_job.problem, backend.ba)

    def submit(self, vo, backend: BackendOptions, state, index: int) -> None:
        """Snapshot the window BA problem of ``vo`` after frame ``index`` and submit it."""
        problem = ba_problem(vo, backend)
        if problem is None:
            state.ba_job = None
            return
        self.future = self.pool.submit(self._worker.run_ba, problem, backend.ba)
        # the map's next point id: points created after the snapshot are moved at the merge
        state.ba_job = BAJob(problem, index + self.k, vo.map, False, getattr(vo.map, "_next_pid", None))

    def step(self, vo, backend: BackendOptions, state, index: int, is_keyframe: bool | None) -> list[dict]:
        """Before frame ``index`` is tracked (``is_keyframe`` None) merge a due job; after it, submit."""
        infos = []
        job = state.ba_job
        if is_keyframe is None:
            if job is not None and index >= job.merge_at:
                infos += self._merge(vo, state)
                if job.pending:  # a keyframe came while the merged BA was running
                    self.submit(vo, backend, state, index)
            return infos
        if is_keyframe:
            if job is None:
                self.submit(vo, backend, state, index)
            else:
                job.pending = True
        return infos

    def _merge(self, vo, state) -> list[dict]:
        job = state.ba_job
        result = self.future.result()
        self.future = None
        state.ba_job = None
        if getattr(vo, "map", None) is not job.map_at_submit:
            return []  # a new map was started since the snapshot: the result is for a map that is gone
        vo.apply_ba(job.problem, result, snapshot_next_pid=job.next_pid)
        return [ba_info(result)]

    def finish(self, vo, backend: BackendOptions, state) -> list[dict]:
        """End of the run: merge the job in flight, then a synchronous BA for a pending keyframe."""
        infos = []
        if state.ba_job is not None:
            pending = state.ba_job.pending
            infos += self._merge(vo, state)
            if pending:
                info = ba_step(vo, backend)
                infos += [info] if info else []
        return infos

    def close(self) -> None:
        """Stop the worker process."""
        self.pool.shutdown(wait=True, cancel_futures=True)
