"""Building (and caching) the heyoka integrators a case needs.

* :func:`event_integrator`: the plain system with the case's terminal event, to find the
  nominal event time;
* :func:`variational_integrator`: the order-``k`` variational system (``var_ode_sys``) with
  respect to chosen states and parameters, with the index tables that map its state vector
  to ``(component, multi-index)``.

Both are cached by structure (:mod:`ettcli.engine.cache`); before each use every runtime value
(time, state, parameters, variational initial conditions) is reset here, so a cached
integrator never leaks state from an earlier run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import EventAtStart, EventNotReached, NonFiniteValues
from ..model.system import System, expression_digest
from .cache import IntegratorCache

__all__ = ["VarIntegrator", "variational_integrator", "event_integrator", "find_event", "reset", "integrator_kwargs",
           "network_input_excursions"]

DIRECTIONS = {"increasing": "positive", "decreasing": "negative", "any": "any"}

#: An event found within this many times max(1, |t0|) of t0 is "at t0": the initial state
#: lies on the manifold (g(x0) = 0 up to rounding, ~1e-16 in time for an O(1) crossing
#: speed; 1e-12 leaves room for a g(x0) of rounding size in a slow crossing).
AT_T0 = 1e-12


def integrator_kwargs(system: System) -> dict:
    """heyoka's keyword arguments for ``system``'s integrator options (``system.options``)."""
    return system.options.kwargs()


def _options_key(system: System) -> tuple:
    """The cache-key part of ``system``'s integrator options."""
    return system.options.key()


@dataclass
class VarIntegrator:
    """A variational integrator plus what is needed to read its state."""

    ta: object
    n_orig: int
    vargs: list[str]
    order: int
    ic: np.ndarray  # full initial state vector as built (variational part: identity/zeros)
    components: np.ndarray  # (n_state,) original-state component of each entry
    mindex: np.ndarray  # (n_state, n_vargs) differentiation multi-index of each entry
    formulate_seconds: float = 0.0  # var_ode_sys: the symbolic variational equations
    compile_seconds: float = 0.0  # taylor_adaptive: decomposition and JIT compilation


def variational_integrator(system: System, vargs: list[str], order: int, cache: IntegratorCache,
                           ode=None, n_orig: int | None = None, tag: str = "var",
                           extra_symbols: dict | None = None) -> tuple[VarIntegrator, str]:
    """The order-``order`` variational integrator w.r.t. ``vargs`` (state or parameter names).

    ``ode``/``n_orig``/``extra_symbols`` allow an augmented system (the
    rescaled-time formulation); by default the case's own system.
    """
    import heyoka as hy

    ode = system.ode if ode is None else ode
    n_orig = system.n_states if n_orig is None else n_orig
    symbols = dict(extra_symbols or {})
    key = system.structure_key(tag, expression_digest([e for eq in ode for e in eq]), vargs, order,
                               _options_key(system))

    def build():
        t = time.perf_counter()
        args = [symbols[v] if v in symbols else system.symbol(v) for v in vargs]
        vsys = hy.var_ode_sys(ode, args, order=order)
        t1 = time.perf_counter()
        ta = hy.taylor_adaptive(vsys, [0.0] * n_orig, **integrator_kwargs(system))
        n = len(ta.state)
        mi = np.array([ta.get_mindex(i) for i in range(n)], dtype=np.int64)
        return VarIntegrator(ta=ta, n_orig=n_orig, vargs=list(vargs), order=order, ic=ta.state.copy(),
                             components=mi[:, 0].copy(), mindex=mi[:, 1:].copy(),
                             formulate_seconds=t1 - t, compile_seconds=time.perf_counter() - t1)

    return cache.get(key, build)


def reset(ta, t0: float, x0: np.ndarray, pars: np.ndarray, ic: np.ndarray | None = None) -> None:
    """Put every runtime value of ``ta`` back: time, state (and variational ICs), parameters."""
    if ic is not None:
        ta.state[:] = ic
    ta.state[: len(x0)] = x0
    # an integrator holds only the parameters its equations use (the lowest indices up to
    # the highest used); the rest (e.g. a parameter used only by the event) is not there
    npar = len(ta.pars)
    ta.pars[:] = pars[:npar] if len(pars) >= npar else np.r_[pars, np.zeros(npar - len(pars))]
    ta.time = t0
    if ta.with_events:
        ta.reset_cooldowns()


#: LLVM optimisation level of the nominal event integrator. It integrates one trajectory per
#: expansion (a few dozen steps), so its compilation, not its speed, is what costs: on
#: siren_lander3d 0.09 s at level 0 against 0.44 s at heyoka's default 3, its propagation to
#: the event 6 ms against 2 ms; on the drone's gate case 0.11 against 0.59 s, 14 against 5 ms
#: (heyoka's disk cache off, the process's first LLVM use excluded). The method, order and
#: tolerance are the same; the event time and state differ in rounding (4e-16 s and 1.3e-14 s
#: of the event times there), as between any two valid compilations.
EVENT_OPT_LEVEL = 0


