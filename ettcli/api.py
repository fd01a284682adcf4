"""The API-level entry points above the engine: the one dispatch between the engines.

:func:`expand` takes a built system (its ``problem``) or a :class:`~ettcli.model.problem.Problem`
and chooses the engine: the single-event / fixed-time engine (:mod:`ettcli.engine.expansion`) or
the segmented one for switched and boundary-value trajectories (:mod:`ettcli.engine.segments`).
"""

from __future__ import annotations

import difflib
import hashlib
import json

import numpy as np

from .engine.cache import IntegratorCache
from .engine.ettmap import EttMap, as_deviations
from .engine.expansion import expand as expand_single
from .engine.segments import expand_segmented
from .errors import InputError, InputErrors, fmt_value, is_path, require_flag, require_path
from .io.case import LoadedCase, load_case
from .io.case_system import build_system
from .io.config import validate_uncertainty
from .model.expressions import name_problem, parse
from .model.options import IntegratorOptions
from .model.problem import Event, Problem
from .model.system import System, depends_on_time
from .montecarlo.simulate import simulate as _simulate
from .training.train import train as _train
from .uncertainty.distributions import check_uncertainty_names, input_model
from .uncertainty.moments import moments as _moments
from .uncertainty.propagate import check_expressions, check_moments, sample_outputs, summarize_samples
from .uncertainty.statistics import check_sample_memory

__all__ = ["expand", "make_problem"]


def _system_and_problem(target, problem: Problem | None = None, fn: str = "expand",
                        arg: str = "target") -> tuple[System, Problem]:
    """``(system, problem)`` from a System (its own problem unless ``problem`` is given) or a Problem."""
    if problem is not None and not isinstance(problem, Problem):
        raise InputError("problem", f"got {fmt_value(problem)} ({type(problem).__name__}); give a Problem "
                                    "(ettcli.make_problem, ettcli.load_problem) or None")
    if isinstance(target, Problem):
        if target.system is None:
            raise InputError(arg, "this Problem has no system; make it with ettcli.make_problem(...) or pass the "
                                  "System")
        return target.system, target
    if isinstance(target, System):
        pb = problem if problem is not None else target.problem
        if pb is None:
            raise InputError(arg, "this System carries no problem; build it with build_system(case) or "
                                  "make_problem(...)")
        return target, pb
    hint = "; a case file is loaded by ettcli.load_problem(path)" if is_path(target) else ""
    raise InputError(arg, f"got {fmt_value(target)} ({type(target).__name__}); {fn} takes a Problem "
                          f"(ettcli.make_problem, ettcli.load_problem) or a System (ettcli.build_system){hint}")


def expand(target, cache: IntegratorCache | None = None, progress=None, method: str | None = None, *,
           problem: Problem | None = None) -> EttMap:
    """Compute the ETTs (event maps) or STTs (fixed-time maps) of a problem.

    Args:
        target: a :class:`~ettcli.model.problem.Problem` from :func:`ettcli.make_problem` or
            :func:`ettcli.load_problem`, or a :class:`~ettcli.model.system.System` from
            :func:`ettcli.build_system` (expanded with its own problem, or ``problem``).
        cache: an :class:`~ettcli.engine.cache.IntegratorCache` to reuse compiled integrators
            (default: none, every integrator is built).
        progress: an optional progress reporter with a ``stage(text)`` context manager.
        method: ``"directional"`` (jets along lattice directions) or ``"multivariate"``
            (variational equations in all variables at once); default: the problem's.
        problem: with a System, a problem other than its own.

    Returns:
        An :class:`~ettcli.engine.ettmap.EttMap`: the polynomial map from the deviations of the
        expansion variables to the outputs at the event (or final time).

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=2)
        >>> round(float(ettcli.expand(pb).coefficients[0, 1]), 12)  # d x(1) / d x0 = exp(-1)
        0.367879441171
    """
    if method is not None and method not in _METHODS:
        raise InputError("method", f"got {fmt_value(method)}; use one of {', '.join(_METHODS)} (or None: the "
                                   "problem's)")
    system, pb = _system_and_problem(target, problem)
    _the_cache(cache)
    if progress is not None and not callable(getattr(progress, "stage", None)):
        raise InputError("progress", f"got {fmt_value(progress)} ({type(progress).__name__}); give a reporter with "
                                     "a stage(text) context manager, or None")
    if pb.segmented is not None:
        return expand_segmented(system, cache, progress, method, problem=pb)
    return expand_single(system, cache, progress, method, problem=pb)


