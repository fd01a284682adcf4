"""The ETT engine: event and fixed-time maps from Taylor coefficients in time.

Formulation (the lean one; the paper's rescaled-time formulation is in
:mod:`ettcli.engine.rescaled` and gives the same map):

1. integrate the nominal trajectory with the case's terminal event: event time ``T``;
2. integrate the order-``k`` variational equations w.r.t. the expansion variables ``d``
   (chosen initial states and parameters) in physical time up to ``T``;
3. at ``T`` ask heyoka for the Taylor coefficients in time of every component of the
   variational state (``step(max_delta_t=0, write_tc=True)``). Component
   ``d^a x_c`` has coefficients ``(1/j!) d^j/dt^j d^a x_c (T)``, so
   ``x_c(T + dt; d) = sum_{a,j} tc[(c, a), j] / a! d^a dt^j``: the state as a polynomial in
   ``(d, dt)``;
4. compose the event function's Taylor expansion with it: ``G(d, dt) = g(x(T+dt; d), p+dp, T+dt)``;
5. solve ``G(d, dt) = 0`` for ``dt(d)`` (:func:`~ettcli.algebra.map_inversion.solve_implicit`) and
   substitute it into the state polynomials.

A fixed final time (``event: {time: T}``) is step 2 alone: the State Transition Tensors.
"""

from __future__ import annotations

import contextlib
import logging
import time
from datetime import datetime, timezone

import numpy as np

from ..algebra.map_inversion import SingularJacobian, solve_implicit
from ..algebra.polynomial import basis
from ..errors import DoubleRootEvent, GrazingEvent, NonFiniteValues, NumericalError
from ..model.problem import Problem
from ..model.system import System
from ..version import software_versions
from .cache import IntegratorCache
from .ettmap import EttMap
from .event_function import event_taylor, substitution_rows
from .integrators import VarIntegrator, find_event, network_input_excursions, reset, variational_integrator
from .jets import DirectionalFlow, directional_integrator

__all__ = ["expand", "expand_problem", "GRAZING_COSINE", "DOUBLE_ROOT"]

log = logging.getLogger("ett")

#: Grazing: the cosine of the angle between the trajectory's velocity (f, 1) and the
#: normal (grad_x g, dg/dt) of the event manifold, in (state, time) space. Near tangency the
#: expansion of dt(d) converges only for |d| below ~cos^2 (in the units of the state), so
#: below 1e-7 its region is under ~1e-14: smaller than rounding. That is an error.
GRAZING_COSINE = 1e-7
#: Between GRAZING_COSINE and this, expand warns that the map's validity region may be small.
#: The cosine is taken in the states' own units, so it mixes them: beside a rotor speed in rpm
#: that changes by thousands per second, a clean crossing of a plane at 2 m/s has a cosine of
#: 1e-3. Whether the map holds over a given uncertainty is the trust estimate's to say (the
#: engine knows no uncertainty; a scale-free test needs the deviations' scales), so the warning
#: says what it measured and points there rather than asserting a tangency.
NEAR_GRAZING_COSINE = 1e-3
#: The warning below it (its one argument the cosine); splitting holds the sub-domains' copies
#: back by this text and states them once (:mod:`ettcli.splitting.split`).
NEAR_GRAZING_WARNING = ("the nominal trajectory is nearly tangent to the event manifold in the states' units "
                        "(cosine %.2e between its velocity and the manifold's normal): the ETT's region of validity "
                        "may be small, or the states' units differ widely; check the map's trust column over the "
                        "uncertainty (ett propagate) or ett validate")
#: Double root: the event function's second root along the trajectory lies closer than this
#: fraction of the dynamics' time scale (see :func:`check_double_root`); same reasoning and
#: threshold as GRAZING_COSINE (a simple crossing gives O(1), a double root the relative
#: location error of its root, ~1e-8 or below in double precision).
DOUBLE_ROOT = 1e-7
#: When Newton's polish of the event time fails to converge, a root this close makes the
#: failure a multiple root (a triple root is located only to ~eps^(1/3) ~ 6e-6).
NEAR_DOUBLE_ROOT = 1e-3


