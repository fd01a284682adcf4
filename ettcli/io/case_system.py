"""The case loader's half of the system: a loaded case -> System and Problem."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..model.expressions import parse
from ..model.networks import (_check_layers, file_sha256, heyoka_parameters, load_weights, network_block,
                              network_expression)
from ..model.options import IntegratorOptions
from ..model.problem import Boundary, Event, Problem, Segmented, SwitchEvent
from ..model.system import Control, NetworkInputs, System, depends_on_time

if TYPE_CHECKING:
    from .case import LoadedCase


class _Resolver:
    """Name resolution for case expressions, with lazy definitions and networks."""

    def __init__(self, case: LoadedCase, state_vars: dict, par_index: dict, net_offsets: dict,
                 gravity_symbols: bool = False):
        import heyoka as hy

        self.case = case
        self.values = {**state_vars, **{n: hy.par[i] for n, i in par_index.items()}, "t": hy.time}
        self.net_offsets = net_offsets
        self.net_outputs: dict[str, list] = {}
        self.net_inputs: dict[str, list] = {}  # the input expressions of every network used
        self.in_progress: list[str] = []
        c = case.model
        self.known = sorted(list(state_vars) + list(par_index) + list(c.definitions) + ["t", "pi"]) + \
            [f"{n}[0..{s.outputs - 1}]" for n, s in c.networks.items()]
        self.networks = list(c.networks)
        self.gravity = c.gravity
        self.gravity_symbols = gravity_symbols
        #: (positions, GMs, point expressions) of the mascon field, once any expression resolved uses it
        self.gravity_field: tuple | None = None
        self.data_sha256: dict[str, str] = {}
        if self.gravity is not None:
            self.known += self.gravity.names

    def __call__(self, name: str):
        if name in self.values:
            return self.values[name]
        c = self.case.model
        if name in c.definitions:
            self._enter(name)
            outermost = len(self.in_progress) == 1
            try:
                expr = parse(c.definitions[name], self.case.at(f"definitions.{name}"))
                self.values[name] = self.expression(expr)
            except RecursionError:
                if not outermost:
                    raise  # up to the first definition of the chain
                del self.in_progress[:]
                raise InputError(self.case.at(f"definitions.{name}"), "its definitions nest too deeply to resolve "
                                                                     "(a chain of definitions each using the next, "
                                                                     "some hundreds long); write the long chain as "
                                                                     "fewer, larger expressions") from None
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
        import heyoka as hy

        from ..model.gravity import load_mascons, mascon_expressions

        g = self.gravity
        self._enter("gravity")
        point = [self.expression(parse(e, self.case.at(f"gravity.position[{i}]"))) for i, e in enumerate(g.position)]
        self.in_progress.pop()
        path = self.case.resolve(g.file)
        pos, gm = load_mascons(path, self.case.at("gravity.file"))
        self.data_sha256["gravity.file"] = file_sha256(path)
        self.gravity_field = (pos, gm, point)
        if self.gravity_symbols:  # the names stay variables (gravity_symbol): the caller differentiates through them
            self.values.update((n, hy.expression(gravity_symbol(n))) for n in g.names)
            return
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
            self.net_inputs[name] = ins
            self.in_progress.pop()
        return self.net_outputs[name][index]

    def expression(self, expr):
        import heyoka as hy

        value = expr.evaluate(self, self.network, backend="heyoka")
        return value if isinstance(value, hy.expression) else hy.expression(float(value))


def gravity_symbol(name: str) -> str:
    """The heyoka variable that stands for the gravity name ``name`` in a system built with
    ``gravity_symbols=True`` (a dot: no case name can be it)."""
    return f"gravity.{name}"


def build_system(case: LoadedCase, *, weights: dict | None = None, need_weights: bool = True,
                 gravity_symbols: bool = False) -> System:
    """Build the heyoka system of ``case``, with the problem it defines (``system.problem``).

    Args:
        case: a :class:`~ettcli.io.case.LoadedCase` (:func:`ettcli.load_case`).
        weights: maps network names to layer lists and overrides the files named by the case.
        need_weights: False: no weights are read and networks get zeros (only the structure
            is needed, e.g. to train it).
        gravity_symbols: True: the gravity block's names stay the variables
            :func:`gravity_symbol` in every expression, and ``system.resolver.gravity_field``
            holds the field, for a caller that differentiates through the field in closed
            form (BGOE's costate equations). Such a system is not for integration.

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
    res = _Resolver(case, dict(zip(c.state, svars)), par_index, offsets, gravity_symbols)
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
    net_inputs = [NetworkInputs(n, list(c.networks[n].inputs), res.net_inputs[n],
                                [tuple(map(float, b)) for b in c.networks[n].input_bounds])
                  for n in c.networks if n in res.net_inputs and c.networks[n].input_bounds is not None]
    system = System(state_names=list(c.state), state_vars=svars, rhs=rhs, par_names=par_names,
                    par_values=np.array(par_values, dtype=np.float64), event=event, weights_sha256=wsha,
                    data_sha256=dict(res.data_sha256), controls=controls, conditions=conditions, hamiltonian=hamiltonian, resolver=res,
                    x0=np.array([c.initial_state[s] for s in c.state], dtype=np.float64), t0=float(c.t0),
                    options=IntegratorOptions.from_settings(case.settings.integrator), case=case,
                    network_inputs=net_inputs,
                    networks=[network_block(n, c.networks[n], res.net_inputs[n], res.net_outputs[n], offsets[n])
                              for n in c.networks if n in res.net_outputs])
    system.problem = case_problem(case, system)
    return system


def case_problem(case: LoadedCase, system: System) -> Problem:
    """The expansion problem a loaded case defines for its built ``system``.

    This is where a case's YAML-backed settings become plain values: the engine method
    (``settings.engine.jets``), the provenance (case name and hash), the uncertainty, and
    for controls or boundary conditions the :class:`~ettcli.model.problem.Segmented` description.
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
                   method=case.settings.engine.jets, threads=case.settings.engine.threads,
                   jet_integrator=case.settings.engine.jet_integrator, uncertainty=c.uncertainty,
                   provenance={"case_name": case.name, "case_sha256": case.sha256}, segmented=segmented,
                   origin=case.where, system=system)