# --------------------------------------------------------------------------- problems from Python
_EVENT_KEYS = ("expression", "direction", "t_max")
_DIRECTIONS = ("increasing", "decreasing", "any")
_METHODS = ("directional", "multivariate")
MAX_ORDER = 12  # as a case's expansion.order


def _closest(name, choices) -> str:
    """``"; did you mean 'x'?"`` for the choice closest to a misspelled ``name`` (or "")."""
    best = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1)
    return f"; did you mean {best[0]!r}?" if best else ""


def _number(value, where: str) -> float:
    """A finite real number from ``value`` (InputError naming ``where`` otherwise)."""

    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(where, f"got {fmt_value(value)}; give a finite number")
    try:
        v = float(value)
    except OverflowError:  # an int past float's range
        v = float("inf")
    if not np.isfinite(v):
        raise InputError(where, f"got {fmt_value(value)}; give a finite number")
    return v


def _names(value, where: str, *, allow_empty: bool = False) -> list[str]:
    """A list of distinct identifier names."""

    if isinstance(value, str) or not isinstance(value, (list, tuple)) or (not value and not allow_empty):
        raise InputError(where, f"got {fmt_value(value)}; give a list of names, e.g. ['x', 'v']")
    out = []
    for i, n in enumerate(value):
        if not isinstance(n, str):
            raise InputError(f"{where}[{i}]", f"got {fmt_value(n)}; a name is a string, an identifier")
        problem = name_problem(n)  # the case loader's rule: 'pi' would be read as the constant
        if problem is not None:
            raise InputError(f"{where}[{i}]", problem)
        if n in out:
            raise InputError(f"{where}[{i}]", f"{n!r} is given twice; give each name once")
        out.append(n)
    return out


def _mapping(value, keys: list[str], where: str) -> dict:
    """A mapping with exactly the names ``keys`` (missing or unknown ones named, with a suggestion)."""

    if not isinstance(value, dict):
        raise InputError(where, f"got {fmt_value(value)}; give a mapping from {', '.join(keys)} to values")
    for k in value:
        if k not in keys:
            raise InputError(f"{where}.{k}", f"{k!r} is not one of {', '.join(keys)}{_closest(k, keys)}")
    for k in keys:
        if k not in value:
            raise InputError(f"{where}.{k}", f"missing; give a value for every one of {', '.join(keys)}")
    return dict(value)