class _Stage:
    """Named stages: timed always (``timings``), shown as progress when a reporter is given."""

    def __init__(self, progress=None):
        self.progress = progress
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, key: str, text: str):
        t = time.perf_counter()
        if self.progress is None:
            yield
        else:
            with self.progress.stage(text):
                yield
        self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - t


def _check_finite(arr, what: str, t: float, where: str):
    if not np.all(np.isfinite(arr)):
        raise NonFiniteValues(f"{where} {what} became non-finite at t = {t:.17g}; the "
                              "dynamics or the network may be singular along the nominal trajectory")


def state_polynomials_tc(vi: VarIntegrator, tc: np.ndarray, order: int) -> np.ndarray:
    """All states as polynomials in ``(d, dt)`` over ``basis(m + 1, order)`` from Taylor coefficients."""
    m = len(vi.vargs)
    big = basis(m + 1, order)
    small = basis(m, order)
    deg = vi.mindex.sum(axis=1)
    rows, cols, src_i, src_j, scale = [], [], [], [], []
    fact = small.factorials[small.index(vi.mindex)]
    for j in range(order + 1):
        sel = np.flatnonzero(deg + j <= order)
        ex = np.hstack([vi.mindex[sel], np.full((len(sel), 1), j)])
        rows.append(vi.components[sel])
        cols.append(big.index(ex))
        src_i.append(sel)
        src_j.append(np.full(len(sel), j))
        scale.append(1.0 / fact[sel])
    rows, cols, src_i, src_j, scale = map(np.concatenate, (rows, cols, src_i, src_j, scale))
    if tc.shape[1] <= order:
        raise NumericalError(f"the integrator's Taylor order {tc.shape[1] - 1} is below the expansion order {order}; "
                             "tighten settings.integrator.tolerance")
    X = np.zeros((vi.n_orig, big.n_terms))
    X[rows, cols] = tc[src_i, src_j] * scale
    return X


def state_polynomials(vi: VarIntegrator, state: np.ndarray, order: int) -> np.ndarray:
    """All states as polynomials in ``d`` over ``basis(m, order)`` from the variational state."""
    m = len(vi.vargs)
    small = basis(m, order)
    idx = small.index(vi.mindex)
    X = np.zeros((vi.n_orig, small.n_terms))
    X[vi.components, idx] = state / small.factorials[idx]
    return X


def _provenance(system: System, formulation: str, problem: Problem | None = None) -> dict:
    """The provenance attributes of an ETT file: the problem's own (case name and hash), the
    versions, the formulation, the integrator tolerance and the hashes of the weights and data files."""
    problem = problem if problem is not None else system.problem
    given = dict(problem.provenance) if problem is not None else {}
    return {
        "case_name": given.pop("case_name", ""),
        "case_sha256": given.pop("case_sha256", ""),
        **given,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
        **software_versions(),
        "formulation": formulation,
        "integrator_tolerance": system.options.tolerance,
        "weights_sha256": dict(system.weights_sha256),
        "data_sha256": dict(system.data_sha256),
    }


def _outputs_from(system: System, outputs: list[str], state_coeffs: np.ndarray, t_coeffs: np.ndarray) -> np.ndarray:
    rows = []
    for o in outputs:
        rows.append(t_coeffs if o == "t" else state_coeffs[system.state_names.index(o)])
    return np.array(rows)


def event_time_polynomial(where: str, G: np.ndarray, m: int, order: int, t_event: float) -> np.ndarray:
    """Solve ``G(d, dt) = 0`` (``G`` over ``basis(m+1, order)``, constant already checked) for ``dt(d)``."""
    G = G.copy()
    G[0] = 0.0
    try:
        return solve_implicit(G[None, :], m, order)[0]
    except SingularJacobian:
        raise GrazingEvent(f"{where} the nominal trajectory is tangent to the event "
                           f"manifold at t = {t_event:.17g} (dg/dt = 0): the event time has no expansion; move the "
                           "nominal point or choose another event") from None


