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

from .options import IntegratorOptions
from .problem import Problem

if TYPE_CHECKING:
    from ..io.case import LoadedCase

__all__ = ["NetworkBlock", "NetworkInputs", "System", "depends_on_time", "expression_digest"]


@dataclass
class Control:
    """A bang-bang control: a runtime parameter switched at the zeros of its switching function."""

    name: str
    par_index: int
    switching: object  # heyoka expression S
    when_positive: object  # heyoka expressions of the values (parameters only)
    when_negative: object


@dataclass
class NetworkInputs:
    """A network's inputs as heyoka expressions, with the ``[min, max]`` each was normalised over
    (``input_bounds``: by convention its training data's range)."""

    name: str
    labels: list[str]  # the inputs as written (e.g. the case's expressions)
    expressions: list
    bounds: list[tuple[float, float]]


@dataclass
class NetworkBlock:
    """A feed-forward network in the right-hand side, as the engine may evaluate it by matrix
    products (:mod:`ettcli.engine.network_blocks`) instead of through its expressions.

    ``outputs[i] = L(act(... act(W_1 z + b_1) ...))[i]`` with ``z = scale * inputs + shift``
    (``scale``/``shift`` None: ``z = inputs``), ``act`` the hidden layers' activation, the last
    layer linear, and the weights and biases the runtime parameters ``par[par_offset:par_offset +
    n_parameters]``: every layer's weights (row-major, ``shapes[l] = (outputs, inputs)``, as
    heyoka's ``ffnn`` reads them), then every layer's biases. ``outputs`` are the heyoka
    expressions of the network's outputs as they appear in the right-hand side.
    """

    name: str
    inputs: list  # heyoka expressions, before the scaling
    scale: np.ndarray | None
    shift: np.ndarray | None
    shapes: list[tuple[int, int]]
    activation: str
    par_offset: int
    outputs: list

    @property
    def n_parameters(self) -> int:
        """The weights and biases, ``sum(out * in + out)``."""
        return sum(o * i + o for o, i in self.shapes)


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
    #: the networks (with input_bounds) the right-hand side or the event uses: their inputs are
    #: checked against the bounds along the nominal trajectory (a warning, not an error)
    network_inputs: list[NetworkInputs] = field(default_factory=list)
    #: the networks the right-hand side or the event uses, as layers (:class:`NetworkBlock`)
    networks: list[NetworkBlock] = field(default_factory=list)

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
        for part in (hy.__version__, self.state_names, self.rhs_digest(), len(self.par_values), *extra):
            h.update(repr(part).encode())
            h.update(b"\0")
        return h.hexdigest()[:32]

    def rhs_digest(self) -> str:
        """:func:`expression_digest` of the right-hand sides, computed once while they are the same
        objects (22 ms for the 2,500-parameter siren_lander3d)."""
        memo = self.__dict__.get("_rhs_digest")
        if memo is not None and len(memo[0]) == len(self.rhs) and all(a is b for a, b in zip(memo[0], self.rhs)):
            return memo[1]
        digest = expression_digest(self.rhs)
        self.__dict__["_rhs_digest"] = (list(self.rhs), digest)  # the references keep the ids from reuse
        return digest


def expression_digest(exprs) -> str:
    """SHA-256 of heyoka expressions' complete serialisation, for cache keys. Not ``str()``: heyoka
    abbreviates a long expression's text (``...`` after ~1,000 characters), so two right-hand
    sides that differ past that point printed the same, and shared a compiled integrator. Equal
    bytes mean equal expression trees; the same tree built another way (other shared
    subexpressions) may serialise otherwise, which can only cost a cache miss."""
    import pickle

    h = hashlib.sha256()
    for e in exprs:
        h.update(pickle.dumps(e, protocol=4))
        h.update(b"\0")
    return h.hexdigest()


def depends_on_time(expr) -> bool:
    """Whether ``expr`` contains heyoka's time (by structural comparison: an abbreviated ``str()``
    would miss it in a long expression)."""
    import heyoka as hy

    return not bool(hy.subs(expr, {hy.time: hy.make_vars("ett_time_")}) == expr)