class _PythonResolver:
    """Names in expressions given from Python: states, parameters (``hy.par``), ``t``, definitions."""

    def __init__(self, svars: dict, par_index: dict, definitions: dict):
        import heyoka as hy

        self.values = {**svars, **{n: hy.par[i] for n, i in par_index.items()}, "t": hy.time}
        self.par_index = par_index
        self.svars = svars
        self.definitions = definitions
        self.in_progress: list[str] = []
        self.known = sorted(list(svars) + list(par_index) + list(definitions) + ["t", "pi"])

    def __call__(self, name: str):
        """The heyoka value of ``name`` (definitions resolved once, cycles refused); KeyError if unknown."""
        if name in self.values:
            return self.values[name]
        if name in self.definitions:

            if name in self.in_progress:
                cycle = " -> ".join(self.in_progress[self.in_progress.index(name):] + [name])
                raise InputError("definitions", f"circular definitions: {cycle}; break the cycle")
            self.in_progress.append(name)
            self.values[name] = self.expression(self.definitions[name], f"definitions.{name}")
            self.in_progress.pop()
            return self.values[name]
        raise KeyError(name)

    def expression(self, value, where: str):
        """A heyoka expression from case-syntax text, a number, or a heyoka expression."""
        import heyoka as hy


        if isinstance(value, hy.expression):
            given = {str(hy.par[i]) for i in range(len(self.par_index))}
            for p in hy.get_params(value):
                if str(p) not in given:  # heyoka would read it as 0: there is no such parameter
                    names = ", ".join(f"{n} = heyoka.par[{i}]" for n, i in self.par_index.items()) or "none"
                    raise InputError(where, f"the heyoka expression {str(value)!r} uses the runtime parameter "
                                            f"{str(p)!r}, beyond the parameters given ({names}); give it in "
                                            "'parameters', or use the parameter's name as a variable")
            subs = {}
            for v in hy.get_variables(value):
                if v in self.svars:
                    continue
                if v in self.par_index:
                    subs[v] = hy.par[self.par_index[v]]
                elif v == "t":
                    subs[v] = hy.time
                elif v in self.definitions:
                    subs[v] = self(v)
                else:
                    raise InputError(where, f"the heyoka expression {str(value)!r} uses the variable {v!r}, which "
                                            f"is not a state, parameter or definition ({', '.join(self.known)})"
                                            f"{_closest(v, self.known)}")
            return hy.subs(value, subs) if subs else value
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise InputError(where, f"got {fmt_value(value)}; give an expression as text (e.g. '-mu*x/r**3'), "
                                    "a number or a heyoka expression")
        out = parse(value, where).evaluate(self, None, backend="heyoka")
        return out if isinstance(out, hy.expression) else hy.expression(float(out))


