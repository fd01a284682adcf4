"""The heyoka ODE system of a case: variables, runtime parameters, right-hand sides, event.

Every number that a user may change without changing the *structure* of the system is a
runtime parameter (``hy.par``): the physical parameters first (in the order of the case's
``parameters:``), then each network's weights and biases (in the order of ``networks:``).
New parameter values or new weights therefore reuse a cached integrator.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ._errors import InputError
from ._expr import parse
from ._networks import _check_layers, file_sha256, heyoka_parameters, load_weights, network_expression
from ._options import IntegratorOptions
from ._problem import Boundary, Event, Problem, Segmented, SwitchEvent

if TYPE_CHECKING:  # build_system reads a loaded case's attributes; this module imports no loader
    from ._case import LoadedCase

__all__ = ["System", "build_system"]


@dataclass
class Control:
    """A bang-bang control: a runtime parameter switched at the zeros of its switching function."""

    name: str
    par_index: int
    switching: object  # heyoka expression S
    when_positive: object  # heyoka expressions of the values (parameters only)
    when_negative: object


@dataclass
class System:
    """An ODE system as heyoka expressions, with its nominal initial point and integrator options.

    Plain data: the engine reads these fields and nothing else. ``problem`` is the expansion
    problem its source defines (a case file, or :func:`ettcli.make_problem`); ``case`` is kept
    only for the callers above the engine (the CLI, ``validate``) and is None for a system
    built in Python.

    Attributes:
        state_names, state_vars, rhs: the states, their heyoka variables and right-hand sides.
        par_names, par_values: the runtime parameters (``hy.par``): physical parameters, then
            network weights, then controls.
        event: the heyoka event function, or None.
        x0, t0: the nominal initial state and time.
        options: the :class:`~ettcli.IntegratorOptions`.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-k*x"}, parameters={"k": 2.0},
        ...                          initial_state={"x": 1.0}, event={"time": 1.0}, variables=["k"], order=1)
        >>> pb.system.par_names, pb.system.n_states
        (['k'], 1)
    """

    state_names: list[str]
    state_vars: list
    rhs: list
    par_names: list[str]
    par_values: np.ndarray
    event: object | None  # heyoka expression of the event function, or None (fixed time)
    weights_sha256: dict[str, str] = field(default_factory=dict)
    #: other data files the right-hand side is built from (a gravity field's mascon CSV): the
    #: case-file key that names the file -> SHA-256 of its bytes, for the provenance
    data_sha256: dict[str, str] = field(default_factory=dict)
    controls: dict[str, Control] = field(default_factory=dict)
    conditions: list = field(default_factory=list)  # boundary-condition residuals at the final time
    hamiltonian: object | None = None  # heyoka expression of H, when the dynamics derive from one
    resolver: object | None = None  # turns further case expressions into heyoka ones
    x0: np.ndarray | None = None  # nominal initial state, in the order of state_names
    t0: float = 0.0  # initial time
    options: IntegratorOptions = field(default_factory=IntegratorOptions)
    problem: Problem | None = None
    case: "LoadedCase | None" = None

    @property
    def n_states(self) -> int:
        """The number of states."""
        return len(self.state_names)

    @property
    def ode(self) -> list[tuple]:
        """``[(state variable, right-hand side), ...]`` as heyoka takes it."""
        return list(zip(self.state_vars, self.rhs))

    def symbol(self, name: str):
        """The heyoka symbol of a state (variable) or physical parameter (``hy.par``)."""
        import heyoka as hy

        if name in self.state_names:
            return self.state_vars[self.state_names.index(name)]
        return hy.par[self.par_names.index(name)]

    def structure_key(self, *extra) -> str:
        """Hash of everything that shapes a compiled integrator (not parameter values)."""
        import heyoka as hy

        h = hashlib.sha256()
        for part in (hy.__version__, self.state_names, [str(r) for r in self.rhs], len(self.par_values), *extra):
            h.update(repr(part).encode())
            h.update(b"\0")
        return h.hexdigest()[:32]


class _Resolver:
    """Name resolution for case expressions, with lazy definitions and networks."""

    def __init__(self, case: LoadedCase, state_vars: dict, par_index: dict, net_offsets: dict):
        import heyoka as hy

        self.case = case
        self.values = {**state_vars, **{n: hy.par[i] for n, i in par_index.items()}, "t": hy.time}
        self.net_offsets = net_offsets
        self.net_outputs: dict[str, list] = {}
        self.in_progress: list[str] = []
        c = case.model
        self.known = sorted(list(state_vars) + list(par_index) + list(c.definitions) + ["t", "pi"]) + \
            [f"{n}[0..{s.outputs - 1}]" for n, s in c.networks.items()]
        self.networks = list(c.networks)
        self.gravity = c.gravity
        self.data_sha256: dict[str, str] = {}
        if self.gravity is not None:
            self.known += list(self.gravity.acceleration) + [self.gravity.potential] * (self.gravity.potential is not None)

    def __call__(self, name: str):
        if name in self.values:
            return self.values[name]
        c = self.case.model
        if name in c.definitions:
            self._enter(name)
            expr = parse(c.definitions[name], self.case.at(f"definitions.{name}"))
            self.values[name] = self.expression(expr)
            self.in_progress.pop()
            return self.values[name]
        g = self.gravity
        if g is not None and (name in g.acceleration or name == g.potential):
            self._gravity()
            return self.values[name]
        if name in c.networks:
            raise InputError(self.case.at("networks"), f"network {name!r} is used without an index; write "
                                                      f"{name}[0] .. {name}[{c.networks[name].outputs - 1}]")
        raise KeyError(name)

    def _enter(self, name):
        if name in self.in_progress:
            cycle = " -> ".join(self.in_progress[self.in_progress.index(name):] + [name])
            raise InputError(self.case.at("definitions"), f"circular definitions: {cycle}; break the cycle")
        self.in_progress.append(name)

    def _gravity(self):
        """Define the gravity block's names (heyoka mascon sums at its position expressions)."""
        from ._gravity import load_mascons, mascon_expressions

        g = self.gravity
        self._enter("gravity")
        point = [self.expression(parse(e, self.case.at(f"gravity.position[{i}]"))) for i, e in enumerate(g.position)]
        self.in_progress.pop()
        path = self.case.resolve(g.file)
        pos, gm = load_mascons(path, self.case.at("gravity.file"))
        self.data_sha256["gravity.file"] = file_sha256(path)
        acc, U = mascon_expressions(pos, gm, point)
        self.values.update(zip(g.acceleration, acc))
        if g.potential is not None:
            self.values[g.potential] = U

    def network(self, name: str, index: int):
        c = self.case.model
        if name not in c.networks:
            raise KeyError(name)
        spec = c.networks[name]
        if not 0 <= index < spec.outputs:
            raise InputError(self.case.at(f"networks.{name}"), f"{name}[{index}] is out of range; the network has "
                                                              f"{spec.outputs} outputs ({name}[0]..{name}[{spec.outputs - 1}])")
        if name not in self.net_outputs:
            self._enter(name)
            ins = [self.expression(parse(e, self.case.at(f"networks.{name}.inputs[{i}]")))
                   for i, e in enumerate(spec.inputs)]
            self.net_outputs[name] = network_expression(spec, ins, self.net_offsets[name])
            self.in_progress.pop()
        return self.net_outputs[name][index]

    def expression(self, expr):
        import heyoka as hy

        value = expr.evaluate(self, self.network, backend="heyoka")
        return value if isinstance(value, hy.expression) else hy.expression(float(value))


