"""A case's ODE system written in torch: the closed loop that closed-loop training flies.

The same parsed expressions that :func:`ettcli.io.case_system.build_system` turns into heyoka
expressions are evaluated here with the ``"torch"`` backend of
:mod:`ettcli.model.expressions` on a batch of states (rows are flights), so that the flight is
differentiable in the network's weights. Definitions are evaluated lazily and once per
evaluation point; each network once per point, by its torch twin
(:class:`~ettcli.training.torchnet.TorchNetwork`).

What has no torch form here is refused, naming the case key: a gravity block (mascon sums),
bang-bang controls, boundary conditions, dynamics from a Hamiltonian, and events on a switch.
:func:`check_against_heyoka` compares the right-hand side with heyoka's compiled one of the same
case; training refuses to start when they differ.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..model.expressions import parse

__all__ = ["TorchSystem", "check_against_heyoka", "RHS_AGREEMENT"]

#: The largest difference allowed between the torch and heyoka right-hand sides, relative to
#: each component's largest magnitude over the states compared. The two evaluate the same
#: expressions in double precision, in different orders of operations: a few ulps of the
#: largest term (the drone: 8e-15, tests/test_closed_loop.py); 1e-10 leaves room for
#: cancellation inside a component while catching any real difference of the equations.
RHS_AGREEMENT = 1e-10


class _Point:
    """Name resolution at one evaluation point: states ``s`` (n, n_states), time ``t``, and
    parameters (floats, or (n,) tensors for parameters that vary per flight)."""

    def __init__(self, sys: "TorchSystem", s, t, pars: dict):
        self.sys, self.s, self.t = sys, s, t
        self.values: dict = dict(pars)
        self.values.update({n: s[:, i] for i, n in enumerate(sys.state_names)})
        self.values["t"] = t
        self.net_out: dict = {}
        self.net_in: dict = {}  # each network's input tensor (n, n_inputs), once evaluated
        self.known = sys.known

    def __call__(self, name: str):
        if name in self.values:
            return self.values[name]
        expr = self.sys.definitions.get(name)
        if expr is None:
            raise KeyError(name)
        self.values[name] = v = self.eval(expr)
        return v

    def network(self, name: str, index: int):
        if name not in self.sys.networks:
            raise KeyError(name)
        n_out = self.sys.n_outputs[name]
        if not 0 <= index < n_out:
            raise InputError(self.sys.where_networks[name], f"{name}[{index}] is out of range; the network has "
                                                            f"{n_out} outputs ({name}[0]..{name}[{n_out - 1}])")
        if name not in self.net_out:
            import torch

            n = len(self.s)
            cols = [self.eval(e) for e in self.sys.net_inputs[name]]
            z = torch.stack([c if isinstance(c, torch.Tensor) and c.ndim else
                             torch.full((n,), float(c), dtype=self.s.dtype) for c in cols], 1)
            self.net_in[name] = z
            self.net_out[name] = self.sys.networks[name](z)
        return self.net_out[name][:, index]

    def eval(self, expr):
        return expr.evaluate(self, self.network, backend="torch")

    def column(self, expr):
        """``expr`` as an (n,) tensor (a constant is broadcast)."""
        import torch

        v = self.eval(expr)
        if isinstance(v, torch.Tensor) and v.ndim:
            return v
        return torch.full((len(self.s),), float(v), dtype=self.s.dtype)


class TorchSystem:
    """The torch form of a loaded case's dynamics, with its networks as torch modules.

    Args:
        case: a :class:`~ettcli.io.case.LoadedCase`.
        networks: every network the case uses, name -> torch module (outputs (n, n_outputs) of
            inputs (n, n_inputs)).
        par_values: the physical parameters' values by name (default: the case's).
        what: the name of the caller, for the refusals' messages.
    """

    def __init__(self, case, networks: dict, par_values: dict | None = None, what: str = "closed-loop training"):
        c = case.model
        for key, present in (("gravity", c.gravity is not None), ("controls", bool(c.controls)),
                             ("boundary_conditions", c.boundary_conditions is not None),
                             ("hamiltonian", c.hamiltonian is not None)):
            if present:
                raise InputError(case.at(key), f"{what} flies the case's dynamics written in torch, and a "
                                               f"'{key}' block has no torch form in ett; train this case's network "
                                               "in cloning mode")
        if hasattr(c.event, "switch"):
            raise InputError(case.at("event.switch"), f"{what} ends a flight at an event expression or a fixed "
                                                      "time; an event on a control's switch has no torch form")
        self.state_names = list(c.state)
        self.pars = {n: float(v) for n, v in c.parameters.items()}
        if par_values:
            self.pars.update(par_values)
        self.definitions = {n: parse(t, case.at(f"definitions.{n}")) for n, t in c.definitions.items()}
        self.dynamics = [parse(c.dynamics[s], case.at(f"dynamics.{s}")) for s in c.state]
        self.networks = networks
        self.net_inputs = {n: [parse(e, case.at(f"networks.{n}.inputs[{i}]")) for i, e in enumerate(spec.inputs)]
                           for n, spec in c.networks.items()}
        self.n_outputs = {n: spec.outputs for n, spec in c.networks.items()}
        self.where_networks = {n: case.at(f"networks.{n}") for n in c.networks}
        self.event = parse(c.event.expression, case.at("event.expression")) if hasattr(c.event, "expression") else None
        self.direction = getattr(c.event, "direction", None)
        self.known = sorted(list(c.state) + list(c.parameters) + list(c.definitions) + ["t", "pi"])

    def at(self, s, t, pars: dict | None = None) -> _Point:
        """The evaluation point of states ``s`` at time ``t`` (``pars``: per-flight parameter
        tensors overriding the case's values)."""
        p = dict(self.pars)
        if pars:
            p.update(pars)
        return _Point(self, s, t, p)

    def rhs(self, point: _Point):
        """The right-hand side at ``point``: (n, n_states)."""
        import torch

        return torch.stack([point.column(e) for e in self.dynamics], 1)


def check_against_heyoka(tsys: TorchSystem, system, states: np.ndarray, t: float = 0.0) -> float:
    """The largest difference of ``tsys``'s right-hand side from heyoka's compiled one of ``system``
    (:class:`~ettcli.model.system.System`, the same case and weights) at ``states`` (n, n_states),
    relative to each component's largest magnitude there."""
    import heyoka as hy
    import torch

    cf = hy.cfunc(system.rhs, system.state_vars)
    n = len(states)
    pars = np.repeat(system.par_values[: cf.nparams, None], n, 1)  # the parameters up to the last one used
    ref = cf(np.ascontiguousarray(states.T), pars=pars, time=np.full(n, float(t))).T
    with torch.no_grad():
        got = tsys.rhs(tsys.at(torch.tensor(states, dtype=torch.float64), float(t))).numpy()
    scale = np.abs(ref).max(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    return float(np.max(np.abs(got - ref) / scale))