def make_problem(*, state, dynamics, initial_state, event, variables, order, parameters=None, definitions=None,
                 t0: float = 0.0, outputs=None, options: IntegratorOptions | None = None,
                 method: str = "directional", uncertainty=None, name: str = "python") -> Problem:
    """Build an expansion problem in Python, without a case file.

    Single-event and fixed-time problems; bang-bang controls, boundary conditions, networks
    and Hamiltonian dynamics are built from a case file (:func:`load_problem`), whose
    problems :func:`expand` takes the same way.

    Args:
        state: the state names, in order, e.g. ``["x", "y", "vx", "vy"]``.
        dynamics: ``{state: right-hand side}``; each a case-syntax text (``"-mu*x/r**3"``), a
            number, or a heyoka expression in ``heyoka.make_vars(state...)``, parameters as
            variables of their names (or ``heyoka.par[i]`` in the order of ``parameters``)
            and time as ``heyoka.time`` (or a variable ``t``).
        initial_state: ``{state: value}``, the nominal initial point.
        event: ``{"expression": g, "t_max": T, "direction": "any"}`` (an event map: the ETTs)
            or ``{"time": T}`` (a fixed final time: the STTs); ``g`` as for ``dynamics``.
        variables: the expansion variables: state names (initial values) and parameter names.
        order: the expansion order, 1 to 12.
        parameters: ``{name: value}``, the physical parameters (runtime parameters of heyoka).
        definitions: ``{name: expression}``, helper quantities the expressions may use.
        t0: the initial time.
        outputs: the map's outputs (state names and ``"t"``); default all states, and ``t``
            for an event map.
        options: :class:`~ettcli.IntegratorOptions` (default: ``IntegratorOptions()``).
        method: ``"directional"`` or ``"multivariate"`` (see :func:`ettcli.expand`).
        uncertainty: ``{variable: {"distribution": "normal", "std": s}, ...}`` as in a case
            file; stored in the ETT file for :func:`ettcli.moments` and friends.
        name: recorded as the ETT file's ``case_name``.

    Returns:
        A :class:`~ettcli.model.problem.Problem` (with its ``system``), ready for
        :func:`ettcli.expand` and :func:`ettcli.simulate`.

    Raises:
        InputError: a bad argument, named (e.g. ``make_problem: dynamics.x``) with the value
            received and the fix; nothing is integrated before all arguments are checked.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x", "v"], dynamics={"x": "v", "v": "-x"},
        ...                          initial_state={"x": 1.0, "v": 0.0},
        ...                          event={"expression": "x", "direction": "decreasing", "t_max": 3.0},
        ...                          variables=["x", "v"], order=3)
        >>> pb.outputs
        ['x', 'v', 't']
    """
    import heyoka as hy


    where = "make_problem:"

    def at(path):
        return f"{where} {path}"

    try:
        states = _names(state, "state")
        params = {} if parameters is None else parameters
        if not isinstance(params, dict):
            raise InputError("parameters", f"got {fmt_value(params)}; give a mapping {{name: value}}")
        par_names = _names(list(params), "parameters", allow_empty=True)
        for n in par_names:
            if n in states:
                raise InputError(f"parameters.{n}", f"{n!r} is also a state; rename one of them")
        par_values = [_number(params[n], f"parameters.{n}") for n in par_names]
        defs = {} if definitions is None else definitions
        if not isinstance(defs, dict):
            raise InputError("definitions", f"got {fmt_value(defs)}; give a mapping {{name: expression}}")
        for n in _names(list(defs), "definitions", allow_empty=True):
            if n in states or n in par_names:
                raise InputError(f"definitions.{n}", f"{n!r} is also a state or parameter; rename it")
        dyn = _mapping(dynamics, states, "dynamics")
        x0 = _mapping(initial_state, states, "initial_state")
        x0 = np.array([_number(x0[s], f"initial_state.{s}") for s in states], dtype=np.float64)
        t0 = _number(t0, "t0")
        if not isinstance(event, dict):
            raise InputError("event", f"got {fmt_value(event)}; give {{'expression': g, 't_max': T}} or {{'time': T}}")
        if "time" in event:
            if len(event) != 1:
                extra = sorted(k for k in event if k != "time")
                raise InputError(f"event.{extra[0]}", "a fixed-time event takes 'time' alone; drop the other keys")
            t_final = _number(event["time"], "event.time")
            if t_final == t0:
                raise InputError("event.time", f"got {t_final!r}, equal to t0; give a final time other than t0")
            is_event = False
        else:
            for k in event:
                if k not in _EVENT_KEYS:
                    raise InputError(f"event.{k}", f"{k!r} is not one of {', '.join(_EVENT_KEYS)} (or 'time' "
                                                   f"alone){_closest(k, _EVENT_KEYS + ('time',))}")
            for k in ("expression", "t_max"):
                if k not in event:
                    raise InputError(f"event.{k}", "missing; an event needs 'expression' and 't_max'")
            direction = event.get("direction", "any")
            if direction not in _DIRECTIONS:
                raise InputError("event.direction", f"got {fmt_value(direction)}; use one of {', '.join(_DIRECTIONS)}")
            t_max = _number(event["t_max"], "event.t_max")
            if not t_max > t0:  # as a case file's: events are searched forward in time
                raise InputError("event.t_max", f"must be later than t0 = {t0!r}, got {t_max!r}")
            is_event = True
        vars_ = _names(variables, "variables")
        for i, v in enumerate(vars_):
            if v not in states and v not in par_names:
                raise InputError(f"variables[{i}]", f"{v!r} is not a state or parameter ({', '.join(states + par_names)})"
                                                    f"{_closest(v, states + par_names)}")
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= int(order) <= MAX_ORDER:
            raise InputError("order", f"got {fmt_value(order)}; give an integer from 1 to {MAX_ORDER}")
        allowed = states + (["t"] if is_event else [])
        if outputs is None:
            outs = list(allowed)
        else:
            if isinstance(outputs, str) or not isinstance(outputs, (list, tuple)) or not outputs:
                raise InputError("outputs", f"got {fmt_value(outputs)}; give a list of state names (and 't')")
            outs = list(outputs)
            for i, o in enumerate(outs):
                if o not in allowed or outs.index(o) != i:
                    raise InputError(f"outputs[{i}]", f"got {fmt_value(o)}; give each of {', '.join(allowed)} at "
                                                      f"most once{_closest(o, allowed)}")
        options = IntegratorOptions() if options is None else options
        if not isinstance(options, IntegratorOptions):
            raise InputError("options", f"got {fmt_value(options)}; give ettcli.IntegratorOptions(tolerance=...)")
        if method not in _METHODS:
            raise InputError("method", f"got {fmt_value(method)}; use one of {', '.join(_METHODS)}")
        if not isinstance(name, str) or not name:
            raise InputError("name", f"got {fmt_value(name)}; give a non-empty name")
        unc = None
        if uncertainty is not None:

            unc = validate_uncertainty(uncertainty, "uncertainty")
            check_uncertainty_names(unc, vars_, "uncertainty")
        # expressions last: every structural argument is checked before anything is parsed
        svars = hy.make_vars(*states)
        svars = list(svars) if isinstance(svars, list) else [svars]
        res = _PythonResolver(dict(zip(states, svars)), {n: i for i, n in enumerate(par_names)}, defs)
        rhs = [res.expression(dyn[s], f"dynamics.{s}") for s in states]
        g, ev = None, None
        if is_event:
            g = res.expression(event["expression"], "event.expression")

            if not (hy.get_variables(g) or depends_on_time(g)):
                raise InputError("event.expression", f"{fmt_value(event['expression'])} depends on no state and not "
                                                     "on t; an event must change along the trajectory")
            text = event["expression"] if isinstance(event["expression"], str) else str(g)
            ev = Event(g, direction, t_max, at("event.expression"), text)
    except InputError as exc:  # name the function: "make_problem: dynamics.x: ..."
        def named(e):
            if e.where.startswith(where):
                return e
            return InputError(at(e.where), e.message[len(e.where) + 2:] if e.message.startswith(e.where + ": ")
                              else e.message)

        if isinstance(exc, InputErrors):
            raise InputErrors([named(e) for e in exc.errors], exc.more) from None
        raise named(exc) from None
    system = System(state_names=states, state_vars=svars, rhs=rhs, par_names=par_names,
                    par_values=np.array(par_values, dtype=np.float64), event=g, x0=x0, t0=t0, options=options)
    desc = json.dumps({"state": states, "rhs": [str(r) for r in rhs], "parameters": dict(zip(par_names, par_values)),
                       "x0": x0.tolist(), "t0": t0, "event": None if g is None else [str(g), direction, t_max],
                       "t_final": None if is_event else t_final, "variables": vars_, "order": int(order),
                       "outputs": outs}, sort_keys=True)
    pb = Problem(t0=t0, x0=x0.copy(), pars=system.par_values.copy(), variables=vars_, order=int(order),
                 outputs=outs, event=ev, t_final=None if is_event else t_final, where_dynamics=at("dynamics"),
                 method=method, uncertainty=unc,
                 provenance={"case_name": name, "case_sha256": hashlib.sha256(desc.encode()).hexdigest()},
                 origin=where, system=system)
    system.problem = pb
    return pb