def depends_on_time(expr) -> bool:
    import heyoka as hy

    return str(hy.subs(expr, {hy.time: hy.make_vars("ett_time_")})) != str(expr)


def build_system(case: LoadedCase, *, weights: dict | None = None, need_weights: bool = True) -> System:
    """Build the heyoka system of ``case``, with the problem it defines (``system.problem``).

    Args:
        case: a :class:`~ettcli._case.LoadedCase` (:func:`ettcli.load_case`).
        weights: maps network names to layer lists and overrides the files named by the case.
        need_weights: False: no weights are read and networks get zeros (only the structure
            is needed, e.g. to train it).

    Returns:
        The :class:`System`.

    Example:
        >>> import ettcli
        >>> system = ettcli.build_system(ettcli.load_case("cases/kepler_sphere/case.yaml"))
        >>> system.state_names, system.problem.order
        (['x', 'y', 'vx', 'vy'], 4)
    """
    import heyoka as hy

    c = case.model
    svars = hy.make_vars(*c.state)
    svars = list(svars) if isinstance(svars, list) else [svars]
    par_names = list(c.parameters)
    par_values = [float(v) for v in c.parameters.values()]
    offsets = {}
    wsha = {}
    for name, spec in c.networks.items():
        offsets[name] = len(par_names)
        where = case.at(f"networks.{name}.weights")
        if weights is not None and name in weights:
            layers = _check_layers(spec, weights[name], where)
        elif not need_weights:
            layers = None
        elif spec.weights is None:
            raise InputError(where, "missing: this network has no weights; train it with 'ett train' or set "
                                    "'weights: path/to/file.h5'")
        else:
            path = case.resolve(spec.weights)
            layers = load_weights(spec, path, where)
            wsha[name] = file_sha256(path)
        vals = heyoka_parameters(spec, layers) if layers is not None else np.zeros(spec.n_parameters)
        par_names += [f"{name}.{i}" for i in range(spec.n_parameters)]
        par_values += list(vals)
    par_index = {n: i for i, n in enumerate(c.parameters)}
    for n in c.controls:  # controls are runtime parameters, set per segment of a switched trajectory
        par_index[n] = len(par_names)
        par_names.append(n)
        par_values.append(0.0)
    res = _Resolver(case, dict(zip(c.state, svars)), par_index, offsets)
    hamiltonian = None
    if c.hamiltonian is not None:
        h = c.hamiltonian
        hamiltonian = res.expression(parse(h.expression, case.at("hamiltonian.expression")))
        sym = dict(zip(c.state, svars))
        rhs_map = {}
        for q, p in zip(h.coordinates, h.momenta):
            rhs_map[q] = hy.diff(hamiltonian, sym[p])
            rhs_map[p] = -hy.diff(hamiltonian, sym[q])
        rhs = [rhs_map[s] for s in c.state]
    else:
        rhs = [res.expression(parse(c.dynamics[s], case.at(f"dynamics.{s}"))) for s in c.state]
    controls = {}
    for n, ctl in c.controls.items():
        vals = []
        for key in ("when_positive", "when_negative"):
            v = res.expression(parse(getattr(ctl, key), case.at(f"controls.{n}.{key}")))
            if hy.get_variables(v) or depends_on_time(v):
                raise InputError(case.at(f"controls.{n}.{key}"), f"{getattr(ctl, key)!r} depends on states or t; "
                                                                "a bang-bang value must be a number or parameters")
            vals.append(v)
        controls[n] = Control(n, par_index[n], res.expression(parse(ctl.switching_function,
                                                                    case.at(f"controls.{n}.switching_function"))),
                              vals[0], vals[1])
    conditions = []
    if c.boundary_conditions is not None:
        conditions = [res.expression(parse(e, case.at(f"boundary_conditions.conditions[{i}]")))
                      for i, e in enumerate(c.boundary_conditions.conditions)]
    event = None
    if hasattr(c.event, "expression"):  # an event {expression, direction, t_max}
        event = res.expression(parse(c.event.expression, case.at("event.expression")))
        if not (hy.get_variables(event) or depends_on_time(event)):
            raise InputError(case.at("event.expression"), f"{c.event.expression!r} depends on no state and not on "
                                                          "t; an event must change along the trajectory")
    system = System(state_names=list(c.state), state_vars=svars, rhs=rhs, par_names=par_names,
                    par_values=np.array(par_values, dtype=np.float64), event=event, weights_sha256=wsha,
                    data_sha256=dict(res.data_sha256), controls=controls, conditions=conditions, hamiltonian=hamiltonian, resolver=res,
                    x0=np.array([c.initial_state[s] for s in c.state], dtype=np.float64), t0=float(c.t0),
                    options=IntegratorOptions.from_settings(case.settings.integrator), case=case)
    system.problem = case_problem(case, system)
    return system


