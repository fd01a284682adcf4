"""One expansion problem: from ``(t0, x0, pars)`` along a system's ODE to an event or a time.

A problem is a plain object: it names the expansion variables, the order, the outputs, the
event (or final time), the engine method, the provenance to record and, for a switched or
boundary-value trajectory, its :class:`Segmented` description. The case loader
(:func:`ettcli.model.system.build_system`) makes one from a case file and attaches it to the
system (``system.problem``); :func:`ettcli.make_problem` makes one from Python. The engine
(:mod:`ettcli.engine.expansion`, :mod:`ettcli.engine.segments`) only sees problems and systems.

Error locations are neutral paths (``event.expression``, ``dynamics``); a problem made from a
case prefixes them with the case file (``origin``), so errors name the YAML path.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Event", "Problem", "Boundary", "SwitchEvent", "Segmented", "problem_from_case"]


@dataclass
class Event:
    """A terminal event ``g(x, p, t) = 0`` crossed in ``direction`` before ``t_max``.

    Attributes:
        expression: the heyoka expression of ``g``.
        direction: ``"increasing"``, ``"decreasing"`` or ``"any"``.
        t_max: the latest time to look for the crossing.
        where, text: the location and the user's text, for error messages.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "1"}, initial_state={"x": 0.0},
        ...                          event={"expression": "x - 1", "t_max": 2.0}, variables=["x"], order=1)
        >>> pb.event.direction, pb.event.text
        ('any', 'x - 1')
    """

    expression: object  # heyoka expression
    direction: str  # increasing | decreasing | any
    t_max: float
    where: str = "event.expression"  # the location errors name (a YAML path, or the argument)
    text: str = ""  # the user's text, echoed in errors


@dataclass(frozen=True)
class Boundary:
    """Boundary conditions at the final time: initial values ``unknowns`` (and the final time,
    when ``free_final_time``) fixed by the system's ``conditions`` residuals, by shooting."""

    unknowns: tuple = ()
    final_time: float = 0.0  # the final time, or its guess when free
    free_final_time: bool = False
    tolerance: float = 1e-12
    max_iterations: int = 50


@dataclass(frozen=True)
class SwitchEvent:
    """The event of a switched trajectory: the ``occurrence``-th switch of control ``control``."""

    control: str
    occurrence: int = 1
    t_max: float | None = None


@dataclass
class Segmented:
    """What a trajectory with bang-bang controls and/or boundary conditions needs beyond a problem.

    ``event`` is the switch that ends it (None: the problem's ``t_final``);
    ``switching_text`` echoes each control's switching function in errors.
    """

    event: SwitchEvent | None = None
    boundary: Boundary | None = None
    switching_text: dict = field(default_factory=dict)


@dataclass
class Problem:
    """An expansion problem for a :class:`~ettcli.model.system.System` (see the module docstring).

    Make one with :func:`ettcli.make_problem` (Python) or :func:`ettcli.load_problem` (a case
    file); expand it with :func:`ettcli.expand`.

    Attributes:
        t0, x0, pars: the nominal initial time, state and runtime parameters.
        variables: the expansion variables (state or parameter names); order: the degree.
        outputs: the map's outputs (state names and ``"t"``).
        event: the :class:`Event`, or None with ``t_final`` (a fixed final time).
        method: ``"directional"`` or ``"multivariate"``; threads: the directional engine's threads (None: all cores).
        jet_integrator: how the directional engine integrates its jets: ``"extrapolation"``
            (all directions at once, :mod:`ettcli.engine.extrapolation`) or ``"taylor"`` (heyoka's batches).
        uncertainty: validated input distributions (stored in the ETT file), or None.
        provenance: ``case_name`` and ``case_sha256``, recorded in the ETT file.
        segmented: the :class:`Segmented` description of a switched / boundary-value problem.
        origin: the prefix of its error locations; system: its System.

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 2.0}, variables=["x"], order=3)
        >>> pb.is_event, pb.t_final, pb.outputs
        (False, 2.0, ['x'])
    """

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
    method: str = "directional"  # how the flow's expansion is computed: directional | multivariate
    threads: int | None = None  # threads for the directional batches (None: all cores; same bits for any)
    jet_integrator: str = "extrapolation"  # the directional jets' integrator: extrapolation | taylor
    uncertainty: dict | None = None  # validated distributions, stored in the ETT file
    provenance: dict = field(default_factory=dict)  # case_name, case_sha256: recorded in the ETT file
    segmented: Segmented | None = None  # switched / boundary-value trajectories
    origin: str = ""  # prefix of error locations (the case file, e.g. "case.yaml:")
    system: object | None = field(default=None, repr=False, compare=False)  # its System (make_problem, build_system)

    @property
    def is_event(self) -> bool:
        """True for an event map (ETTs), False for a fixed final time (STTs)."""
        if self.segmented is not None:
            return self.segmented.event is not None
        return self.event is not None

    def at(self, path: str) -> str:
        """The error location of ``path`` (a neutral dotted path such as ``event.t_max``)."""
        return f"{self.origin} {path}" if self.origin else path

    def nominal_inputs(self, system) -> np.ndarray:
        """The nominal values of the expansion variables (initial states or parameters)."""
        return np.array([self.x0[system.state_names.index(v)] if v in system.state_names
                         else self.pars[system.par_names.index(v)] for v in self.variables], dtype=np.float64)


def problem_from_case(system) -> Problem:
    """The problem a plain case (no controls, no boundary conditions) defines: a copy of the
    one the case loader attached to ``system`` (``system.problem``)."""
    if system.problem is None:
        raise ValueError("this system carries no problem; build it with build_system(case) or make_problem(...)")
    pb = system.problem
    return dataclasses.replace(pb, x0=np.array(pb.x0, dtype=np.float64), pars=np.array(pb.pars, dtype=np.float64),
                               variables=list(pb.variables), outputs=list(pb.outputs), extra=dict(pb.extra))