# --------------------------------------------------------------------------- cases, files, statistics
def load_problem(path) -> Problem:
    """Load a case file and build its problem (the loader: YAML -> validated case -> problem).

    Args:
        path: the case YAML file (or a :class:`~ettcli.io.case.LoadedCase` from :func:`ettcli.load_case`).

    Returns:
        The case's :class:`~ettcli.model.problem.Problem`, with its ``system`` built (network
        weights read from the files the case names).

    Example:
        >>> import ettcli
        >>> pb = ettcli.load_problem("cases/kepler_sphere/case.yaml")
        >>> pb.variables, pb.order
        (['x', 'y', 'vx', 'vy'], 4)
    """

    if isinstance(path, LoadedCase):  # as train takes it
        return build_system(path).problem
    require_path(path, "path", "the case file's path (a str or a pathlib.Path)")
    return build_system(load_case(path)).problem


def _the_map(ett, where: str = "ett"):
    """``ett`` if it is a map (single or piecewise), else an InputError saying how to get one."""
    from .splitting.piecewise import PiecewiseMap

    if not isinstance(ett, (EttMap, PiecewiseMap)):
        raise InputError(where, f"got {fmt_value(ett)} ({type(ett).__name__}); give a map: ettcli.expand(problem) "
                                "or ettcli.read_ett(path)")
    return ett


