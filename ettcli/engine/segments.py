"""Switched trajectories: bang-bang controls, boundary conditions, composed event maps.

A control ``u`` that switches at the zeros of a switching function ``S`` makes the dynamics
discontinuous, so variational equations must not be integrated across a switch. Instead
the trajectory is cut into segments, each ending at a switch (an event), and the map of the
whole trajectory is the composition of the segments' event maps (ETTs):

    X_{s+1}(V) = F_s(X_s(V) - X_s(0), p(V)),

where every ``F_s`` is an ETT of the segment's smooth dynamics with respect to the full
state at its start. Time enters as an extra state ``tau`` (``dtau/dt = 1``), so each segment
is autonomous and the switch times are part of the state maps.

Boundary conditions (a two-point boundary value problem, e.g. Pontryagin's conditions of an
optimal control problem) make some initial values ``y`` (costates) and possibly the final
time unknowns fixed by residuals ``R(x(t_f)) = 0``. The nominal ``y`` comes from single
shooting (Newton with the exact Jacobian of the composed order-1 map); the expansion of the
residuals ``R(d, y)`` over the composed map is inverted for ``y(d)`` with the same partial
map inversion the engine uses for the event time, and substituted into the map to the event.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass

import numpy as np

from ..algebra.map_inversion import SingularJacobian, solve_implicit
from ..algebra.polynomial import basis
from ..errors import InputError, NumericalError
from ..model.problem import Event, Problem
from ..model.system import System
from .cache import IntegratorCache
from .ettmap import EttMap
from .event_function import event_taylor
from .expansion import _provenance, expand_problem
from .integrators import _options_key, integrator_kwargs, reset

__all__ = ["SwitchedSystem", "switched_system", "trajectory", "compose", "solve_tpbvp", "expand_segmented"]

log = logging.getLogger("ett")

TAU = "ett_tau"  # time as a state
TF = "ett_final_time"  # the final time, a runtime parameter (expanded when free)


@dataclass
class SwitchedSystem:
    """A system with bang-bang controls made autonomous (time as the state ``TAU``)."""

    base: System
    aug: System  # autonomous: the base states and tau; parameters: the base ones and TF
    tf_index: int
    switching: list  # heyoka expressions S_c (time -> tau), in control order
    control_names: list[str]
    conditions: list  # boundary residuals (time -> tau)
    problem: Problem | None = None  # the problem it serves: error locations, switching texts

    def at(self, path: str) -> str:
        """The error location of ``path`` (prefixed by the problem's origin, e.g. the case file)."""
        return self.problem.at(path) if self.problem is not None else path

    @property
    def n(self) -> int:
        return self.aug.n_states

    def _cfunc(self, key: str, exprs: list, variables: list):
        """Compiled functions, built once per switched system (compiling costs milliseconds)."""
        import heyoka as hy

        cache = self.__dict__.setdefault("_cfuncs", {})
        if key not in cache:
            cache[key] = hy.cfunc(exprs, vars=variables) if exprs else None
        return cache[key]

    @staticmethod
    def _call(cf, x, pars):
        if cf is None:
            return np.zeros(0)
        return cf(x, pars=pars[: cf.nparams]) if cf.nparams else cf(x)

    def control_values(self, pars: np.ndarray) -> dict[str, tuple[float, float]]:
        """``{control: (when_positive, when_negative)}`` evaluated at ``pars``."""
        exprs = []
        for name in self.control_names:
            ctl = self.base.controls[name]
            exprs += [ctl.when_positive, ctl.when_negative]
        v = self._call(self._cfunc("values", exprs, []), np.zeros(0), pars)
        return {n: (float(v[2 * i]), float(v[2 * i + 1])) for i, n in enumerate(self.control_names)}

    def switch_values(self, x: np.ndarray, pars: np.ndarray) -> np.ndarray:
        return self._call(self._cfunc("switch", self.switching, list(self.aug.state_vars)), x, pars)

    def residual_values(self, x: np.ndarray, pars: np.ndarray) -> np.ndarray:
        return self._call(self._cfunc("residual", self.conditions, list(self.aug.state_vars)), x, pars)


def switched_system(system: System, problem: Problem | None = None) -> SwitchedSystem:
    """The autonomous switched system of ``system`` for ``problem`` (default ``system.problem``)."""
    import heyoka as hy

    tau = hy.make_vars(TAU)
    to_tau = {hy.time: tau}
    n_par = len(system.par_values)
    tf_index = n_par
    rhs = [hy.subs(f, to_tau) for f in system.rhs] + [hy.expression(1.0)]
    aug = System(state_names=list(system.state_names) + [TAU],
                 state_vars=list(system.state_vars) + [tau], rhs=rhs, par_names=list(system.par_names) + [TF],
                 par_values=np.r_[system.par_values, 0.0], event=None, weights_sha256=system.weights_sha256,
                 data_sha256=system.data_sha256,
                 controls=system.controls, conditions=[], hamiltonian=system.hamiltonian, resolver=system.resolver,
                 x0=None if system.x0 is None else np.r_[system.x0, system.t0], t0=system.t0,
                 options=system.options)
    names = list(system.controls)
    sw = [hy.subs(system.controls[n].switching, to_tau) for n in names]
    conds = [hy.subs(e, to_tau) for e in system.conditions]
    return SwitchedSystem(base=system, aug=aug, tf_index=tf_index, switching=sw, control_names=names,
                          conditions=conds, problem=problem if problem is not None else system.problem)


@dataclass
class Segment:
    t_start: float
    x_start: np.ndarray  # augmented state
    pars: np.ndarray  # with this segment's control values
    modes: dict  # control -> "positive" | "negative"
    t_end: float = float("nan")
    x_end: np.ndarray | None = None
    end: tuple = ()  # ("switch", control, direction) or ("final",)


def _switch_integrator(sw: SwitchedSystem, cache: IntegratorCache):
    import heyoka as hy

    key = sw.aug.structure_key("switched", [str(s) for s in sw.switching], _options_key(sw.aug))

    def build():
        evs = [hy.t_event(s, direction=hy.event_direction.any) for s in sw.switching]
        return hy.taylor_adaptive(sw.aug.ode, np.zeros(sw.n), t_events=evs, **integrator_kwargs(sw.aug))

    return cache.get(key, build)[0]


def trajectory(sw: SwitchedSystem, x0: np.ndarray, pars: np.ndarray, t0: float, t_stop: float,
               cache: IntegratorCache, stop_at_switch: tuple | None = None) -> list[Segment]:
    """The nominal switched trajectory from ``(t0, x0)`` (augmented) to ``t_stop`` or the
    ``stop_at_switch = (control, occurrence)``-th switch."""
    import heyoka as hy

    ta = _switch_integrator(sw, cache)
    values = sw.control_values(pars)
    pars = pars.copy()
    S0 = sw.switch_values(x0, pars)
    modes = {}
    for i, name in enumerate(sw.control_names):
        modes[name] = "positive" if S0[i] > 0 else "negative"
        pars[sw.base.controls[name].par_index] = values[name][0 if S0[i] > 0 else 1]
    segments = [Segment(t0, x0.copy(), pars.copy(), dict(modes))]
    reset(ta, t0, x0, pars)
    counts = {n: 0 for n in sw.control_names}
    for _ in range(10000):
        oc = ta.propagate_until(t_stop)[0]
        seg = segments[-1]
        if not np.all(np.isfinite(ta.state)):
            raise NumericalError(f"{sw.at('dynamics')} the switched trajectory became non-finite at "
                                 f"t = {ta.time:.17g}")
        if int(oc) < 0 and int(oc) >= -len(sw.control_names):  # a switching event
            name = sw.control_names[-int(oc) - 1]
            direction = "decreasing" if seg.modes[name] == "positive" else "increasing"
            seg.t_end, seg.x_end, seg.end = float(ta.time), ta.state.copy(), ("switch", name, direction)
            counts[name] += 1
            if stop_at_switch is not None and stop_at_switch == (name, counts[name]):
                return segments
            modes = dict(seg.modes)
            modes[name] = "negative" if modes[name] == "positive" else "positive"
            pars = seg.pars.copy()
            pars[sw.base.controls[name].par_index] = values[name][0 if modes[name] == "positive" else 1]
            ta.pars[:] = pars[: len(ta.pars)]
            segments.append(Segment(float(ta.time), ta.state.copy(), pars, modes))
            continue
        if oc == hy.taylor_outcome.time_limit:
            seg.t_end, seg.x_end, seg.end = float(ta.time), ta.state.copy(), ("final",)
            if stop_at_switch is not None:
                name, k = stop_at_switch
                raise InputError(sw.at("event"), f"control {name!r} switches only {counts[name]} time(s) "
                                                           f"before t = {t_stop:.6g}, not {k}; check the nominal "
                                                           "trajectory or event.occurrence")
            return segments
        raise NumericalError(f"{sw.at('dynamics')} the switched trajectory stopped at t = {ta.time:.17g} "
                             f"({oc})")
    raise NumericalError("more than 10000 switches: the control chatters (a singular arc?)")


def _segment_problem(sw: SwitchedSystem, seg: Segment, variables: list[str], order: int) -> Problem:
    import heyoka as hy

    if seg.end[0] == "switch":
        name, direction = seg.end[1], seg.end[2]
        g = sw.switching[sw.control_names.index(name)]
        where = sw.at(f"controls.{name}.switching_function")
        texts = sw.problem.segmented.switching_text if sw.problem is not None and sw.problem.segmented else {}
        text = texts.get(name, str(g))
    else:
        g = sw.aug.state_vars[-1] - hy.par[sw.tf_index]  # tau - t_final
        direction, where, text = "increasing", sw.at("boundary_conditions.final_time"), "t - t_final"
    margin = max(1e-6, 0.5 * (seg.t_end - seg.t_start))
    return Problem(t0=seg.t_start, x0=seg.x_start, pars=seg.pars, variables=list(variables), order=order,
                   outputs=list(sw.aug.state_names), event=Event(g, direction, seg.t_end + margin, where, text),
                   where_dynamics=sw.at("dynamics"), origin=sw.problem.origin if sw.problem else "")


def compose(sw: SwitchedSystem, segments: list[Segment], V: list[str], order: int, cache: IntegratorCache,
            method: str, progress=None) -> list[np.ndarray]:
    """Augmented states at every segment boundary as polynomials in the variables ``V``.

    ``V`` names initial states (perturbed or unknown), physical parameters, and ``TF``.
    Returns ``[X_0, X_1, ..., X_S]``, each ``(n_aug, n_terms)`` over ``basis(len(V), order)``.
    """
    bV = basis(len(V), order)
    n = sw.n
    X = np.zeros((n, bV.n_terms))
    X[:, 0] = segments[0].x_start
    for j, v in enumerate(V):
        if v in sw.aug.state_names:
            X[sw.aug.state_names.index(v), 1 + j] = 1.0
    out = [X]
    par_vars = [v for v in V if v not in sw.aug.state_names and v != TF]
    for si, seg in enumerate(segments):
        final = seg.end[0] == "final"
        vars_s = list(sw.aug.state_names) + par_vars + ([TF] if final and TF in V else [])
        pb = _segment_problem(sw, seg, vars_s, order)
        F, _ = expand_problem(sw.aug, pb, cache, None, method)
        F = F[:n]  # the augmented states (the map's own "t" equals tau)
        bs = basis(len(vars_s), order)
        Q = np.zeros((len(vars_s), bV.n_terms))
        for r, v in enumerate(vars_s):
            if r < n:
                Q[r] = out[-1][r]
                Q[r, 0] = 0.0
            else:
                Q[r, 1 + V.index(v)] = 1.0
        out.append(bs.compose(F, Q, bV))
    return out


def residual_polynomials(sw: SwitchedSystem, X_end: np.ndarray, last: Segment, V: list[str], order: int,
                         cache: IntegratorCache) -> np.ndarray:
    """The boundary residuals at the final state as polynomials in ``V``."""
    bV = basis(len(V), order)
    par_vars = [v for v in V if v not in sw.aug.state_names]
    out = np.zeros((len(sw.conditions), bV.n_terms))
    for i, cond in enumerate(sw.conditions):
        et = event_taylor(sw.aug, cond, par_vars, order, cache)
        g = et.coefficients(X_end[:, 0], last.t_end, last.pars)
        rows = _rows(et, sw, V, X_end, bV)
        out[i] = basis(len(et.args), order).compose(g, rows, bV)
    return out


def _rows(et, sw, V, X, bV):
    rows = np.zeros((len(et.args), bV.n_terms))
    for r, a in enumerate(et.args):
        if a in sw.aug.state_names:
            rows[r] = X[sw.aug.state_names.index(a)]
            rows[r, 0] = 0.0
        elif a != "t":
            rows[r] = bV.unit(V.index(a))
    return rows


@dataclass
class Shooting:
    """The solved boundary-value problem."""

    unknowns: list[str]  # state names, and TF if the final time is free
    values: np.ndarray
    segments: list[Segment]
    jacobian: np.ndarray  # d R / d unknowns at the solution
    iterations: int
    residual: float


def _setup(sw: SwitchedSystem, x0: np.ndarray, pars: np.ndarray, names: list[str], values: np.ndarray):
    x = x0.copy()
    p = pars.copy()
    for v, val in zip(names, values):
        if v == TF:
            p[sw.tf_index] = val
        else:
            x[sw.aug.state_names.index(v)] = val
    return x, p


def _final_time(sw: SwitchedSystem, names, values, pars) -> float:
    return float(values[names.index(TF)]) if TF in names else float(pars[sw.tf_index])


def solve_tpbvp(sw: SwitchedSystem, x0: np.ndarray, pars: np.ndarray, t0: float, names: list[str],
                guess: np.ndarray, cache: IntegratorCache, method: str, tol: float, max_iter: int,
                jacobian: np.ndarray | None = None) -> Shooting:
    """Single shooting: Newton on the unknowns with the composed order-1 map as Jacobian.

    With ``jacobian`` given (a nominal Jacobian, for warm-started re-solves), chord
    iterations use it and fall back to exact Newton only if they stall.
    """
    y = np.asarray(guess, dtype=np.float64).copy()
    chord = jacobian
    last_norm = np.inf
    for it in range(1, max_iter + 1):
        x, p = _setup(sw, x0, pars, names, y)
        segs = trajectory(sw, x, p, t0, _final_time(sw, names, y, p), cache)
        R = sw.residual_values(segs[-1].x_end, segs[-1].pars)
        norm = float(np.max(np.abs(R)))
        if norm <= tol:
            J = chord if chord is not None else _jacobian(sw, segs, names, cache, method)
            return Shooting(list(names), y, segs, J, it, norm)
        if chord is not None and norm > 0.5 * last_norm:
            chord = None  # chord iterations stall: use exact Newton
        J = chord if chord is not None else _jacobian(sw, segs, names, cache, method)
        try:
            step = np.linalg.solve(J, -R)
        except np.linalg.LinAlgError:
            raise NumericalError(f"{sw.at('boundary_conditions')} the shooting Jacobian is singular; "
                                 "change the unknowns' guesses in initial_state") from None
        # damped Newton: halve the step until the residual decreases
        alpha = 1.0
        for _ in range(30):
            y_try = y + alpha * step
            try:
                xt, pt = _setup(sw, x0, pars, names, y_try)
                st = trajectory(sw, xt, pt, t0, _final_time(sw, names, y_try, pt), cache)
                n_try = float(np.max(np.abs(sw.residual_values(st[-1].x_end, st[-1].pars))))
            except (NumericalError, InputError):
                n_try = np.inf
            if n_try < norm or chord is not None:
                break
            alpha *= 0.5
        y = y + alpha * step
        last_norm = norm
    raise NumericalError(f"{sw.at('boundary_conditions')} shooting did not converge in {max_iter} "
                         f"iterations (residual {last_norm:.3g} > tolerance {tol:g}); improve the guesses in "
                         "initial_state / final_time.guess or raise max_iterations")


def _jacobian(sw, segs, names, cache, method) -> np.ndarray:
    # intermediate iterates may pass near-tangent switches: their warnings are not the user's
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        Xs = compose(sw, segs, list(names), 1, cache, method)
        R = residual_polynomials(sw, Xs[-1], segs[-1], list(names), 1, cache)
    finally:
        log.setLevel(level)
    return R[:, 1 : 1 + len(names)]


def unknown_names(problem: Problem) -> list[str]:
    """The shooting unknowns of ``problem``: initial values, then ``TF`` when the final time is free."""
    bc = problem.segmented.boundary if problem.segmented is not None else None
    if bc is None:
        return []
    return list(bc.unknowns) + ([TF] if bc.free_final_time else [])


def _event_stop(sw: SwitchedSystem, problem: Problem, pars: np.ndarray) -> float:
    """The latest time to look for the switch that ends ``problem``."""
    seg = problem.segmented
    if seg.boundary is not None:
        return float(pars[sw.tf_index])
    if seg.event.t_max is not None:
        return float(seg.event.t_max)
    raise InputError(problem.at("event.t_max"), "missing: without boundary conditions a switch event needs "
                                                "t_max, the latest time to look for it")


def expand_segmented(system: System, cache: IntegratorCache | None = None, progress=None,
                     method: str | None = None, problem: Problem | None = None) -> EttMap:
    """ETTs of a problem with switching controls and/or boundary conditions.

    ``problem`` (default ``system.problem``) must carry a :class:`~ettcli.model.problem.Segmented`.
    """
    cache = cache or IntegratorCache(enabled=False)
    problem = problem if problem is not None else system.problem
    seg = problem.segmented
    method = method or problem.method
    k = problem.order
    sw = switched_system(system, problem)
    d_names = list(problem.variables)
    y_names = unknown_names(problem)
    bc = seg.boundary
    x0 = np.r_[problem.x0, problem.t0]
    pars = np.r_[problem.pars, 0.0]
    stage = progress.stage if progress is not None else None

    def st(text):
        return stage(text) if stage else contextlib.nullcontext()

    attrs = {**_provenance(system, "segments", problem), "t0": problem.t0, "jets": method}
    if bc is not None:
        tf_guess = bc.final_time
        pars[sw.tf_index] = tf_guess
        guess = np.array([tf_guess if v == TF else x0[sw.aug.state_names.index(v)] for v in y_names])
        with st("solving the boundary-value problem (single shooting)"):
            shot = solve_tpbvp(sw, x0, pars, problem.t0, y_names, guess, cache, method, bc.tolerance,
                               bc.max_iterations)
        x0, pars = _setup(sw, x0, pars, y_names, shot.values)
        attrs["shooting_iterations"] = shot.iterations
        attrs["shooting_residual"] = shot.residual
        attrs["unknowns"] = [("t_final" if v == TF else v) for v in y_names]
        attrs["unknowns_nominal"] = shot.values.tolist()
        segments_full = shot.segments
    else:
        if seg.event is None and problem.t_final is not None:
            pars[sw.tf_index] = float(problem.t_final)
        segments_full = None
    if seg.event is not None:
        stop = (seg.event.control, seg.event.occurrence)
        t_stop = _event_stop(sw, problem, pars)
        with st("integrating the nominal switched trajectory"):
            segments_event = trajectory(sw, x0, pars, problem.t0, t_stop, cache, stop_at_switch=stop)
    elif problem.t_final is not None:
        pars[sw.tf_index] = float(problem.t_final)
        segments_event = trajectory(sw, x0, pars, problem.t0, float(problem.t_final), cache)
    else:
        raise InputError(problem.at("event"), "with controls or boundary conditions the event must be a switch "
                                              "({switch: u, occurrence: 1}) or a fixed time ({time: T})")
    V = d_names + y_names
    attrs["switch_times"] = [s.t_end for s in (segments_full or segments_event) if s.end and s.end[0] == "switch"]
    m = len(d_names)
    small = basis(m, k)
    if y_names:
        with st(f"composing {len(segments_full)} segment maps and inverting the boundary conditions"):
            Xs = compose(sw, segments_full, V, k, cache, method)
            R = residual_polynomials(sw, Xs[-1], segments_full[-1], V, k, cache)
            if np.max(np.abs(R[:, 0])) > 1e3 * bc.tolerance:
                raise NumericalError(f"{problem.at('boundary_conditions')} residuals {R[:, 0]} at the solution")
            R[:, 0] = 0.0
            try:
                Y = solve_implicit(R, m, k)  # y(d), no constant
            except SingularJacobian:
                raise NumericalError(f"{problem.at('boundary_conditions')} the boundary conditions do not "
                                     "determine the unknowns (singular Jacobian)") from None
        subs = np.vstack([small.identity(), Y])
        sol = Y.copy()
        sol[:, 0] = shot.values  # the unknowns as polynomials in d: nominal + y(d)
        attrs["boundary_solution"] = {"outputs": attrs["unknowns"], "coefficients": sol.tolist()}
    else:
        subs = small.identity()
    with st(f"composing {len(segments_event)} segment map(s) to the event"):
        XsE = compose(sw, segments_event, V, k, cache, method)
        Xe = basis(len(V), k).compose(XsE[-1], subs, small)
    rows = []
    for o in problem.outputs:
        rows.append(Xe[sw.aug.state_names.index(TAU if o == "t" else o)])
    coeffs = np.array(rows)
    attrs["t_event"] = float(coeffs[problem.outputs.index("t"), 0]) if "t" in problem.outputs else None
    attrs["segments"] = len(segments_event)
    nominal_in = problem.nominal_inputs(system)
    kind = "event" if seg.event is not None else "time"
    return EttMap(kind, k, d_names, list(problem.outputs), nominal_in, coeffs[:, 0].copy(), coeffs,
                  problem.uncertainty, {k_: v for k_, v in attrs.items() if v is not None})


class Resolver:
    """Re-solve a case's switched (and boundary-value) problem from displaced inputs.

    The reference of ``validate`` for such cases: for each sample the boundary-value problem
    is solved again (warm-started from the ETT's own prediction of the unknowns, with chord
    Newton iterations on the nominal Jacobian) and the switched trajectory integrated to the
    event.
    """

    def __init__(self, system: System, cache: IntegratorCache | None = None, method: str | None = None,
                 problem: Problem | None = None):
        self.system = system
        self.problem = problem if problem is not None else system.problem
        self.cache = cache or IntegratorCache(enabled=False)
        self.method = method or self.problem.method
        self.sw = switched_system(system, self.problem)
        self.d_names = list(self.problem.variables)
        self.y_names = unknown_names(self.problem)
        self.bc = self.problem.segmented.boundary
        self.x0 = np.r_[self.problem.x0, self.problem.t0]
        self.pars = np.r_[self.problem.pars, 0.0]
        self.nominal = None
        if self.bc is not None:
            self.pars[self.sw.tf_index] = self.bc.final_time
            guess = np.array([self.pars[self.sw.tf_index] if v == TF else self.x0[self.sw.aug.state_names.index(v)]
                              for v in self.y_names])
            self.nominal = solve_tpbvp(self.sw, self.x0, self.pars, self.problem.t0, self.y_names, guess, self.cache,
                                       self.method, self.bc.tolerance, self.bc.max_iterations)
        elif self.problem.segmented.event is None and self.problem.t_final is not None:
            self.pars[self.sw.tf_index] = float(self.problem.t_final)

    def displaced(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, p = self.x0.copy(), self.pars.copy()
        for j, v in enumerate(self.d_names):
            if v in self.sw.aug.state_names:
                x[self.sw.aug.state_names.index(v)] += d[j]
            else:
                p[self.sw.aug.par_names.index(v)] += d[j]
        return x, p

    def solve(self, d: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray | None:
        """The unknowns for the displaced inputs ``d`` (None if the shooting fails)."""
        if self.bc is None:
            return np.zeros(0)
        x, p = self.displaced(d)
        g = self.nominal.values if guess is None else guess
        try:
            shot = solve_tpbvp(self.sw, x, p, self.problem.t0, self.y_names, g, self.cache, self.method,
                               self.bc.tolerance, self.bc.max_iterations, jacobian=self.nominal.jacobian)
        except (NumericalError, InputError):
            return None
        return shot.values

    def outputs(self, d: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The problem's outputs at the event for inputs ``d`` and unknowns ``y``."""
        pb = self.problem
        x, p = self.displaced(d)
        x, p = _setup(self.sw, x, p, self.y_names, y)
        if pb.segmented.event is not None:
            ev = pb.segmented.event
            segs = trajectory(self.sw, x, p, pb.t0, _event_stop(self.sw, pb, p), self.cache, (ev.control, ev.occurrence))
        else:
            segs = trajectory(self.sw, x, p, pb.t0, float(pb.t_final), self.cache)
        xe = segs[-1].x_end
        return np.array([xe[self.sw.aug.state_names.index(TAU if o == "t" else o)] for o in pb.outputs])
