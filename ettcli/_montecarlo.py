"""Monte Carlo of the full nonlinear system: each sample integrated to its own event.

heyoka's batch integrators advance ``batch`` samples in SIMD lanes. A terminal event in one
lane stops ``propagate_until`` for the whole batch after that step, and calling it again
would carry the lanes that already stopped past their event. So every lane gets its own
final time: when a lane's event fires, its final time is frozen at the event time and the
batch is resumed until every lane has either fired or reached ``t_max`` (a *missed* event,
counted and reported, never silently dropped). heyoka releases the GIL while it integrates,
so shards of batches run on threads, each with its own copy of the integrator.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import threading
import time

import numpy as np

from ._cache import IntegratorCache
from ._errors import NumericalError
from ._integrators import DIRECTIONS, _options_key, integrator_kwargs
from ._progress import bar
from ._system import System

__all__ = ["simulate", "batch_integrator"]

log = logging.getLogger("ett")


def batch_integrator(system: System, event, batch: int, cache: IntegratorCache):
    """A batch integrator of ``system`` with ``event`` (or None) as a terminal event."""
    import heyoka as hy

    key = system.structure_key("mc-batch", batch, str(getattr(event, "expression", None)),
                               getattr(event, "direction", None), _options_key(system))

    def build():
        events = []
        if event is not None:
            direction = getattr(hy.event_direction, DIRECTIONS[event.direction])
            events = [hy.t_event_batch(event.expression, direction=direction)]
        return hy.taylor_adaptive_batch(system.ode, np.zeros((system.n_states, batch)), t_events=events,
                                        **integrator_kwargs(system))

    return cache.get(key, build)[0]


class _Plan:
    """Where each expansion variable goes: a state index or a parameter index."""

    def __init__(self, system: System, variables: list[str], outputs: list[str]):
        self.state_idx = [(j, system.state_names.index(v)) for j, v in enumerate(variables) if v in system.state_names]
        self.par_idx = [(j, system.par_names.index(v)) for j, v in enumerate(variables) if v not in system.state_names]
        self.out_idx = [-1 if o == "t" else system.state_names.index(o) for o in outputs]


def _run_batch(ta, system: System, problem, plan: _Plan, dev: np.ndarray, t_end: float, is_event: bool):
    """Integrate one batch of deviations ``dev`` (B, m). Returns (outputs (B, n_out), hit (B,))."""
    import heyoka as hy

    B = ta.batch_size
    n_par = ta.pars.shape[0]
    st = np.repeat(problem.x0[:, None], B, axis=1)
    for j, i in plan.state_idx:
        st[i] += dev[:, j]
    pars = np.zeros((n_par, B))
    base = problem.pars[:n_par]
    pars[: len(base)] = base[:, None]
    for j, i in plan.par_idx:
        if i < n_par:
            pars[i] += dev[:, j]
    ta.state[:] = st
    ta.pars[:] = pars
    ta.set_time(np.full(B, problem.t0))
    if ta.with_events:
        ta.reset_cooldowns()
    t_final = np.full(B, t_end)
    done = np.zeros(B, dtype=bool)
    hit = np.zeros(B, dtype=bool)
    out_state = np.full((system.n_states, B), np.nan)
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
            elif oc == hy.taylor_outcome.time_limit and times[b] == t_end:
                done[b] = True
                hit[b] = not is_event
            elif oc == hy.taylor_outcome.err_nf_state:
                done[b] = True
            else:
                continue
            out_state[:, b] = ta.state[: system.n_states, b]
            out_time[b] = times[b]
            t_final[b] = times[b]  # freeze the lane where it stopped
        if done.all():
            break
    else:  # pragma: no cover - a guard against a stuck batch
        raise NumericalError("a Monte Carlo batch did not finish after 100000 resumptions")
    outs = np.stack([out_time if i < 0 else out_state[i] for i in plan.out_idx], axis=1)
    outs[~hit] = np.nan
    return outs, hit


def simulate(system: System, problem, deviations: np.ndarray, cache: IntegratorCache | None = None,
             batch: int = 8, threads: int | None = None, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the full system for each row of ``deviations`` (N, m) of ``problem.variables``.

    Returns ``(outputs (N, n_out), triggered (N,))`` for ``problem.outputs``; rows that missed
    the event are NaN.
    """
    cache = cache or IntegratorCache(enabled=False)
    is_event = problem.is_event
    t_end = float(problem.event.t_max if is_event else problem.t_final)
    variables, outputs = list(problem.variables), list(problem.outputs)
    plan = _Plan(system, variables, outputs)
    n = len(deviations)
    n_out = len(outputs)
    out = np.full((n, n_out), np.nan)
    hit = np.zeros(n, dtype=bool)
    proto = batch_integrator(system, problem.event, batch, cache)
    n_batches = math.ceil(n / batch)
    threads = max(1, min(threads or os.cpu_count() or 1, n_batches))

    def batch_slice(bi):
        s = bi * batch
        e = min(s + batch, n)
        dev = deviations[s:e]
        if len(dev) < batch:  # pad the last batch by repeating its last row
            dev = np.vstack([dev, np.repeat(dev[-1:], batch - len(dev), axis=0)])
        return s, e, dev

    # a pilot batch measures the rate and says how long the run will take
    t = time.perf_counter()
    s, e, dev = batch_slice(0)
    o, h = _run_batch(proto, system, problem, plan, dev, t_end, is_event)
    out[s:e], hit[s:e] = o[: e - s], h[: e - s]
    per_batch = time.perf_counter() - t
    eta = per_batch * (n_batches - 1) / threads
    if eta > 2.0:
        log.info("Monte Carlo: %d samples of the full system on %d thread(s), about %.0f s", n, threads, eta)
    lock = threading.Lock()
    errors: list[BaseException] = []
    stop = threading.Event()

    with bar(progress, "Monte Carlo", n) as advance:
        advance(e - s)
        todo = list(range(1, n_batches))
        shards = [todo[i::threads] for i in range(threads)]

        def work(shard, ta):
            try:
                for bi in shard:
                    if stop.is_set():
                        return
                    s_, e_, d_ = batch_slice(bi)
                    o_, h_ = _run_batch(ta, system, problem, plan, d_, t_end, is_event)
                    out[s_:e_], hit[s_:e_] = o_[: e_ - s_], h_[: e_ - s_]
                    with lock:
                        advance(e_ - s_)
            except BaseException as exc:  # surfaced in the main thread
                errors.append(exc)
                stop.set()

        workers = [threading.Thread(target=work, args=(sh, proto if i == 0 else copy.deepcopy(proto)), daemon=True)
                   for i, sh in enumerate(shards) if sh]
        for w in workers:
            w.start()
        try:
            for w in workers:
                while w.is_alive():
                    w.join(0.1)
        except KeyboardInterrupt:
            stop.set()
            raise
    if errors:
        raise errors[0]
    return out, hit