def _uncertainty(ett: EttMap, uncertainty, where: str = "uncertainty") -> dict:
    """Validated distributions: ``uncertainty`` (plain mappings as in a case file, or validated)
    or else the map's own."""

    if uncertainty is None:
        if not ett.uncertainty:
            raise InputError(where, "the map carries no uncertainty; pass uncertainty={'x': {'distribution': "
                                    "'normal', 'std': 0.01}, ...}")
        return ett.uncertainty
    if isinstance(uncertainty, dict) and uncertainty and all(hasattr(v, "model_dump") for v in uncertainty.values()):
        return uncertainty
    return validate_uncertainty(uncertainty, where)


def moments(ett: EttMap, uncertainty=None, max_moment: int = 4) -> dict:
    """Exact moments of every output of ``ett`` under an input uncertainty (no sampling).

    Args:
        ett: the map (from :func:`ettcli.expand` or :func:`ettcli.read_ett`; a piecewise map
            from ``read_ett(path, piecewise=True)`` too: its moments are sums over its boxes).
        uncertainty: ``{variable: {"distribution": ..., ...}}`` as in a case file; default
            the map's own (from its problem or case). A piecewise map takes only the
            uncertainty it was split for.
        max_moment: the highest moment order, 2 to 8.

    Returns:
        A dict of arrays: ``mean`` (n_out,), ``covariance`` (n_out, n_out), ``std``,
        ``skewness``, ``kurtosis`` (NaN where undefined), ``central`` and ``raw``
        (n_out, max_moment + 1), in the order of ``ett.outputs``.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=1)
        >>> m = ettcli.moments(ettcli.expand(pb), {"x": {"distribution": "normal", "std": 0.1}})
        >>> round(float(m["std"][0]), 12)  # exp(-1) * 0.1
        0.036787944117
    """

    _the_map(ett)
    if isinstance(max_moment, bool) or not isinstance(max_moment, (int, np.integer)) or not 2 <= max_moment <= 8:
        raise InputError("max_moment", f"got {fmt_value(max_moment)}; give an integer from 2 to 8")
    if getattr(ett, "piecewise", False):  # a split map: sums over its boxes, under the uncertainty it was split for
        from .splitting.piecewise import piecewise_moments, same_uncertainty

        if uncertainty is not None:
            same_uncertainty(ett, _uncertainty(ett, uncertainty), "uncertainty")
        with np.errstate(over="ignore", invalid="ignore"):
            mom = piecewise_moments(ett.with_pinned_exact(), max_moment=int(max_moment))
        check_moments(ett, mom)
        return {k: v for k, v in mom.items() if k != "box_weights"}
    unc = _uncertainty(ett, uncertainty)
    model = input_model(unc, list(ett.variables), "uncertainty")
    with np.errstate(over="ignore", invalid="ignore"):
        mom = _moments(ett.with_pinned_exact(), ett.basis, model, max_moment=int(max_moment))
    check_moments(ett, mom)
    return dict(mom)


def _sampled(ett: EttMap, uncertainty, samples: int, seed: int):
    """The map's outputs at ``samples`` seeded draws of the inputs (arguments checked first)."""

    _the_map(ett)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise InputError("samples", f"got {fmt_value(samples)}; give a positive number of samples, e.g. 100000")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("seed", f"got {fmt_value(seed)}; give a non-negative integer")
    unc = _uncertainty(ett, uncertainty)
    if getattr(ett, "piecewise", False) and uncertainty is not None:
        # its boxes cover the domain it was split for, and no further (as moments and the CLI)
        from .splitting.piecewise import same_uncertainty

        same_uncertainty(ett, unc, "uncertainty")
    model = input_model(unc, list(ett.variables), "uncertainty")
    return sample_outputs(ett, model, int(samples), int(seed), "samples")[2]


