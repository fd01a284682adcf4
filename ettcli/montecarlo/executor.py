"""The executor layer: every embarrassingly parallel job of ett runs through it.

A *job* is an object with

* ``key``: a string naming what the job builds (its integrator, like the disk cache's key);
* ``setup(first)``: the per-thread working state (e.g. a copy of the built integrator);
  ``first`` is true for one thread of the client, which may use the job's own objects;
* ``run(state, item)``: the result of one work item (a chunk of samples);
* optionally ``split(item, parts)`` and ``join(results)``: cut one item into smaller pieces
  whose joined results are identical, bit for bit, to the item's (local threads use this to
  keep every core busy when there are fewer chunks than threads).

:meth:`Executor.map` returns the results in item order, whatever ran where and in which
order, so a reduction over them in that order is deterministic; :meth:`Executor.imap` yields
them in item order from a lazily read iterable of items, a bounded window of them in flight,
for a consumer that writes each result before it takes the next (a generator whose number
of items is not known in advance). Two executors:

* :class:`LocalExecutor` (the default): threads of this process (heyoka releases the GIL),
  each with its own working state, pulling pieces from a shared queue.
* :class:`DaskExecutor`: a ``distributed`` cluster: an existing scheduler (the CLI's scheduler
  ADDRESS``) or a :class:`distributed.LocalCluster` of N worker processes bound to 127.0.0.1
  (the CLI's workers option or ``settings.executor.workers``). The job (with its built integrator) is
  installed on every worker once, by a worker plugin (also on workers that join or restart
  later), not sent with each chunk. A worker that dies has its chunks recomputed elsewhere
  (the scheduler's reassignment, up to ``distributed.scheduler.allowed-failures`` deaths per
  chunk); Ctrl-C cancels the futures.

Chunking and seeding (:func:`chunk_bounds`, :func:`chunk_seed`) are by sample index only:
chunk ``k`` holds samples ``[k*size, min((k+1)*size, n))`` and draws them from the ``k``-th
child of ``SeedSequence(seed)``, so the same seed gives the same numbers on any executor.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import os
import threading
import uuid
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from ..workers import Workers
from ..errors import InputError, NumericalError
from ..progress import bar

__all__ = ["DaskExecutor", "LocalExecutor", "chunk_bounds", "chunk_seed", "make_executor", "EXTRA_HINT"]

log = logging.getLogger("ett")

#: How to install the optional dependency (named in the missing-extra error).
EXTRA_HINT = "pip install 'ettcli[dask]'"

#: How long to wait for an existing scheduler to answer before giving up (seconds).
CONNECT_TIMEOUT = 10.0


# --------------------------------------------------------------------------- chunks and seeds
def chunk_bounds(n: int, size: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: ``n`` samples cut into chunks of ``size`` by sample index."""
    if size < 1:
        raise ValueError(f"chunk size must be positive, got {size}")
    return [(s, min(s + size, n)) for s in range(0, n, size)]


def chunk_seed(seed: int, k: int) -> np.random.SeedSequence:
    """The seed of chunk ``k``: the ``k``-th child of ``SeedSequence(seed)`` (as ``.spawn``
    would give it), built directly so that it costs the same for any ``k``."""
    return np.random.SeedSequence(seed, spawn_key=(k,))


# --------------------------------------------------------------------------- local threads
#: Samples per piece of a local thread's work (a few batches): how soon a stop is seen.
PIECE = 64