def event_integrator(system: System, event, cache: IntegratorCache):
    """The plain system with ``event`` (a :class:`~ettcli.model.problem.Event`) as a terminal event."""
    import heyoka as hy

    direction = getattr(hy.event_direction, DIRECTIONS[event.direction])
    key = system.structure_key("event", expression_digest([event.expression]), event.direction, _options_key(system),
                               f"opt{EVENT_OPT_LEVEL}")

    def build():
        return hy.taylor_adaptive(system.ode, np.zeros(system.n_states),
                                  t_events=[hy.t_event(event.expression, direction=direction)],
                                  opt_level=EVENT_OPT_LEVEL, **integrator_kwargs(system))

    return cache.get(key, build)


def find_event(system: System, problem, cache: IntegratorCache, record: list | None = None) -> tuple[float, np.ndarray]:
    """Integrate the problem's nominal trajectory to its event; return ``(t_event, state)``.
    ``record``: a list that receives ``(t, state)`` at t0 and at the end of every step."""
    import heyoka as hy

    ev = problem.event
    ta, _ = event_integrator(system, ev, cache)
    reset(ta, problem.t0, problem.x0, problem.pars)
    kw = {}
    if record is not None:
        record.append((float(ta.time), ta.state.copy()))

        def keep(t) -> bool:
            record.append((float(t.time), t.state.copy()))
            return True

        kw["callback"] = keep
    outcome = ta.propagate_until(ev.t_max, **kw)[0]
    if outcome == hy.taylor_outcome.err_nf_state or not np.all(np.isfinite(ta.state)):
        raise NonFiniteValues(f"{problem.where_dynamics} the nominal trajectory became non-finite at "
                              f"t = {ta.time:.17g} before the event; check the dynamics and initial_state")
    if int(outcome) != -1:
        cf = hy.cfunc([ev.expression], system.state_vars)
        final = float(cf(ta.state, pars=problem.pars[: cf.nparams], time=ta.time)[0])
        raise EventNotReached(
            f"{ev.where} {ev.text!r} does not cross zero ({ev.direction}) between t0 = {problem.t0} and t_max = "
            f"{ev.t_max} (value at t_max: {final:.6g}; a trajectory that only touches the manifold is not a "
            "crossing); increase event.t_max, or check direction and initial_state")
    t_event = float(ta.time)
    if record is not None and record[-1][0] != t_event:
        record.append((t_event, ta.state.copy()))
    if abs(t_event - problem.t0) <= AT_T0 * max(1.0, abs(problem.t0)):
        cf = hy.cfunc([ev.expression], system.state_vars)
        g0 = float(cf(problem.x0, pars=problem.pars[: cf.nparams], time=problem.t0)[0])
        raise EventAtStart(
            f"{ev.where} {ev.text!r} is already zero at t0 = {problem.t0} (value {g0:.3g} at the initial state; "
            f"event found at t = {t_event:.17g}): the initial state lies on the event manifold, so the event time "
            "is not a smooth function of the inputs (deviations to one side have crossed before t0); move "
            "initial_state off the manifold or shift the event")
    return t_event, ta.state.copy()


def network_input_excursions(system: System, problem, record: list, cache: IntegratorCache) -> list[str]:
    """For each network of ``system.network_inputs``, the worst excursion of its inputs beyond
    their ``input_bounds`` along the recorded nominal trajectory ``[(t, state), ...]``, as a
    sentence (empty: every input stayed within its bounds, to 1e-9 of the range). The inputs'
    compiled function is cached by structure, like the integrators: a warm expansion does not
    compile it again."""
    import heyoka as hy

    if not system.network_inputs or not record:
        return []
    times = np.array([t for t, _ in record])
    states = np.array([x for _, x in record]).T  # (n_states, n_points)
    out = []
    for net in system.network_inputs:
        key = system.structure_key("network-inputs", net.name, expression_digest(net.expressions))
        cf, _ = cache.get(key, lambda: hy.cfunc(net.expressions, system.state_vars, compact_mode=True))
        kw = {"pars": np.repeat(np.asarray(problem.pars)[: cf.nparams, None], len(times), 1)} if cf.nparams else {}
        vals = cf(np.ascontiguousarray(states), time=times, **kw) if cf.is_time_dependent else \
            cf(np.ascontiguousarray(states), **kw)
        worst = None
        for i, (lo, hi) in enumerate(net.bounds):
            v = vals[i]
            excess = np.maximum(lo - v, v - hi) / (hi - lo)  # > 0 outside, in units of the range
            j = int(np.argmax(excess))
            if excess[j] > 1e-9 and (worst is None or excess[j] > worst[0]):
                worst = (float(excess[j]), i, float(v[j]), float(times[j]), lo, hi)
        if worst is not None:
            ex, i, v, t, lo, hi = worst
            out.append(f"network {net.name!r}: input {net.labels[i]!r} reaches {v:.6g} at t = {t:.6g} on the nominal "
                       f"trajectory, outside its input_bounds [{lo:g}, {hi:g}] by {100 * ex:.3g}% of the range: the "
                       "network is evaluated beyond the range it was normalised over (its training data's, by "
                       "convention), where its outputs are an extrapolation")
    return out