def probabilities(ett: EttMap, conditions, uncertainty=None, *, samples: int = 1_000_000, seed: int = 0) -> list[dict]:
    """Probabilities of conditions on the outputs, sampled from the polynomial map.

    Args:
        ett: the map.
        conditions: texts such as ``"x < 0.2"`` or ``"0 < t < 5 and y > nominal.y"``
            (outputs by name, their nominal values as ``nominal.<output>``).
        uncertainty: as for :func:`moments` (normal/uniform/mvnormal: it must be sampled).
        samples: the number of samples of the inputs.
        seed: the seed of the draw.

    Returns:
        One dict per condition: ``expr``, ``p``, ``ci95`` (Clopper-Pearson 95% interval), ``samples``.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=1)
        >>> p = ettcli.probabilities(ettcli.expand(pb), ["x > nominal.x"],
        ...                          {"x": {"distribution": "normal", "std": 0.1}}, samples=10000)
        >>> 0.47 < p[0]["p"] < 0.53
        True
    """

    _the_map(ett)
    conditions = _texts(conditions, "conditions")
    check_expressions(ett, conditions, (), where=("conditions", "expressions"), indexed=True)
    values = _sampled(ett, uncertainty, samples, seed)
    return summarize_samples(ett, values, conditions, (), (), where=("conditions", "expressions"), indexed=True)[0]


def quantiles(ett: EttMap, expressions, uncertainty=None, *, levels=(0.1, 0.5, 0.9), samples: int = 1_000_000,
              seed: int = 0) -> list[dict]:
    """Quantiles of expressions of the outputs, sampled from the polynomial map.

    Args:
        ett: the map.
        expressions: texts such as ``"t"`` or ``"sqrt(vx**2 + vy**2)"``.
        uncertainty: as for :func:`probabilities`.
        levels: probabilities strictly between 0 and 1.
        samples: the number of samples; seed: the seed of the draw.

    Returns:
        One dict per expression: ``expr``, ``levels``, ``values``, ``ci95`` (exact
        order-statistic 95% intervals), ``samples``.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=1)
        >>> q = ettcli.quantiles(ettcli.expand(pb), ["x"], {"x": {"distribution": "uniform", "half_width": 0.1}},
        ...                      levels=[0.5], samples=10000)
        >>> abs(q[0]["values"][0] - 0.36788) < 0.002
        True
    """

    _the_map(ett)
    expressions = _texts(expressions, "expressions")
    if isinstance(levels, np.ndarray) and levels.ndim == 1:
        levels = levels.tolist()
    if isinstance(levels, str) or not isinstance(levels, (list, tuple)) or not levels or \
            any(isinstance(q, (bool, np.bool_)) or not isinstance(q, (int, float, np.integer, np.floating))
                or not 0.0 < q < 1.0 for q in levels):
        raise InputError("levels", f"got {fmt_value(levels)}; give probabilities strictly between 0 and 1, e.g. "
                                   "[0.1, 0.5]")
    check_expressions(ett, (), expressions, where=("conditions", "expressions"), indexed=True)
    values = _sampled(ett, uncertainty, samples, seed)
    return summarize_samples(ett, values, (), expressions, [float(q) for q in levels],
                             where=("conditions", "expressions"), indexed=True)[1]


def _texts(value, where: str) -> list[str]:
    """A non-empty list of expression texts (one text is a list of one)."""

    if isinstance(value, str):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(v, str) for v in value):
        raise InputError(where, f"got {fmt_value(value)}; give a list of expression texts, e.g. ['x < 0.2']")
    return list(value)


