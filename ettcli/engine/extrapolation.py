"""Gragg-Bulirsch-Stoer extrapolation of one ODE for many initial conditions at once.

The directional jets' equations are one system for every lattice direction: only the initial
state and the parameters differ. Integrated in heyoka's batch mode, a lane at a time, each
step of the order-``p`` Taylor method (``p`` = 20 at machine epsilon) costs ``O(p^2)`` per
product node of the system, and the series-lifted network is mostly product nodes. Here the
directions are the columns of one array, the right-hand side a heyoka compiled function
(``cfunc``) evaluated on all columns at once (SIMD, and heyoka's own threads), and the
integrator the extrapolated modified midpoint rule, whose step costs one evaluation per
substep. On the 2,500-parameter SIREN closed loop at ``m = 6, k = 6`` (462 directions, two
cores) the integration took 2.8 s against the Taylor batches' 7.5 s (``bench/expand_scaling.py``,
this code and the one before it), the two maps agreeing to 1e-12 of each output's largest
coefficient.

Method (Gragg 1965; Bulirsch & Stoer 1966; Hairer, Norsett & Wanner, *Solving Ordinary
Differential Equations I*, 2nd ed., sec. II.9): over a step ``h``, the modified midpoint rule
with ``n_j`` substeps, ``j = 1..K``, and the Aitken-Neville tableau in ``h^2``:
``T_{j,l+1} = T_{j,l} + (T_{j,l} - T_{j-1,l}) / ((n_j / n_{j-l})^2 - 1)``. ``T_{K,K}`` (order
``2K``) is the step's result and ``T_{K,K} - T_{K,K-1}`` its error estimate. The midpoint rule
runs on the increments ``z - y`` (their rounding is ``eps |z - y|``, not ``eps |y|``), and the
steps' increments are summed with Kahan's compensation.

Sequence: Bulirsch's ``n = 2, 4, 6, 8, 12, 16, 24`` (:data:`SEQUENCE`, ``K`` = :data:`COLUMNS`
= 7, order 14; a step costs ``1 + sum n_j`` = 73 evaluations). Rounding, not the tolerance,
limits the jets' accuracy here: each ``T_{j,1}`` carries ``~n_j eps`` of the step's increment,
and ``T_{K,K}`` combines them with weights whose ``sum |c_j| n_j`` is 136 for this sequence
against 1,618 for the harmonic ``2, 4, .., 16`` (``K = 8``, also 73 evaluations). Measured on
``kepler_sphere`` (order 4, 5 variables, against the multivariate engine, tolerance 1e-13): 5e-12
of an output's largest coefficient with this sequence (heyoka's Taylor batches: 4.7e-12),
2.6e-11 with the harmonic one, which gave no better map at 1e-14 (2.0e-11): a rounding floor.

Error control, row-wise and in the max norm: a step is accepted when, for every row ``r``
(one state's jet of one order), ``max_c |e_rc| <= tol * S_r``, ``S_r`` the largest ``|y_rc|``
over the columns ``c`` and the integration so far (the step's end included): each row is
accurate relative to its own largest value, whatever the units and scales of the others (a
jet of order 6 in a millimetre-scale direction is not measured against a metre-scale state),
and a row passing through zero (the nominal velocity at an apex, where the event may sit) is
not asked for a relative accuracy below its rounding. A row that is zero stays exactly zero.
The step size follows ``h' = h * clip(0.9 * err^(-1 / (2K - 1)), 0.2, 4)`` (a rejected step:
at most 0.9 of that, at least 0.2; a non-finite tableau: 0.2); steps shrunk to rounding size
or more than :data:`MAX_STEPS` steps raise :class:`~ettcli.errors.NumericalError`.

The result depends on the columns integrated together (they share the step sizes), never on
the number of threads: a compiled function's evaluation is pointwise.

Tolerance: ``max(settings.integrator.tolerance, TOLERANCE_FLOOR)``. Below about ``1e-13`` the
error estimate meets the tableau's rounding and the steps shrink without gain (on the SIREN
closed loop at ``1e-15`` no step was accepted; on ``kepler_sphere`` 1e-14 gave no better map
than 1e-13, above), so :data:`TOLERANCE_FLOOR` = 1e-13 is the smallest tolerance used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import NumericalError

__all__ = ["COLUMNS", "SEQUENCE", "MAX_STEPS", "TOLERANCE_FLOOR", "ExtrapolationStats", "extrapolate"]

#: Substeps of the modified midpoint rule in the tableau's rows (Bulirsch's sequence).
SEQUENCE = (2, 4, 6, 8, 12, 16, 24, 32, 48, 64)
#: Rows ``K`` of the extrapolation tableau used (order ``2K``).
COLUMNS = 7
#: The smallest tolerance used (see the module docstring).
TOLERANCE_FLOOR = 1e-13
#: Steps (accepted and rejected) allowed in one call.
MAX_STEPS = 100_000


@dataclass
class ExtrapolationStats:
    """Counts of one or more :func:`extrapolate` calls."""

    steps: int = 0
    rejected: int = 0
    evaluations: int = 0
    first_step: float = 0.0  # the size of the first accepted step (of the first call counted)

    def add(self, other: "ExtrapolationStats") -> None:
        self.steps += other.steps
        self.rejected += other.rejected
        self.evaluations += other.evaluations
        self.first_step = self.first_step or other.first_step


def extrapolate(rhs, t0: float, t1: float, y0: np.ndarray, tol: float, h: float | None = None,
                scale: np.ndarray | None = None, columns: int = COLUMNS,
                where: str = "the ODE") -> tuple[np.ndarray, float, np.ndarray, ExtrapolationStats]:
    """Integrate ``y' = rhs(t, y)`` from ``t0`` to ``t1`` (either direction) for every column of ``y0``.

    ``rhs(t, y)`` returns a new array of ``y``'s shape ``(rows, columns)``. ``tol``: the row-wise
    relative tolerance (raised to :data:`TOLERANCE_FLOOR`); ``h``: the first step's size (default
    ``|t1 - t0| / 8``); ``scale``: each row's largest magnitude so far (from an earlier call that
    this one continues; default: ``y0``'s). Returns ``(y(t1), the next step's size, the rows'
    largest magnitudes, counts)``; ``where`` names the system in errors. The next step's size is
    the controller's, not shrunk by the last step's cut to land on ``t1`` (a last step of 1e-4
    of the others would otherwise hand a continuation, or another set of columns, a first step
    that tiny: measured on siren_lander3d at m = 4, k = 6, 28 steps for the lattice where 20 do).
    """
    if not 2 <= columns <= len(SEQUENCE):
        raise ValueError(f"columns must be in 2..{len(SEQUENCE)} (got {columns})")
    tol = max(float(tol), TOLERANCE_FLOOR)
    y = np.array(y0, dtype=float)
    stats = ExtrapolationStats()
    seen = np.abs(y).max(axis=1) if y.shape[1] else np.zeros(y.shape[0])
    if scale is not None:
        seen = np.maximum(seen, scale)
    span = t1 - t0
    if span == 0.0:
        return y, (abs(h) if h else 0.0), seen, stats
    sgn = 1.0 if span > 0 else -1.0
    h = abs(h) if h else abs(span) / 8.0
    ns = list(SEQUENCE[:columns])
    expo = -1.0 / (2 * columns - 1)
    tiny = np.finfo(float).tiny
    t = t0
    comp = np.zeros_like(y)  # compensated summation of the steps' increments
    while (t1 - t) * sgn > 0.0:
        if stats.steps + stats.rejected >= MAX_STEPS:
            raise NumericalError(f"{where}: the extrapolation integrator took {MAX_STEPS} steps between "
                                 f"t = {t0:.17g} and t = {t1:.17g} without reaching the end (stopped at t = {t:.17g})")
        last = abs(t1 - t) <= h * (1.0 + 1e-12)
        hs = (t1 - t) if last else sgn * h
        free = h  # the controller's size, before a last step's cut to t1
        f0 = rhs(t, y)
        stats.evaluations += 1
        prev: list[np.ndarray] = []
        for j, n in enumerate(ns):  # the midpoint rule in increments u = z - y (their rounding is eps |u|)
            sub = hs / n
            u0, u1 = np.zeros_like(y), sub * f0
            for i in range(1, n):
                u0, u1 = u1, u0 + (2.0 * sub) * rhs(t + i * sub, y + u1)
            row = [0.5 * (u0 + u1 + sub * rhs(t + hs, y + u1))]
            stats.evaluations += n
            for l in range(j):
                r = (ns[j] / ns[j - l - 1]) ** 2
                row.append(row[l] + (row[l] - prev[l]) / (r - 1.0))
            prev = row
        inc = prev[-1] - comp  # Kahan: the step's increment plus what earlier sums lost
        new = y + inc
        e = np.abs(prev[-1] - prev[-2])
        size = np.maximum(seen, np.abs(new).max(axis=1))
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = e.max(axis=1) / np.maximum(size, tiny)
        err = float(ratio.max()) / tol if ratio.size else 0.0
        if err <= 1.0:
            t = t1 if last else t + hs
            comp = (new - y) - inc
            y = new
            seen = size
            stats.steps += 1
            stats.first_step = stats.first_step or abs(hs)
            h = abs(hs) * min(4.0, max(0.2, 0.9 * max(err, 1e-30) ** expo))
            if last:  # cut to land on t1: the cut is no evidence for a smaller step
                h = max(h, free)
            continue
        stats.rejected += 1
        h = abs(hs) * (0.2 if not np.isfinite(err) else max(0.2, 0.9 * err ** expo))
        if h <= 64 * np.finfo(float).eps * max(abs(t), abs(t1)):
            what = "non-finite values" if not np.isfinite(err) else f"errors above the row-wise tolerance {tol:g}"
            raise NumericalError(f"{where}: the extrapolation integrator's step shrank to rounding size near "
                                 f"t = {t:.17g} ({what})")
    return y, h, seen, stats