class LocalExecutor:
    """Threads of this process; ``threads=None``: one per core."""

    def __init__(self, threads: int | None = None):
        self.threads = max(1, int(threads or os.cpu_count() or 1))

    @property
    def description(self) -> str:
        return f"{self.threads} local thread(s)"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        """Nothing to release."""

    def map(self, job, items: Sequence, progress=None, label: str = "working") -> list:
        """``[job.run(state, item) for item in items]``, on threads, in item order."""
        n = len(items)
        if n == 0:
            return []
        threads = self.threads
        # pieces: (item index, piece index); an item is split only when there are too few to share
        # and into pieces of about PIECE samples, so that a stop (an error, Ctrl-C) is seen
        # within a few batches: a thread must not be left inside heyoka when the process exits
        parts = 1
        if hasattr(job, "split") and n < 4 * threads:
            parts = math.ceil(4 * threads / n)
        pieces: list[tuple[int, int, Any]] = []
        for i, item in enumerate(items):
            k = max(parts, math.ceil(len(item) / PIECE)) if hasattr(job, "split") and hasattr(item, "__len__") else 1
            sub = job.split(item, k) if k > 1 else [item]
            pieces.extend((i, j, p) for j, p in enumerate(sub))
        n_parts = [0] * n
        for i, _, _ in pieces:
            n_parts[i] += 1
        results: list[list] = [[None] * k for k in n_parts]
        left = list(n_parts)
        threads = max(1, min(threads, len(pieces)))
        lock = threading.Lock()
        nxt = [0]
        errors: list[BaseException] = []
        stop = threading.Event()

        with bar(progress, label, n) as advance:
            def work(first: bool):
                try:
                    if stop.is_set():  # started after a Ctrl-C: do not enter heyoka
                        return
                    state = job.setup(first)
                    while not stop.is_set():
                        with lock:
                            if nxt[0] >= len(pieces):
                                return
                            i, j, piece = pieces[nxt[0]]
                            nxt[0] += 1
                        r = job.run(state, piece)
                        with lock:
                            results[i][j] = r
                            left[i] -= 1
                            if left[i] == 0:
                                advance(1)
                except BaseException as exc:  # surfaced in the calling thread
                    errors.append(exc)
                    stop.set()

            if threads == 1:
                work(True)
            else:
                pool = Workers(lambda k: work(k == 0), range(threads), stop)
                try:
                    pool.start()
                    pool.wait()
                finally:
                    if pool.interrupted_again:
                        log.warning("interrupted again while the Monte Carlo's threads finished their pieces; "
                                    "they have now")
        if errors:
            raise errors[0]
        return [r[0] if len(r) == 1 else job.join(r) for r in results]

    def imap(self, job, items: Iterable, window: int | None = None) -> Iterator:
        """``job.run(state, item)`` for each item of ``items`` (any iterable, read lazily), yielded
        in item order as they are done: for a consumer that writes each result before it
        needs the next (memory holds about ``window`` results; default four per thread). One
        thread runs the items one by one on one working state; more threads run windows of
        ``window`` items with :meth:`map`."""
        threads = self.threads
        it = iter(items)
        if threads == 1:
            state = None
            for item in it:
                if state is None:
                    state = job.setup(True)
                yield job.run(state, item)
            return
        size = max(1, int(window or 4 * threads))
        while True:
            batch = list(itertools.islice(it, size))
            if not batch:
                return
            yield from self.map(job, batch)


# --------------------------------------------------------------------------- Dask
def _import_distributed(where: str):
    """``distributed``, or the one-line error naming the extra that provides it."""
    try:
        import distributed
    except ImportError as exc:
        raise InputError(where, f"running on Dask needs the optional extra 'dask' (dask[distributed]), which is "
                                f"not installed ({exc}); install it with {EXTRA_HINT}, or drop "
                                f"{'`' + where + '`' if where.isidentifier() else where} to run on "
                                "local threads") from None
    return distributed


