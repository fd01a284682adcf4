"""The worker side of :class:`ettcli.montecarlo.executor.DaskExecutor` (imported only with Dask installed).

:class:`JobPlugin` installs a job (with its built integrator) on every worker once, and on
workers that join or restart later; :func:`run_chunk` runs one chunk with the installed job
and this worker thread's working state, built on the thread's first chunk and kept. A module
of its own so that both pickle by reference (a worker imports it), not by value.
"""

from __future__ import annotations

import threading
from typing import Any

from distributed import WorkerPlugin

__all__ = ["JobPlugin", "dask_setup", "run_chunk"]

_JOBS: dict[str, Any] = {}
_STATES: dict[tuple[str, int], Any] = {}
_LOCK = threading.Lock()


def dask_setup(worker) -> None:
    """Run in each worker process of ett's own LocalCluster as it starts (Dask's ``preload``):
    Ctrl-C is the parent's to handle. A terminal sends SIGINT to every process of its group, and
    each worker printed its asyncio runner's tracebacks (~100 lines for two workers; a review)
    while the parent stopped the Monte Carlo and closed the cluster anyway. (A Ctrl-C in the
    first second of a worker's start, before this runs, still reaches it.)"""
    import signal

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class JobPlugin(WorkerPlugin):
    """Installs one job under ``name`` on every worker; its teardown forgets the job and states."""

    def __init__(self, name: str, job):
        self.name = name
        self.job = job

    def setup(self, worker):
        """Keep the job (unpickled once per worker, when the plugin arrives)."""
        _JOBS[self.name] = self.job

    def teardown(self, worker):
        """Drop the job and every thread's state built from it."""
        _JOBS.pop(self.name, None)
        with _LOCK:
            for k in [k for k in _STATES if k[0] == self.name]:
                del _STATES[k]


def run_chunk(name: str, item):
    """One chunk on a worker: the installed job ``name``, this thread's state, the result."""
    job = _JOBS.get(name)
    if job is None:  # pragma: no cover - the scheduler installs plugins before a worker runs tasks
        raise RuntimeError(f"ett job {name} is not installed on this worker")
    key = (name, threading.get_ident())
    state = _STATES.get(key)
    if state is None:
        with _LOCK:
            # the worker's first thread uses the job's own objects (this worker's unpickled copy,
            # shared with no other thread); later threads get their own copies (job.setup(False))
            first = not any(k[0] == name for k in _STATES)
            _STATES[key] = None
        state = job.setup(first)
        with _LOCK:
            _STATES[key] = state
    return job.run(state, item)
