"""Monte Carlo of the full nonlinear system: each sample integrated to its own event.

heyoka's batch integrators advance ``batch`` samples in SIMD lanes. A terminal event in one
lane stops ``propagate_until`` for the whole batch after that step, and calling it again
would carry the lanes that already stopped past their event. So every lane gets its own
final time: when a lane's event fires, its final time is frozen at the event time and the
batch is resumed until every lane has either fired or reached ``t_max`` (a *missed* event,
counted and reported, never silently dropped). Chunks of batches run on an executor of
:mod:`ettcli.montecarlo.executor`: local threads by default (heyoka releases the GIL while it
integrates; each thread has its own copy of the integrator), or Dask workers.
"""

from __future__ import annotations

import copy
import logging
import math

import numpy as np

from ..engine.cache import IntegratorCache
from ..engine.integrators import DIRECTIONS, _options_key, integrator_kwargs
from ..errors import NumericalError
from ..model.system import System, expression_digest
from .executor import chunk_bounds

__all__ = ["simulate", "batch_integrator"]

log = logging.getLogger("ett")


def _event_digest(event) -> str | None:
    expression = getattr(event, "expression", None)
    return None if expression is None else expression_digest([expression])


def _batch_key(system: System, event, batch: int, stops) -> str:
    extra = ("stops", expression_digest(list(stops))) if stops else ()
    return system.structure_key("mc-batch", batch, _event_digest(event),
                                getattr(event, "direction", None), _options_key(system), *extra)


def batch_integrator(system: System, event, batch: int, cache: IntegratorCache, stops=()):
    """A batch integrator of ``system`` with ``event`` (or None) as a terminal event, then the
    expressions ``stops`` (terminal events in either direction: a lane stops where one crosses
    zero)."""
    import heyoka as hy

    def build():
        events = []
        if event is not None:
            direction = getattr(hy.event_direction, DIRECTIONS[event.direction])
            events = [hy.t_event_batch(event.expression, direction=direction)]
        events += [hy.t_event_batch(g) for g in stops]
        return hy.taylor_adaptive_batch(system.ode, np.zeros((system.n_states, batch)), t_events=events,
                                        **integrator_kwargs(system))

    return cache.get(_batch_key(system, event, batch, stops), build)[0]


class _Plan:
    """Where each expansion variable goes: a state index or a parameter index."""

    def __init__(self, system: System, variables: list[str], outputs: list[str]):
        self.state_idx = [(j, system.state_names.index(v)) for j, v in enumerate(variables) if v in system.state_names]
        self.par_idx = [(j, system.par_names.index(v)) for j, v in enumerate(variables) if v not in system.state_names]
        self.out_idx = [-1 if o == "t" else system.state_names.index(o) for o in outputs]


def _run_batch(ta, job: "_McJob", dev: np.ndarray):
    """Integrate one batch of deviations ``dev`` (B, m). Returns (outputs (B, n_out), hit (B,),
    diverged (B,)): ``diverged`` marks the lanes whose state stopped being finite (heyoka's
    ``err_nf_state``: the solution blows up), which missed the event for that reason."""
    import heyoka as hy

    plan, t_end, is_event = job.plan, job.t_end, job.is_event
    B = ta.batch_size
    n_par = ta.pars.shape[0]
    st = np.repeat(job.x0[:, None], B, axis=1)
    for j, i in plan.state_idx:
        st[i] += dev[:, j]
    pars = np.zeros((n_par, B))
    base = job.pars[:n_par]
    pars[: len(base)] = base[:, None]
    for j, i in plan.par_idx:
        if i < n_par:
            pars[i] += dev[:, j]
    ta.state[:] = st
    ta.pars[:] = pars
    ta.set_time(np.full(B, job.t0))
    if ta.with_events:
        ta.reset_cooldowns()
    t_final = np.full(B, t_end)
    done = np.zeros(B, dtype=bool)
    hit = np.zeros(B, dtype=bool)
    diverged = np.zeros(B, dtype=bool)
    out_state = np.full((job.n_states, B), np.nan)
    out_time = np.full(B, np.nan)
    for _ in range(100000):
        ta.propagate_until(t_final)
        res = ta.propagate_res
        times = ta.time
        for b in range(B):
            if done[b]:
                continue
            oc = res[b][0]
            if is_event and int(oc) == -1:  # the terminal event fired in this lane
                done[b], hit[b] = True, True
            elif -job.n_events <= int(oc) <= -1:  # a stop event: the lane stopped short of the event
                done[b] = True
            elif oc == hy.taylor_outcome.time_limit and times[b] == t_end:
                done[b] = True
                hit[b] = not is_event
            elif oc == hy.taylor_outcome.err_nf_state:
                done[b], diverged[b] = True, True
            else:
                continue
            out_state[:, b] = ta.state[: job.n_states, b]
            out_time[b] = times[b]
            t_final[b] = times[b]  # freeze the lane where it stopped
        if done.all():
            break
    else:  # pragma: no cover - a guard against a stuck batch
        raise NumericalError("a Monte Carlo batch did not finish after 100000 resumptions")
    outs = np.stack([out_time if i < 0 else out_state[i] for i in plan.out_idx], axis=1)
    outs[~hit] = np.nan
    return outs, hit, diverged