def check_grazing(system: System, where: str, gpoly: np.ndarray, args: list[str], velocity: np.ndarray,
                  t_event: float) -> float:
    """Raise :class:`GrazingEvent` if the trajectory is tangent to the manifold; return the cosine.

    ``gpoly[1:1+len(args)]`` is the gradient of ``g`` w.r.t. ``args``; ``velocity`` is
    ``(f, 1)``: the time derivatives of all states, then 1 for time.
    """
    grad = np.zeros(len(velocity))
    for i, a in enumerate(args):
        j = len(velocity) - 1 if a == "t" else (system.state_names.index(a) if a in system.state_names else None)
        if j is not None:
            grad[j] = gpoly[1 + i]
    if "t" not in args:
        velocity = velocity[:-1]
        grad = grad[:-1]
    den = np.linalg.norm(grad) * np.linalg.norm(velocity)
    cosine = abs(float(grad @ velocity)) / den if den > 0 else 0.0
    if cosine < GRAZING_COSINE:
        raise GrazingEvent(f"{where} the nominal trajectory grazes the event manifold "
                           f"at t = {t_event:.17g} (cosine between trajectory and normal {cosine:.2e} < "
                           f"{GRAZING_COSINE:g}): the event time is not a usable smooth function of the inputs; move "
                           "the nominal point or choose another event")
    if cosine < NEAR_GRAZING_COSINE:
        log.warning(NEAR_GRAZING_WARNING, cosine)
    return cosine


def check_double_root(where: str, text: str, G: np.ndarray, X: np.ndarray, m: int, order: int, t_event: float,
                      t0: float, limit: float = DOUBLE_ROOT) -> float | None:
    """Raise :class:`DoubleRootEvent` if ``g`` has a (near-)double root in time at the event.

    Along the nominal trajectory ``h(dt) = g(x(T + dt), T + dt) = h1 dt + h2 dt^2 + ...``
    (``G`` at ``d = 0``, to the expansion order). The nearest other root of this local
    polynomial (``|h1 / h2|`` for a quadratic) is, at a simple root, a distance of the
    dynamics' own time scale ``tau``; at a multiple root (``g = (x - a)**2``, touching 0
    without changing sign; ``(x - a)**3``; a trajectory tangent to the manifold) it is the
    root's location error. The event time's expansion converges only within that distance,
    so below ``limit * tau`` (``DOUBLE_ROOT``) it is useless: an error.
    ``tau`` is the smaller of ``T - t0`` and heyoka's radius-of-convergence estimate from
    the state's Taylor coefficients in time (the scale of its step). Scale-free in the
    units of ``g``, time and state. Needs ``order >= 2`` (for ``h2``); returns
    ``|h1 / h2| / tau`` (None when not computed), recorded as ``root_separation``.
    """
    if order < 2:
        return None
    big = basis(m + 1, order)
    unit = np.zeros(m + 1, dtype=np.int64)
    h = []
    for j in range(order + 1):
        unit[m] = j
        h.append(float(G[big.index(unit)]))
    poly = np.trim_zeros(np.array(h[1:]), "b")  # h(dt) / dt = h1 + h2 dt + ... + hk dt^(k-1)
    if len(poly) < 2 or poly[0] == 0.0 and not np.any(poly):
        return None
    # heyoka's step-size rule: rho = min over p in (order - 1, order) of (|x_0| / |x_p|)^(1/p)
    norms = []
    for j in range(order + 1):
        unit[m] = j
        norms.append(float(np.max(np.abs(X[:, big.index(unit)]))))
    rhos = [(norms[0] / norms[p]) ** (1.0 / p) for p in (order - 1, order) if norms[p] > 0 and norms[0] > 0]
    candidates = [r for r in rhos + [abs(t_event - t0)] if np.isfinite(r) and r > 0]
    if not candidates:
        return None
    tau = min(candidates)
    other = float(np.min(np.abs(np.roots(poly[::-1])))) if poly[0] != 0.0 else 0.0
    sep = other / tau
    if sep < limit:
        raise DoubleRootEvent(
            f"{where} {text!r} has a double root (or higher) at the event (t = {t_event:.17g}): g and dg/dt "
            f"vanish together (another root of its local model {other:.2e} away in time, {sep:.2e} of the "
            f"dynamics' time scale, below {limit:g}), as for (x - a)**2, which touches 0 without changing sign; "
            "the event time is not a smooth function of the inputs: write the event as a simple zero that "
            "changes sign (e.g. x - a)")
    return sep


