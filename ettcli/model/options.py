"""Integrator options: how the engine integrates, as one small frozen value.

The engine (:mod:`ettcli.engine.expansion`, :mod:`ettcli.engine.integrators`, ...) reads these and
nothing else about the integration; the case loader fills them from
``settings.integrator`` and a Python user passes them to :func:`ettcli.make_problem`.
Their defaults are those of ``configs/defaults.yaml`` (``tests/test_architecture.py``
checks that the two agree).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, fmt_value

__all__ = ["IntegratorOptions"]


@dataclass(frozen=True)
class IntegratorOptions:
    """Options of every heyoka integrator the engine builds.

    Args:
        tolerance: heyoka's relative and absolute tolerance, in (0, 1); default machine
            epsilon (heyoka's own default).
        compact_mode: build the integrators in heyoka's compact mode (keeps the JIT
            compilation of large variational systems tractable).
        high_accuracy: heyoka's high-accuracy mode (slower, for long integrations).

    Example:
        >>> from ettcli import IntegratorOptions
        >>> IntegratorOptions(tolerance=1e-14).kwargs()["tol"]
        1e-14
    """

    tolerance: float = float(np.finfo(float).eps)
    compact_mode: bool = True
    high_accuracy: bool = False

    def __post_init__(self):
        """Refuse a tolerance outside (0, 1) and non-boolean switches, naming the option."""
        tol = self.tolerance
        try:
            ok = not isinstance(tol, (bool, np.bool_)) and isinstance(tol, (int, float, np.integer, np.floating)) \
                and 0.0 < float(tol) < 1.0
        except OverflowError:  # an int past float's range
            ok = False
        if not ok:
            raise InputError("integrator.tolerance", f"got {fmt_value(tol)}; give a number in (0, 1), e.g. 1e-15")
        for name in ("compact_mode", "high_accuracy"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"integrator.{name}", f"got {getattr(self, name)!r}; give true or false")
        object.__setattr__(self, "tolerance", float(tol))

    def key(self) -> tuple:
        """The part of an integrator's cache key these options make."""
        return (self.tolerance, self.compact_mode, self.high_accuracy)

    def kwargs(self, tol: float | None = None) -> dict:
        """Keyword arguments of ``heyoka.taylor_adaptive``; ``tol`` overrides the tolerance."""
        return {"tol": self.tolerance if tol is None else tol, "compact_mode": self.compact_mode,
                "high_accuracy": self.high_accuracy}

    @classmethod
    def from_settings(cls, settings) -> "IntegratorOptions":
        """From any object with ``tolerance``, ``compact_mode`` and ``high_accuracy`` attributes
        (a case's ``settings.integrator``)."""
        return cls(float(settings.tolerance), bool(settings.compact_mode), bool(settings.high_accuracy))