def simulate(problem: Problem, deviations, *, cache: IntegratorCache | None = None, batch: int = 8,
             threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo reference: integrate the full nonlinear system from displaced inputs.

    Args:
        problem: a single-event or fixed-time problem with its system (switched problems:
            use ``ett validate``).
        deviations: ``(N, m)`` deviations of ``problem.variables`` from their nominal values.
        cache, batch, threads: integrator cache, heyoka batch width, worker threads.

    Returns:
        ``(outputs, reached)``: ``(N, n_out)`` outputs at the event (NaN where missed) in the
        order of ``problem.outputs``, and ``(N,)`` booleans, True where the event was reached.

    Example:
        >>> import numpy as np, ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=1)
        >>> out, hit = ettcli.simulate(pb, np.array([[0.1]]))
        >>> round(float(out[0, 0]), 12)  # 1.1 * exp(-1)
        0.404667385289
    """

    system, pb = _system_and_problem(problem, fn="simulate", arg="problem")
    if isinstance(deviations, np.ndarray) and deviations.ndim == 2:  # before any copy of it is made
        check_sample_memory(deviations.shape[0], len(pb.outputs) + 2 * len(pb.variables) + 1, "deviations")
    if pb.segmented is not None:
        raise InputError("problem", "a switched or boundary-value problem is simulated by 'ett validate' (it "
                                    "re-solves the boundary-value problem per sample); give a single-event problem")
    d = as_deviations(deviations, list(pb.variables))
    if np.ndim(deviations) != 2:  # a 1-D row is one point for EttMap.evaluate; here the rows are samples
        raise InputError("deviations", f"got {fmt_value(deviations)}; give a finite (N, {len(pb.variables)}) array "
                                       f"of deviations of {', '.join(pb.variables)}")
    if isinstance(batch, (bool, np.bool_)) or not isinstance(batch, (int, np.integer)) or not 1 <= batch <= 64:
        raise InputError("batch", f"got {fmt_value(batch)}; give an integer from 1 to 64")
    if threads is not None and (isinstance(threads, (bool, np.bool_)) or not isinstance(threads, (int, np.integer))
                                or threads < 1):
        raise InputError("threads", f"got {fmt_value(threads)}; give a positive integer (or None: every core)")
    _the_cache(cache)
    # the outputs and the reached flags, and the integrator's batch copies of the inputs
    check_sample_memory(len(d), len(pb.outputs) + 2 * len(pb.variables) + 1, "deviations")
    return _simulate(system, pb, d, cache=cache, batch=int(batch), threads=None if threads is None else int(threads))


def _the_cache(cache) -> None:
    if cache is not None and not isinstance(cache, IntegratorCache):
        raise InputError("cache", f"got {fmt_value(cache)} ({type(cache).__name__}); give an "
                                  "ettcli.IntegratorCache(directory) or None")


def train(case, *, force: bool = False, resume: bool = False, epochs: int | None = None,
          cache: IntegratorCache | None = None) -> dict:
    """Train a case's network on its ``training:`` block (trajectory, cloning or closed_loop mode).

    Args:
        case: the case file path, or a :class:`~ettcli.io.case.LoadedCase`.
        force: overwrite existing outputs (weights, log, figure, summary).
        resume: continue from the checkpoint of an interrupted run.
        epochs: override ``training.epochs``.
        cache: an integrator cache (trajectory mode).

    Returns:
        The training summary (a JSON-able dict: mode, epochs, losses, output paths).

    Example:
        >>> import ettcli
        >>> summary = ettcli.train("cases/lv_classical/case.yaml", epochs=1, force=True)  # doctest: +SKIP
    """

    if epochs is not None and (isinstance(epochs, (bool, np.bool_)) or not isinstance(epochs, (int, np.integer))
                               or epochs < 1):
        raise InputError("epochs", f"got {fmt_value(epochs)}; give a positive integer (or None: training.epochs)")
    force, resume = require_flag(force, "force"), require_flag(resume, "resume")
    _the_cache(cache)
    if not isinstance(case, LoadedCase):
        require_path(case, "case", "the case file's path or ettcli.load_case(path)")
    loaded = case if isinstance(case, LoadedCase) else load_case(case)
    return _train(loaded, force=force, resume=resume, cache=cache,
                  epochs=None if epochs is None else int(epochs))