def pinned_by_event(system: System, args: list[str], gpoly: np.ndarray, state: np.ndarray) -> dict[str, float]:
    """The state the event pins, ``{name: value}``, or ``{}``.

    When ``g`` depends on one state ``x_i`` and nothing else that varies (no time, no expanded
    parameter: ``args == [x_i]``), ``g(x_i) = 0`` with ``dg/dx_i != 0`` (checked by
    :func:`check_grazing`) fixes ``x_i`` at the event for every deviation near the nominal
    (implicit function theorem): the output is a constant, its map's degree >= 1 terms are
    rounding. This reads the expression's structure, so it needs no threshold on coefficients.
    The value is the event point polished by one Newton step in ``x_i``, ``x_i - g / g'``
    (``0.05`` rather than ``0.049999999999999996`` for ``z - 0.05``).
    """
    if len(args) != 1 or args[0] not in system.state_names or len(gpoly) < 2 or gpoly[1] == 0.0:
        return {}
    name = args[0]
    return {name: float(state[system.state_names.index(name)] - gpoly[0] / gpoly[1])}


class MultivariateFlow:
    """The flow's expansion from the order-k variational equations in all ``m`` variables."""

    def __init__(self, system: System, vi: VarIntegrator, problem):
        self.system, self.vi, self.problem = system, vi, problem
        self.k = vi.order
        reset(vi.ta, problem.t0, problem.x0, problem.pars, ic=vi.ic)

    def propagate_to(self, t: float) -> None:
        import heyoka as hy

        ta = self.vi.ta
        res = ta.propagate_until(t)
        _check_finite(ta.state, "the variational state", ta.time, self.problem.where_dynamics)
        if res[0] != hy.taylor_outcome.time_limit:
            raise NumericalError(f"{self.problem.where_dynamics} the variational integration stopped at "
                                 f"t = {ta.time:.17g} ({res[0]}) before t = {t:.17g}")
        ta.step(max_delta_t=0.0, write_tc=True)
        self.time = float(ta.time)

    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.vi.ta.tc)))

    def state_polys(self) -> np.ndarray:
        return state_polynomials(self.vi, self.vi.ta.state, self.k)

    def state_time_polys(self) -> np.ndarray:
        return state_polynomials_tc(self.vi, self.vi.ta.tc, self.k)


def make_flow(system: System, problem, cache: IntegratorCache, method: str):
    """The flow's expansion engine for ``method`` (``directional`` or ``multivariate``):
    ``(flow, integrator, source)`` with ``source`` "built" or "cache"."""
    names, k = problem.variables, problem.order
    if method == "multivariate":
        vi, source = variational_integrator(system, names, k, cache)
        return MultivariateFlow(system, vi, problem), vi, source
    di, source = directional_integrator(system, names, k, cache, system.options.key(), system.options.kwargs(),
                                        integrator=problem.jet_integrator, threads=problem.threads)

    def taylor():  # the fallback source of the time coefficients (DirectionalFlow.state_time_polys)
        return directional_integrator(system, names, k, cache, system.options.key(), system.options.kwargs(),
                                      integrator="taylor")[0].ta

    flow = DirectionalFlow(system, di, problem, threads=problem.threads, integrator=problem.jet_integrator,
                           taylor=taylor, cache=cache)
    return flow, di, source


