"""The API-level entry points above the engine: the one dispatch between the engines.

:func:`expand` takes a built system (its ``problem``) or a :class:`~ettcli._problem.Problem`
and chooses the engine: the single-event / fixed-time engine (:mod:`ettcli._expansion`) or
the segmented one for switched and boundary-value trajectories (:mod:`ettcli._segments`).
"""

from __future__ import annotations

from ._cache import IntegratorCache
from ._ettmap import EttMap
from ._expansion import expand as expand_single
from ._problem import Problem
from ._segments import expand_segmented
from ._system import System

__all__ = ["expand"]


def _system_and_problem(target, problem: Problem | None = None) -> tuple[System, Problem]:
    """``(system, problem)`` from a System (its own problem unless ``problem`` is given) or a Problem."""
    if isinstance(target, Problem):
        if target.system is None:
            raise TypeError("this Problem has no system; make it with ettcli.make_problem(...) or pass the System")
        return target.system, target
    if isinstance(target, System):
        pb = problem if problem is not None else target.problem
        if pb is None:
            raise TypeError("this System carries no problem; build it with build_system(case) or make_problem(...)")
        return target, pb
    raise TypeError(f"expand takes a Problem (ettcli.make_problem, ettcli.load_problem) or a System "
                    f"(ettcli.build_system), got {type(target).__name__}")


def expand(target, cache: IntegratorCache | None = None, progress=None, method: str | None = None, *,
           problem: Problem | None = None) -> EttMap:
    """Compute the ETTs (event maps) or STTs (fixed-time maps) of a problem.

    Args:
        target: a :class:`~ettcli._problem.Problem` from :func:`ettcli.make_problem` or
            :func:`ettcli.load_problem`, or a :class:`~ettcli._system.System` from
            :func:`ettcli.build_system` (expanded with its own problem, or ``problem``).
        cache: an :class:`~ettcli._cache.IntegratorCache` to reuse compiled integrators
            (default: none, every integrator is built).
        progress: an optional progress reporter with a ``stage(text)`` context manager.
        method: ``"directional"`` (jets along lattice directions) or ``"multivariate"``
            (variational equations in all variables at once); default: the problem's.
        problem: with a System, a problem other than its own.

    Returns:
        An :class:`~ettcli._ettmap.EttMap`: the polynomial map from the deviations of the
        expansion variables to the outputs at the event (or final time).

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=2)
        >>> round(float(ettcli.expand(pb).coefficients[0, 1]), 12)  # d x(1) / d x0 = exp(-1)
        0.367879441171
    """
    system, pb = _system_and_problem(target, problem)
    if pb.segmented is not None:
        return expand_segmented(system, cache, progress, method, problem=pb)
    return expand_single(system, cache, progress, method, problem=pb)