def case_problem(case: LoadedCase, system: System) -> Problem:
    """The expansion problem a loaded case defines for its built ``system``.

    This is where a case's YAML-backed settings become plain values: the engine method
    (``settings.engine.jets``), the provenance (case name and hash), the uncertainty, and
    for controls or boundary conditions the :class:`~ettcli._problem.Segmented` description.
    """
    c = case.model
    ev = c.event
    event, t_final, segmented = None, None, None
    if c.controls or c.boundary_conditions is not None:
        bc = c.boundary_conditions
        boundary = None
        if bc is not None:
            free = hasattr(bc.final_time, "guess")
            boundary = Boundary(unknowns=tuple(bc.unknowns),
                                final_time=float(bc.final_time.guess if free else bc.final_time),
                                free_final_time=free, tolerance=float(bc.tolerance),
                                max_iterations=int(bc.max_iterations))
        switch = None
        if hasattr(ev, "switch"):
            switch = SwitchEvent(ev.switch, int(ev.occurrence), None if ev.t_max is None else float(ev.t_max))
        elif hasattr(ev, "time"):
            t_final = float(ev.time)
        segmented = Segmented(event=switch, boundary=boundary,
                              switching_text={n: str(k.switching_function) for n, k in c.controls.items()})
    elif hasattr(ev, "expression"):
        event = Event(system.event, ev.direction, float(ev.t_max), case.at("event.expression"), ev.expression)
    else:
        t_final = float(ev.time)
    return Problem(t0=system.t0, x0=system.x0.copy(), pars=system.par_values.copy(),
                   variables=list(c.expansion.variables), order=c.expansion.order, outputs=case.outputs,
                   event=event, t_final=t_final, where_dynamics=case.at("dynamics"),
                   method=case.settings.engine.jets, threads=case.settings.engine.threads, uncertainty=c.uncertainty,
                   provenance={"case_name": case.name, "case_sha256": case.sha256}, segmented=segmented,
                   origin=case.where, system=system)