def expand(system: System, cache: IntegratorCache | None = None, progress=None, method: str | None = None,
           problem: Problem | None = None) -> EttMap:
    """The ETTs (or STTs, for a fixed final time) of one single-event or fixed-time problem.

    ``problem`` defaults to the one ``system`` carries (``system.problem``). ``method``
    chooses how the flow's multivariate expansion is obtained: ``directional`` (jets along
    lattice directions, :mod:`ettcli.engine.jets`) or ``multivariate`` (the variational equations
    in all expansion variables at once); default: the problem's. Switched and boundary-value
    problems go through :func:`ettcli.expand`, which dispatches between the two engines.
    """
    problem = problem if problem is not None else system.problem
    if problem is None:
        raise ValueError("expand needs a problem: build the system with build_system(case) or make_problem(...)")
    if problem.segmented is not None:
        raise ValueError("a switched or boundary-value problem: expand it with ettcli.expand, which dispatches "
                         "to the segmented engine")
    method = method or problem.method
    coeffs, attrs = expand_problem(system, problem, cache, progress, method)
    attrs = {**_provenance(system, "taylor-coefficients", problem), "t0": problem.t0, **attrs}
    if problem.is_event:
        attrs["event_expression"] = problem.event.text or str(problem.event.expression)
        attrs["event_direction"] = problem.event.direction
    return EttMap("event" if problem.is_event else "time", problem.order, list(problem.variables),
                  list(problem.outputs), problem.nominal_inputs(system), coeffs[:, 0].copy(), coeffs,
                  problem.uncertainty, attrs)


