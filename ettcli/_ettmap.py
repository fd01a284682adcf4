"""The Event Transition Tensors of a case, in memory: a truncated polynomial map.

``F(nominal_inputs + d) ~ sum_a coefficients[:, a] * prod(d ** exponents[a])`` for the
outputs at the event (or at a fixed time). The coefficients are Taylor coefficients
``d^a F / a!`` over the graded basis of :mod:`ettcli._polynomial`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._polynomial import Basis, basis

__all__ = ["EttMap"]


@dataclass
class EttMap:
    kind: str  # "event" or "time"
    order: int
    variables: list[str]
    outputs: list[str]
    nominal_inputs: np.ndarray
    nominal_outputs: np.ndarray
    coefficients: np.ndarray  # (n_out, n_terms)
    uncertainty: dict | None = None  # validated distributions, JSON-able via model_dump
    attrs: dict = field(default_factory=dict)  # provenance and case metadata

    @property
    def basis(self) -> Basis:
        return basis(len(self.variables), self.order)

    @property
    def exponents(self) -> np.ndarray:
        return self.basis.exponents

    def evaluate(self, deviations: np.ndarray) -> np.ndarray:
        """Outputs at ``nominal_inputs + deviations``; ``deviations`` is ``(N, n_vars)``."""
        return self.basis.evaluate(self.coefficients, np.atleast_2d(deviations))

    def output_index(self, name: str) -> int:
        return self.outputs.index(name)

    def truncated(self, order: int) -> "EttMap":
        """The same map truncated at a lower ``order``."""
        if order > self.order:
            raise ValueError(f"cannot raise the order of a map from {self.order} to {order}")
        coeffs = self.basis.truncate_to(self.coefficients, basis(len(self.variables), order))
        return EttMap(self.kind, order, list(self.variables), list(self.outputs), self.nominal_inputs.copy(),
                      self.nominal_outputs.copy(), coeffs, self.uncertainty, dict(self.attrs))

    def jacobian(self) -> np.ndarray:
        """First-order ETTs, ``(n_out, n_vars)``."""
        return self.coefficients[:, 1 : 1 + len(self.variables)].copy()