def _check_address(address: str, where: str) -> None:
    """A scheduler address Dask can parse, with a host and a port for tcp and tls."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    try:
        scheme, loc = parse_address(address)
        if scheme in ("tcp", "tls"):
            host, port = parse_host_port(loc)
            if not host or not 0 < int(port) < 65536:
                raise ValueError("a host and a port 1..65535 are needed")
    except (ValueError, TypeError) as exc:
        raise InputError(where, f"{address!r} is not a Dask scheduler address ({' '.join(str(exc).split())}); give "
                                "one like tcp://HOST:8786") from None


class DaskExecutor:
    """Chunks as futures on a ``distributed`` cluster: an existing scheduler at ``scheduler``,
    or a LocalCluster of ``workers`` processes (``threads`` each, default 1) on 127.0.0.1."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None, threads: int | None = None,
                 where: str = "workers"):
        distributed = _import_distributed(where)
        self.cluster = None
        self.where = where
        if scheduler is not None:
            _check_address(scheduler, where)  # at once: a malformed address waited 20 s, then a traceback
            try:
                self.client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(where, f"could not connect to a Dask scheduler at {scheduler!r} within "
                                        f"{CONNECT_TIMEOUT:g} s ({' '.join(str(exc).split()) or type(exc).__name__}); "
                                        "start one (dask scheduler) and give its address, e.g. "
                                        "tcp://HOST:8786") from None
            self.label = f"the Dask scheduler at {scheduler}"
        else:
            # loopback only: the scheduler, the workers, their nannies; no dashboard, and the scheduler's
            # small HTTP server (health, metrics) on a free loopback port, not on 8787 of every interface
            # worker-saturation inf: every chunk goes to a worker at once, so a worker starts its
            # next chunk without waiting for the scheduler (bench/montecarlo_dask.py: smaller gaps)
            import dask

            # preload: the worker processes ignore Ctrl-C (dask_worker.dask_setup), which this process handles
            with dask.config.set({"distributed.scheduler.worker-saturation": float("inf")}):
                self.cluster = distributed.LocalCluster(preload=["ettcli.montecarlo.dask_worker"],n_workers=int(workers),
                                                        threads_per_worker=int(threads or 1), processes=True,
                                                        host="127.0.0.1", dashboard_address=None,
                                                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0",
                                                                          "dashboard": False},
                                                        silence_logs=logging.CRITICAL)
            self.client = distributed.Client(self.cluster, set_as_default=False)
            self.label = f"a local Dask cluster of {workers} process(es)"
            # the in-process scheduler hooks a diagnosis into Python's gc callbacks, and a Ctrl-C
            # that lands while one runs becomes a KeyboardInterrupt that Python swallows
            # ("Exception ignored in ... _gc_callback"): the run then went on to exit 0 (seen
            # once in CI's test of a Ctrl-C with worker processes). ett does not use the diagnosis.
            from distributed.gc import disable_gc_diagnosis

            disable_gc_diagnosis(force=True)

    @property
    def description(self) -> str:
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"{self.label} ({n} worker(s))"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is not None and issubclass(exc[0], KeyboardInterrupt):
            # the cluster is torn down mid-flight: its scheduler and comms log what was cut short
            # (tracebacks at CRITICAL), which is no news to a user who pressed Ctrl-C
            for name in ("distributed", "tornado", "asyncio"):
                logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        self.close()

    def close(self) -> None:
        """Close the client (and the LocalCluster this executor started)."""
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    @contextlib.contextmanager
    def _installed(self, job):
        """``job`` installed on every worker (a worker plugin) for the duration; yields its name."""
        name = f"ett-{job.key[:16]}-{uuid.uuid4().hex[:12]}"
        from .dask_worker import JobPlugin

        self.client.register_plugin(JobPlugin(name, job), name=name)
        try:
            yield name
        finally:
            try:
                self.client.unregister_worker_plugin(name)
            except Exception as exc:  # pragma: no cover - the cluster went away: nothing left to clean
                log.debug("could not unregister %s: %s", name, exc)

    @staticmethod
    def _result(fut, i: int, n: int | str):
        from distributed.scheduler import KilledWorker

        try:
            return fut.result()
        except KilledWorker as exc:
            raise NumericalError(f"chunk {i} of {n} killed the Dask workers that ran it ({exc}); a worker process "
                                 "died each time (out of memory?): give the workers more memory or lower "
                                 "settings.validate.chunk_size") from None

    def map(self, job, items: Sequence, progress=None, label: str = "working") -> list:
        """``[job.run(state, item) for item in items]`` on the cluster, in item order."""
        from distributed import as_completed

        from .dask_worker import run_chunk

        n = len(items)
        if n == 0:
            return []
        futures = []
        with self._installed(job) as name:
            try:
                futures = [self.client.submit(run_chunk, name, item, key=f"{name}-chunk-{i}", pure=False)
                           for i, item in enumerate(items)]
                index = {f.key: i for i, f in enumerate(futures)}
                results: list = [None] * n
                with bar(progress, label, n) as advance:
                    for fut in as_completed(futures, loop=self.client.loop):
                        results[index[fut.key]] = self._result(fut, index[fut.key], n)
                        advance(1)
                return results
            except BaseException:  # Ctrl-C or an error: stop the rest, keep nothing
                if futures:
                    self.client.cancel(futures, force=True)
                raise

    def imap(self, job, items: Iterable, window: int | None = None) -> Iterator:
        """``job.run(state, item)`` for each item of ``items`` (any iterable, read lazily), yielded
        in item order: the job is installed once, and ``window`` items (default: two per worker
        thread, plus two) are in flight at any time, a new one submitted as each result is
        taken, so the workers do not wait at the consumer's pace unless it falls ``window``
        results behind. Closing the generator early cancels what is still in flight."""
        from .dask_worker import run_chunk

        if window is None:
            window = 2 * sum(w.get("nthreads", 1) for w in self.client.scheduler_info().get("workers", {}).values()) + 2
        it = enumerate(items)
        pending: list = []
        with self._installed(job) as name:
            try:
                while True:
                    while len(pending) < max(1, int(window)):
                        nxt = next(it, None)
                        if nxt is None:
                            break
                        i, item = nxt
                        pending.append((i, self.client.submit(run_chunk, name, item, key=f"{name}-chunk-{i}",
                                                              pure=False)))
                    if not pending:
                        return
                    i, fut = pending.pop(0)
                    yield self._result(fut, i, "a stream")
            finally:  # done, an error, Ctrl-C, or the consumer stopped early: drop what is in flight
                if pending:
                    self.client.cancel([f for _, f in pending], force=True)


def make_executor(scheduler: str | None = None, workers: int | None = None, threads: int | None = None,
                  where: str = "workers"):
    """The executor the options ask for: Dask at ``scheduler`` or on ``workers`` processes, else
    local threads. ``where`` names the option that gave ``workers``, for errors."""
    if scheduler is not None and workers is not None:
        named = f"`{where}`" if where.isidentifier() else where
        raise InputError("scheduler", f"got `scheduler` {scheduler!r} and {named} {workers}: give one; "
                                      "`scheduler` uses an existing cluster, `workers` starts a local one")
    if scheduler is not None:
        return DaskExecutor(scheduler=scheduler, threads=threads, where="scheduler")
    if workers is not None:
        cores = os.cpu_count() or 1
        if workers > cores:  # each is a Python process with its own copy of the job: a case could start 100,000
            raise InputError(where, f"got {workers}, more processes than this machine's {cores} core(s); a "
                                    f"local cluster gains nothing past one per core: give at most {cores}, or use "
                                    "`scheduler` for a bigger cluster")
        return DaskExecutor(workers=workers, threads=threads, where=where)
    return LocalExecutor(threads)