class _McJob:
    """The Monte Carlo as a job of :mod:`ettcli.montecarlo.executor`: everything a worker needs to
    integrate chunks of deviations (picklable: the built batch integrator, the nominal point,
    where each variable goes), and nothing of the case or the network objects.

    An item is an array of deviations whose first row is at a sample index that is a multiple
    of the batch size, so every batch holds the same samples on any executor."""

    def __init__(self, ta, system: System, problem, plan: _Plan, t_end: float, is_event: bool, key: str,
                 n_stops: int = 0):
        self.ta = ta
        self.n_events = int(is_event) + n_stops  # heyoka's outcome of terminal event i is -1 - i
        self.batch = ta.batch_size
        self.x0 = np.array(problem.x0, dtype=float)
        self.pars = np.array(problem.pars, dtype=float)
        self.t0 = float(problem.t0)
        self.n_states = system.n_states
        self.plan = plan
        self.t_end = t_end
        self.is_event = is_event
        self.n_out = len(plan.out_idx)
        self.key = key

    def setup(self, first: bool):
        """This thread's integrator: the job's own for the first local thread, else a copy."""
        return self.ta if first else copy.deepcopy(self.ta)

    def run(self, ta, dev: np.ndarray):
        """``(outputs (n, n_out), hit (n,), diverged (n,))`` of the deviations ``dev`` (n, m), batch
        by batch; a last partial batch is padded by repeating its last row."""
        n, B = len(dev), self.batch
        out = np.full((n, self.n_out), np.nan)
        hit = np.zeros(n, dtype=bool)
        diverged = np.zeros(n, dtype=bool)
        for s in range(0, n, B):
            d = dev[s:s + B]
            k = len(d)
            if k < B:
                d = np.vstack([d, np.repeat(d[-1:], B - k, axis=0)])
            o, h, v = _run_batch(ta, self, d)
            out[s:s + k], hit[s:s + k], diverged[s:s + k] = o[:k], h[:k], v[:k]
        return out, hit, diverged

    def split(self, dev: np.ndarray, parts: int) -> list[np.ndarray]:
        """``dev`` in at most ``parts`` pieces of whole batches (identical results when joined)."""
        n_b = math.ceil(len(dev) / self.batch)
        per = math.ceil(n_b / max(1, parts)) * self.batch
        return [dev[s:s + per] for s in range(0, len(dev), per)]

    def join(self, results):
        """The pieces' results, concatenated in order."""
        return tuple(np.concatenate([r[i] for r in results]) for i in range(3))


#: Samples per chunk when the caller gives none (settings.validate.chunk_size's default).
DEFAULT_CHUNK = 4096


def simulate(system: System, problem, deviations: np.ndarray, cache: IntegratorCache | None = None,
             batch: int = 8, threads: int | None = None, progress=None, executor=None,
             chunk_size: int | None = None, diverged: bool = False, stops=()):
    """Integrate the full system for each row of ``deviations`` (N, m) of ``problem.variables``.

    Returns ``(outputs (N, n_out), triggered (N,))`` for ``problem.outputs``; rows that missed
    the event are NaN. ``diverged``: return a third array, ``(N,)``, True where a row missed it
    because its solution blew up (the state stopped being finite) rather than by ``t_max``.
    ``stops``: heyoka expressions of the state; a row stops where one crosses zero and has missed
    the event (a tumbling vehicle: stopped before the integration crawls into a singularity of
    its equations). The rows are cut into chunks of ``chunk_size`` samples (a multiple of
    ``batch``) run on ``executor`` (default: :class:`~ettcli.montecarlo.executor.LocalExecutor` with
    ``threads``); the result does not depend on the executor.
    """
    from .executor import LocalExecutor

    cache = cache or IntegratorCache(enabled=False)
    chunk_size = chunk_size or max(batch, DEFAULT_CHUNK // batch * batch)
    if chunk_size % batch:
        raise ValueError(f"chunk_size {chunk_size} is not a multiple of the batch size {batch}")
    is_event = problem.is_event
    t_end = float(problem.event.t_max if is_event else problem.t_final)
    variables, outputs = list(problem.variables), list(problem.outputs)
    plan = _Plan(system, variables, outputs)
    n = len(deviations)
    if n == 0:
        empty = (np.full((0, len(outputs)), np.nan), np.zeros(0, dtype=bool))
        return (*empty, np.zeros(0, dtype=bool)) if diverged else empty
    stops = list(stops)
    proto = batch_integrator(system, problem.event, batch, cache, stops)
    job = _McJob(proto, system, problem, plan, t_end, is_event, _batch_key(system, problem.event, batch, stops),
                 len(stops))
    executor = executor or LocalExecutor(threads)
    items = [np.ascontiguousarray(deviations[s:e]) for s, e in chunk_bounds(n, chunk_size)]
    if progress is not None:
        log.info("Monte Carlo: %d samples of the full system in %d chunk(s) of %d on %s", n, len(items),
                 chunk_size, executor.description)
    results = executor.map(job, items, progress, "Monte Carlo (chunks)")
    out = np.concatenate([r[0] for r in results])
    hit = np.concatenate([r[1] for r in results])
    if diverged:
        return out, hit, np.concatenate([r[2] for r in results])
    return out, hit
