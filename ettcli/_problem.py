"""One expansion problem: from ``(t0, x0, pars)`` along a system's ODE to an event or a time.

A case defines one problem (:func:`problem_from_case`); a case with switching controls or
boundary conditions defines a sequence of them, one per segment of its trajectory
(:mod:`ettcli._segments`). The engine (:mod:`ettcli._expansion`) only sees problems.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Event", "Problem", "problem_from_case"]


@dataclass
class Event:
    """A terminal event ``g(x, p, t) = 0`` crossed in ``direction`` before ``t_max``."""

    expression: object  # heyoka expression
    direction: str  # increasing | decreasing | any
    t_max: float
    where: str = "event.expression"  # the YAML path (or flag) errors name
    text: str = ""  # the user's text, echoed in errors


@dataclass
class Problem:
    t0: float
    x0: np.ndarray
    pars: np.ndarray
    variables: list[str]  # expansion variables: state or parameter names of the system
    order: int
    outputs: list[str]  # state names, or "t"
    event: Event | None = None
    t_final: float | None = None  # for fixed-time maps (STTs)
    where_dynamics: str = "dynamics"
    extra: dict = field(default_factory=dict)

    @property
    def is_event(self) -> bool:
        return self.event is not None

    def nominal_inputs(self, system) -> np.ndarray:
        return np.array([self.x0[system.state_names.index(v)] if v in system.state_names
                         else self.pars[system.par_names.index(v)] for v in self.variables], dtype=np.float64)


def problem_from_case(system) -> Problem:
    """The problem a plain case (no controls, no boundary conditions) defines."""
    case = system.case
    c = case.model
    names = list(c.expansion.variables)
    event = None
    t_final = None
    if c.is_event:
        event = Event(system.event, c.event.direction, float(c.event.t_max), case.at("event.expression"),
                      c.event.expression)
    else:
        t_final = float(c.event.time)
    return Problem(t0=system.t0, x0=system.x0, pars=system.par_values.copy(), variables=names,
                   order=c.expansion.order, outputs=case.outputs, event=event, t_final=t_final,
                   where_dynamics=case.at("dynamics"))