def expand_problem(system: System, problem, cache: IntegratorCache | None = None, progress=None,
                   method: str = "directional", all_states: bool = False) -> tuple[np.ndarray, dict]:
    """The map of one :class:`~ettcli.model.problem.Problem`: ``(coefficients, attrs)``.

    ``coefficients`` is ``(n_out, n_terms)`` over ``basis(len(variables), order)`` for the
    problem's outputs (or, with ``all_states``, for every state and then ``t``).
    """
    cache = cache or IntegratorCache(enabled=False)
    stage = _Stage(progress)
    k = problem.order
    names = list(problem.variables)
    m = len(names)
    outputs = list(system.state_names) + ["t"] if all_states else list(problem.outputs)
    attrs: dict = {"jets": method}

    if problem.is_event:
        with stage("event", "finding the nominal event"):
            record: list = []
            t_event, _ = find_event(system, problem, cache, record=record if system.network_inputs else None)
        for text in network_input_excursions(system, problem, record, cache):
            log.warning("%s", text)
    else:
        t_event = float(problem.t_final)
    with stage("build", f"building the order-{k} variational system in {m} variables ({method})"):
        flow, integ, source = make_flow(system, problem, cache, method)
    attrs["integrator_source"] = source
    if source == "built":
        attrs["formulate_seconds"] = integ.formulate_seconds
        attrs["compile_seconds"] = integ.compile_seconds
    log.debug("variational integrator: %s", source)
    with stage("integrate", f"integrating the variational equations to t = {t_event:.6g}"):
        flow.propagate_to(t_event)
    if not flow.finite():
        raise NonFiniteValues(f"{problem.where_dynamics} the variational state became non-finite at "
                              f"t = {t_event:.17g}; the dynamics or the network may be singular along the nominal "
                              "trajectory")

    if not problem.is_event:
        X = flow.state_polys()
        _recovery_attrs(flow, attrs)
        tpoly = basis(m, k).constant(t_event)
        attrs["t_final"] = t_event
        attrs["timings"] = stage.timings
        return _outputs_from(system, outputs, X, tpoly), attrs

    ev = problem.event
    with stage("expand_event", "expanding the event"):
        et = event_taylor(system, ev.expression, names, k, cache)
        big = basis(m + 1, k)
        small = basis(m, k)
        # Newton-polish the nominal event time on the variational trajectory itself
        for _ in range(4):
            X = flow.state_time_polys()
            gpoly = et.coefficients(X[:, 0], flow.time, problem.pars)
            rows = substitution_rows(et, system, names, X, m + 1, m, k)
            G = basis(len(et.args), k).compose(gpoly, rows, big)
            g0, dg_dt = gpoly[0], G[1 + m]
            if g0 == 0.0 or dg_dt == 0.0 or abs(g0 / dg_dt) <= 4 * np.finfo(float).eps * max(1.0, abs(flow.time)):
                break
            flow.propagate_to(flow.time - g0 / dg_dt)
        t_event = float(flow.time)
        velocity = np.r_[X[:, 1 + m], 1.0]  # d x / d dt at d = 0: the right-hand side
        attrs["grazing_cosine"] = check_grazing(system, ev.where, gpoly, et.args, velocity, t_event)
        attrs["root_separation"] = check_double_root(ev.where, ev.text, G, X, m, k, t_event, problem.t0)
        if dg_dt != 0 and abs(g0 / dg_dt) > 1e-9 * max(1.0, abs(t_event)):
            # Newton converging slowly near a multiple root (a triple root is located only to
            # ~eps^(1/3)): name the cause when the local polynomial shows another root close by
            check_double_root(ev.where, ev.text, G, X, m, k, t_event, problem.t0, limit=NEAR_DOUBLE_ROOT)
            raise NumericalError(f"{ev.where} could not locate the event precisely "
                                 f"(residual time {g0 / dg_dt:.3g}); tighten settings.integrator.tolerance")
        attrs["event_residual"] = float(g0)
    with stage("invert", "inverting the event map"):
        dt = event_time_polynomial(ev.where, G, m, k, t_event)
        Xe = big.compose_last(X, dt, small)  # X(d, dt(d))
        tpoly = dt.copy()
        tpoly[0] = t_event
        coeffs = _outputs_from(system, outputs, Xe, tpoly)
    if not np.all(np.isfinite(coeffs)):
        raise NonFiniteValues(f"{problem.where_dynamics} the ETT coefficients are not finite")
    pinned = pinned_by_event(system, et.args, gpoly, X[:, 0])
    for name, value in pinned.items():
        if name in outputs:  # exactly constant: its degree >= 1 terms are rounding of the inversion
            coeffs[outputs.index(name)] = 0.0
            coeffs[outputs.index(name), 0] = value
    attrs["pinned_outputs"] = [o for o in outputs if o in pinned]
    attrs["t_event"] = t_event
    attrs["timings"] = stage.timings
    _recovery_attrs(flow, attrs)
    return coeffs, attrs


def _recovery_attrs(flow, attrs: dict) -> None:
    """The directional engine's balanced scales and self-check figure (see :mod:`ettcli.engine.jets`)."""
    if getattr(flow, "scales", None) is not None:
        attrs["direction_scales"] = [float(v) for v in flow.scales]
        attrs["recovery_check"] = float(flow.recovery_check)
        attrs["recover_seconds"] = float(flow.recover_seconds)
        attrs["time_coefficients_seconds"] = float(flow.time_coefficients_seconds)
        attrs["jet_formulation"] = flow.di.formulation
        attrs["jet_stages"] = int(flow.di.stages)
        attrs["jet_network_blocks"] = int(getattr(flow.di, "network_blocks", 0))
        attrs["jet_integrator"] = flow.integrator
        attrs["time_coefficients"] = flow.time_coefficients_source
        attrs["lines_check"] = float(flow.lines_check)
        if flow.integrator == "extrapolation":
            attrs["extrapolation_steps"] = int(flow.stats.steps)
            attrs["extrapolation_rejected"] = int(flow.stats.rejected)
            attrs["extrapolation_evaluations"] = int(flow.stats.evaluations)
