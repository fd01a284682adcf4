"""Monitor flights: a network under training scored on flights of the full system.

The network is put into the case's heyoka system and the flights are integrated to the event as
``ett validate`` integrates them (:func:`ettcli.montecarlo.simulate.simulate`), so the network a
mode keeps is chosen on the same dynamics the maps and the Monte Carlo later fly, not on the
mode's own (torch, or fixed-step) flights.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..model.expressions import parse


class Names(dict):
    """Values by name for an expression of the outputs (``known`` lists them in errors)."""

    @property
    def known(self):
        return sorted(self)


def monitor_outcomes(system, deviations: np.ndarray, stops=()):
    """``(outputs, reached)``: the case's outputs at the event (:class:`Names` of columns, NaN
    where missed) and which of the flights from ``deviations`` (rows of the expansion variables'
    deviations) reached it, in ``system`` (the case built with the network's weights under
    training). ``stops``: parsed expressions of the states; a flight that crosses a zero of one
    first is stopped (missed)."""
    from ..montecarlo.simulate import simulate

    vals, hit = simulate(system, system.problem, deviations,  # its problem: the parameters with these weights
                         stops=[system.resolver.expression(e) for e in stops])
    return Names({n: vals[:, i] for i, n in enumerate(system.problem.outputs)}), hit


def selection_score(monitor: dict) -> float:
    """What a mode keeps a network by: the fraction of monitor flights that succeeded less the
    fraction that missed (or stopped short of) the event."""
    return monitor["success"] - monitor["missed"] / monitor["flights"]


def success_mask(success, cols: Names, hit: np.ndarray) -> np.ndarray:
    """Where the condition ``success`` (a parsed expression of the outputs) holds on a flight that
    reached the event."""
    with np.errstate(all="ignore"):  # a miss's outputs are NaN: not a success
        return np.asarray(success.evaluate(cols.__getitem__, backend="numpy"), dtype=bool) & hit


def checked_expression(text: str, key: str, allowed: list[str], what: str, condition: bool = False):
    """``text`` (a training key's expression: a success condition, a stop event) parsed (a
    condition with ``condition``), with no network and only ``allowed`` names; an InputError
    naming ``key`` otherwise."""
    e = parse(text, key, logic=condition)
    if condition and not e.is_condition:
        raise InputError(key, f"{text!r} is not a condition; write a comparison such as '{allowed[0]} < 1'")
    if e.networks:
        raise InputError(key, f"uses a network; write an expression of the names it may use ({', '.join(allowed)})")
    for name in sorted(e.names - {"pi"}):
        if name not in allowed:
            raise InputError(key, f"{name!r} is not {what}; use {', '.join(allowed)}")
    return e
