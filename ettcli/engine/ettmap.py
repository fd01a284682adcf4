"""The Event Transition Tensors of a case, in memory: a truncated polynomial map.

``F(nominal_inputs + d) ~ sum_a coefficients[:, a] * prod(d ** exponents[a])`` for the
outputs at the event (or at a fixed time). The coefficients are Taylor coefficients
``d^a F / a!`` over the graded basis of :mod:`ettcli.algebra.polynomial`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: From this many points on, evaluation compiles the polynomial with heyoka (``cfunc``,
#: ~0.2 s for 6 variables at order 4) and runs ~13x faster than the numpy recurrence
#: (bench/evaluate.py: 0.05 s instead of 0.6 s per 1e6 samples on one core).
COMPILE_FROM = 100_000
#: Fallback test of a pinned output in a file without ``pinned_outputs`` (see EttMap.pinned):
#: the event pins a coordinate exactly, so its degree >= 1 coefficients are rounding of the
#: inversion, ~1e-17 relative (1e-13 or so after the directional recovery); a real
#: dependence below 1e-12 relative changes the value by less than its 12th digit.
PINNED_RTOL = 1e-12

import numpy as np

from ..algebra.polynomial import Basis, basis

__all__ = ["EttMap", "as_deviations"]


def as_deviations(value, variables: list[str], where: str = "deviations") -> np.ndarray:
    """``value`` as a finite float64 ``(N, len(variables))`` array (one row from a 1-D sequence of
    that length), or an InputError naming ``where``, echoing the value and saying the shape."""
    from ..errors import InputError, fmt_value

    n = len(variables)
    fix = f"give a finite (N, {n}) array of deviations of {', '.join(variables)}"
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise InputError(where, f"got {fmt_value(value)}; {fix}")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):  # ragged rows
        raise InputError(where, f"got {fmt_value(value)}, not an array (rows of different lengths?); {fix}") from None
    if arr.dtype.kind == "O":  # numbers of other kinds (Fraction, Decimal): as floats if they convert
        try:
            arr = np.asarray(arr, dtype=np.float64)
        except (ValueError, TypeError):
            raise InputError(where, f"got {fmt_value(value)}, not numbers; {fix}") from None
    if arr.dtype.kind not in "iuf":
        raise InputError(where, f"got an array of {arr.dtype} ({fmt_value(value)}); {fix}")
    d = np.asarray(arr, dtype=np.float64)
    if d.ndim == 0 and n == 1:  # one point of a one-variable map
        d = d.reshape(1, 1)
    if d.ndim == 1 and len(d) == n and n > 0:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != n:
        raise InputError(where, f"got an array of shape {arr.shape}; {fix}")
    if not np.all(np.isfinite(d)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(d), axis=1))[0])
        raise InputError(where, f"row {bad} is {fmt_value(d[bad].tolist())}, not finite; {fix}")
    return d


@dataclass
class EttMap:
    """A polynomial map (ETTs or STTs): deviations of the inputs -> outputs at the event.

    Attributes:
        kind: ``"event"`` (at an event) or ``"time"`` (at a fixed final time).
        order: the polynomial degree.
        variables: the expansion variables (the inputs); outputs: the outputs (states, ``t``).
        nominal_inputs, nominal_outputs: the values at zero deviation.
        coefficients: ``(n_out, n_terms)`` over ``basis(len(variables), order)``.
        uncertainty: validated input distributions, or None.
        attrs: provenance and engine diagnostics (written to the ETT file's metadata).

    Example:
        >>> import ettcli
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=2)
        >>> ett = ettcli.expand(pb)
        >>> round(float(ett.evaluate([[0.1]])[0, 0]), 12)  # 1.1 * exp(-1), exact for a linear flow
        0.404667385289
    """

    kind: str  # "event" or "time"
    order: int
    variables: list[str]
    outputs: list[str]
    nominal_inputs: np.ndarray
    nominal_outputs: np.ndarray
    coefficients: np.ndarray  # (n_out, n_terms)
    uncertainty: dict | None = None  # validated distributions, JSON-able via model_dump
    attrs: dict = field(default_factory=dict)  # provenance and case metadata

    def __post_init__(self):
        if isinstance(self.order, bool) or not isinstance(self.order, (int, np.integer)) or self.order < 1:
            raise ValueError(f"EttMap order must be an integer >= 1, got {self.order!r}: an order-0 map is the "
                             "nominal outputs alone and has no ETTs; use order 1 or more")
        from ..model.expressions import RESERVED_FOR_MAPS

        for name in list(self.variables) + list(self.outputs):
            if name in RESERVED_FOR_MAPS:  # expressions of the outputs would read the constant
                raise ValueError(f"EttMap name {name!r} is reserved (a constant or function of the expressions); "
                                 "rename it")
        n = basis(len(self.variables), int(self.order)).n_terms
        shape = np.shape(self.coefficients)
        if len(shape) != 2 or shape != (len(self.outputs), n):
            raise ValueError(f"EttMap coefficients have shape {shape}; an order-{self.order} map of "
                             f"{len(self.variables)} variable(s) and {len(self.outputs)} output(s) needs "
                             f"({len(self.outputs)}, {n})")

    @property
    def basis(self) -> Basis:
        return basis(len(self.variables), self.order)

    @property
    def exponents(self) -> np.ndarray:
        return self.basis.exponents

    def evaluate(self, deviations: np.ndarray) -> np.ndarray:
        """Outputs at ``nominal_inputs + deviations``; ``deviations`` is ``(N, n_vars)`` (or one
        row, ``(n_vars,)``), finite (an InputError otherwise). The outputs are the polynomial's
        values in float64: where it overflows (deviations far beyond the map's region) they
        are inf or NaN, as in numpy."""
        d = as_deviations(deviations, list(self.variables))
        if len(d) < COMPILE_FROM:
            return self.basis.evaluate(self.coefficients, d)
        cf = self.__dict__.get("_cfunc")
        if cf is None:
            cf = self.__dict__["_cfunc"] = compile_polynomial(self.coefficients, self.basis)
        out = np.empty((len(self.outputs), len(d)))
        chunk = 1 << 16
        for s in range(0, len(d), chunk):
            block = np.ascontiguousarray(d[s : s + chunk].T)
            out[:, s : s + chunk] = cf(block)
        return out.T

    @property
    def pinned(self) -> dict[str, float]:
        """Outputs the event pins to one value (``z`` for the event ``z - h``): name -> value.

        From ``/metadata`` ``pinned_outputs`` (written by ``ett expand`` from the event
        expression, see :func:`ettcli.engine.expansion.pinned_by_event`). A file without it (older
        v1 files, other writers) falls back to the map: an output other than ``t`` whose every
        degree >= 1 coefficient is below ``PINNED_RTOL`` times its nonzero nominal value.
        """
        if self.kind != "event":
            return {}
        names = self.attrs.get("pinned_outputs")
        if names is None:
            c = np.atleast_2d(self.coefficients)
            names = [o for i, o in enumerate(self.outputs) if o != "t" and c[i, 0] != 0.0
                     and np.all(np.abs(c[i, 1:]) <= PINNED_RTOL * abs(c[i, 0]))]
        return {o: float(self.coefficients[self.outputs.index(o), 0]) for o in names if o in self.outputs}

    def with_pinned_exact(self) -> np.ndarray:
        """The coefficients with the pinned outputs' degree >= 1 terms (rounding noise) set to 0."""
        c = np.array(self.coefficients, dtype=np.float64, copy=True)
        for o in self.pinned:
            c[self.outputs.index(o), 1:] = 0.0
        return c

    def output_index(self, name: str) -> int:
        if name not in self.outputs:
            from ..errors import InputError, fmt_value

            raise InputError("name", f"got {fmt_value(name)}; the map's outputs are {', '.join(self.outputs)}")
        return self.outputs.index(name)

    def truncated(self, order: int) -> "EttMap":
        """The same map truncated at a lower ``order``."""
        from ..errors import InputError, fmt_value

        if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
            raise InputError("order", f"got {fmt_value(order)}; give an integer from 1 to {self.order}")
        if order > self.order:
            raise InputError("order", f"cannot raise the order of a map from {self.order} to {order}; give an "
                                      f"integer from 1 to {self.order}")
        if order < 1:
            raise InputError("order", f"cannot truncate a map to order {order}: an order-0 map is the nominal "
                                      "outputs alone and has no ETTs; truncate to order 1 or more")
        order = int(order)
        coeffs = self.basis.truncate_to(self.coefficients, basis(len(self.variables), order))
        return EttMap(self.kind, order, list(self.variables), list(self.outputs), self.nominal_inputs.copy(),
                      self.nominal_outputs.copy(), coeffs, self.uncertainty, dict(self.attrs))

    def jacobian(self) -> np.ndarray:
        """First-order ETTs, ``(n_out, n_vars)``."""
        return self.coefficients[:, 1 : 1 + len(self.variables)].copy()


def compile_polynomial(coeffs: np.ndarray, b: Basis, batch: int = 8):
    """A heyoka compiled function evaluating the polynomials ``coeffs`` over ``b``."""
    import heyoka as hy

    names = [f"d{i}" for i in range(b.nvars)]
    d = hy.make_vars(*names)
    d = list(d) if isinstance(d, list) else [d]
    monos = [hy.expression(1.0)]
    for t in range(1, b.n_terms):  # each monomial is its parent times one variable
        monos.append(monos[b.parent[t]] * d[b.parent_var[t]])
    outs = [hy.sum([float(c) * m for c, m in zip(row, monos) if c != 0.0] or [hy.expression(0.0)])
            for row in np.atleast_2d(coeffs)]
    return hy.cfunc(outs, vars=d, batch_size=batch, compact_mode=True)
