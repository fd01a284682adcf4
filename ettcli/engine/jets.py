"""Multivariate Taylor coefficients of the flow from univariate jets along directions.

The order-``k`` variational equations w.r.t. ``m`` variables have ``n C(m+k, k)``
components, and heyoka's symbolic formulation and decomposition of them dominates the cost
of a large neural system. Along one direction ``v`` the flow ``x(t; x0 + s v)`` needs the
variational equations w.r.t. a single variable ``s`` only (``n (k+1)`` components: a
fraction of the symbolic work). Its jet ``d^j x / ds^j`` is the homogeneous degree-``j`` part
of the multivariate Taylor polynomial evaluated at ``v``:

    (1/j!) d^j x/ds^j (0)  =  sum_{|a| = j}  c_a v^a.

Evaluated along the ``C(m+k-1, k)`` directions of the simplex lattice ``{i : |i| = k}`` (scaled
to unit length) these equations determine every ``c_a`` (the lattice is unisolvent for
homogeneous polynomials of degree ``k``, and overdetermined, full rank, for lower degrees):
Griewank, Utke & Walther, *Evaluating higher derivative tensors by forward propagation of
univariate Taylor series*, Math. Comp. 69 (2000). Parameters enter the same way: the dynamics
see ``p + s * w`` (``w`` the direction's parameter part, a runtime parameter), and the initial
state ``x0 + s * v_x``. Time Taylor coefficients at the final instant give the ``(d, dt)``
polynomials exactly as in the multivariate formulation.

Integrating the jets (``settings.engine.jet_integrator``)
---------------------------------------------------------
``extrapolation`` (the default): every direction is a column of one array, integrated at once
by Gragg-Bulirsch-Stoer extrapolation (:mod:`ettcli.engine.extrapolation`, row-wise relative
error control at ``max(settings.integrator.tolerance, 1e-13)``) with the jets' right-hand side
compiled by heyoka as a ``cfunc`` and evaluated on all columns in one call. The final time
Taylor coefficients come from that right-hand side too, along lines in ``(s, t)``
(:mod:`ettcli.engine.time_jets`): on the pilot's columns twice, through two sets of lines, used
only where the two agree to :data:`LINES_TOLERANCE`; on the lattice's once, checked by the
recovery's self-check against the pilot's. For autonomous right-hand sides in the series
formulation up to order :data:`LINES_MAX_ORDER`; otherwise, or when either check fails, a
Taylor batch integrator of order ``>= k`` (:func:`tc_tolerance`) gives them, exactly, in one
zero-length step per batch. Without it the cache holds one compiled build, not two.
Where the right-hand side's networks allow it (their inputs states, their weights entering
through their outputs alone: :mod:`ettcli.engine.network_blocks`) and the time coefficients
come from lines, the networks are evaluated as matrix products and only the rest of the
right-hand side is compiled: the compilation no longer grows with the network (siren_lander3d:
0.1-0.5 s instead of 0.9-2.5 s), and large lattices evaluate faster too (BLAS). Otherwise the
right-hand side of a large network is compiled as two functions at once, cut where its
decomposition is narrowest (:mod:`ettcli.engine.staged_rhs`): LLVM optimises one function on
one core, and the compilation is most of a cold expansion. Each evaluation is threaded over its
columns from :data:`PARALLEL_FROM` of them.
``taylor``: heyoka's adaptive Taylor method at the case's tolerance, direction batches of SIMD
width, each integrated alone.
The two agree to ~1e-12 of each output's largest coefficient (``tests/test_extrapolation.py``);
on the large networks the first integrates several times faster (its step costs one
evaluation per substep, a Taylor step ``O(p^2)`` per product node at order ``p`` ~ 20).

The jets' equations
-------------------
By default (``formulation="auto"``) the jets' ODE is written by truncated Taylor arithmetic in
``s`` (:mod:`ettcli.engine.series_jets`: every elementary function costs its power-series
recurrence, ``O(k^2)`` nodes, and the state holds the normalised jets ``(1/j!) d^j x/ds^j``);
a right-hand side with an operation that module does not implement falls back to heyoka's
``var_ode_sys`` in ``s`` (the raw derivatives). Both give the same map to rounding
(``tests/test_taylor_jets.py``); on the 2,500-parameter SIREN closed loop at k = 6 the series
form has 26k elementary operations against var_ode_sys's 46k, and integrates about 2x faster.
The map records which was used (``jet_formulation``).

Scaling the directions, and why it comes from the map
-----------------------------------------------------
The lattice lives in scaled variables ``y = d / s``: the physical direction of lattice point
``u`` is ``s * u``, its degree-``j`` jet is ``J(u) = sum_a (c_a s^a) u^a``, and the recovery
solves for the scaled coefficients ``c~_a = c_a s^a`` with the pseudo-inverse ``P_j`` of the
lattice's Vandermonde matrix, then divides by ``s^a``. Each jet carries a rounding and
truncation error ``eta ~ eps max_b |c~_b|`` (relative to its largest term), so

    |dc_a|  <~  ||P_j[a, :]||_1  eps  max_{|b| = j} |c_b s^b|  /  s^a .

The division by ``s^a`` is where an unbalanced ``s`` ruins a map: with one ``s_i = 1e-5`` and
the others 1 (what ett did when ``s`` came from an uncertainty block that named one
variable), the degree-4 coefficients in ``d_i`` lose ``20`` orders of magnitude: errors of
``1e4`` and more in the coefficients. The error is small for every coefficient when the
scaled map is *balanced*: when each variable, moved by ``s_i``, changes the outputs by
comparable amounts, so that ``c_b s^b`` is of one size across ``b``. That is a property of the
map, not of the uncertainty, so ``s`` is chosen from the map itself:

1. a **pilot** batch integrates the jets along the ``m`` physical axes ``e_i`` (no recovery
   is needed there: the axis jets are the pure coefficients ``c_{j e_i}`` themselves) and
   along a few seeded random unit directions (used in step 3);
2. :func:`balanced_scales` equilibrates the Jacobian ``|c_{r, e_i}|`` (states ``r`` by
   variables ``i``) by Ruiz's iteration (rows and columns divided by the square roots of
   their largest entries until both are 1), then caps each ``s_i`` so that no pure term
   ``|c_{r, j e_i}| s_i^j`` of any degree exceeds its row's scale (a variable whose
   nonlinearity is strong at its linear scale gets a smaller ``s_i``; one without a
   first-order effect is scaled by its higher-order terms alone). The scaled problem is
   balanced whatever the units (a variable in metres instead of kilometres gets an ``s_i``
   ~1,000x larger; Ruiz's fixed point is not unique, so not exactly 1,000x), and the choice
   does not depend on the uncertainty at all: the same case gives bit-identical
   coefficients whatever its ``uncertainty`` block says;
3. **self-check**: after each recovery the physical polynomial's homogeneous parts are
   evaluated along the pilot directions, which are independent of the lattice (other
   directions, other scaling, no pseudo-inverse), and compared with the pilot's jets. A
   disagreement above :data:`RECOVERY_TOLERANCE` of the row's largest coefficient (degree 1
   and up) raises :class:`~ettcli.errors.NumericalError` (exit 3) instead of writing the
   map. The axes test the pure coefficients, where ``1/s^a`` amplifies most, exactly; the
   random directions test the mixed ones in projection. The largest relative disagreement
   is reported as the map's ``recovery_check`` attribute.

With balanced scales the condition numbers of ``P_j`` are ~1 (degree 1) to ~1e2 (degree 4),
so the recovered coefficients carry ~1e2 ulps of their degree's balanced scale; after the
event inversion, measured errors are ~1e-13..1e-12 of the largest coefficient of an output
(~1e-14 for the ``multivariate`` method), whatever the uncertainty and the units:
``tests/test_jets_scales.py`` checks 1e-10 against the multivariate engine over scales from
1e-8 to 1e2 and mixed units. The pilot costs one batch integration (``ceil((m + 2) / B)``
batches of ``B`` lanes) on top of the lattice's ``ceil(C(m+k-1, k) / B)``.

Threads
-------
``settings.engine.threads`` (default: every core the process may use). With ``extrapolation``
it is heyoka's thread count while the jets integrate (``heyoka.set_nthreads``, restored after;
the cfunc's evaluation is split over the columns); the final Taylor coefficients' batches, and
with ``taylor`` the integration, run on that many Python threads, each with its own copy of the
integrator (``copy.copy``: the compiled code is shared, ~10 ms a copy) and heyoka releasing the
GIL. Batch ``b`` goes to thread ``b mod T`` and is computed alone from its own saved state, and
a cfunc's evaluation is pointwise, so the coefficients are bit-identical for every thread count
(``tests/test_expand_speed.py``).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
import math
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..workers import Workers
from ..algebra.polynomial import basis
from ..errors import NumericalError
from ..model.system import System, depends_on_time
from .cache import IntegratorCache
from .extrapolation import ExtrapolationStats, extrapolate
from .staged_rhs import compile_staged, concurrently
from .network_blocks import may_block as _may_block
from .time_jets import balancing_time_scale, time_coefficients

log = logging.getLogger("ett")

__all__ = ["DirectionalIntegrator", "directional_integrator", "lattice", "recovery_matrices", "lattice_recovery",
           "DirectionalFlow",
           "balanced_scales", "ruiz", "pilot_directions", "RECOVERY_TOLERANCE"]

#: The self-check's bound: the recovered polynomial's homogeneous parts must reproduce the
#: pilot's independent jets to this fraction of the output's largest coefficient (degrees
#: >= 1). Balanced recoveries measure 1e-15..1e-13 here; the issue this fixed produced 1e-2
#: and worse. 1e-10 is the accuracy ett promises for every coefficient of the flow; the event
#: map's inversion adds the problem's conditioning on top (docs/ett-format.md).
RECOVERY_TOLERANCE = 1e-10
#: Random unit check directions in the pilot batch (at least; the batch's free lanes too).
N_CHECK_DIRECTIONS = 2


def lattice(m: int, k: int) -> np.ndarray:
    """The simplex lattice ``{i in N^m : |i| = k}`` scaled to unit length, ``(C(m+k-1, k), m)``.

    Unit length balances the jets' magnitudes across directions; it cuts the condition number
    of the degree-4 recovery from ~3e2 to ~8e1 (m = 4) at no cost.
    """
    b = basis(m, k)
    dirs = b.exponents[b.degree_slices[k]].astype(np.float64)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def monomial_matrix(dirs: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """``V[i, a] = prod_v dirs[i, v] ** exponents[a, v]``, from a table of integer powers (a
    float ``**`` over the ``(directions, terms, variables)`` cube took 0.7 s at m = 8, k = 6)."""
    dirs = np.asarray(dirs, dtype=np.float64)
    top = int(exponents.max()) if exponents.size else 0
    powers = np.ones((top + 1,) + dirs.shape)
    for e in range(1, top + 1):
        powers[e] = powers[e - 1] * dirs
    V = np.ones((dirs.shape[0], exponents.shape[0]))
    for v in range(dirs.shape[1]):
        V *= powers[exponents[:, v], :, v].T
    return V


def _left_inverse(V: np.ndarray) -> np.ndarray:
    """The pseudo-inverse of a full-column-rank ``V``, then one Newton-Schulz step
    ``P + (I - P V) P``: a tall ``V`` by Householder QR (``R^-1 Q^T``), a square one (the
    lattice's top degree) by LU (``numpy.linalg.inv``). Its residual ``|P V - I|`` is below the
    SVD pseudo-inverse's on every lattice measured (m = 8, k = 6: 5.8e-13 against 2.5e-12; m = 6,
    k = 8, cond 4.4e5: 1.5e-11 against 3.9e-11) at a third of its cost (the SVD took 2.0 s of a
    cold run at m = 8, k = 6). For the square degree LU halves QR's time at the same residual
    (m = 8, k = 6, 1,716 x 1,716: 0.50 s against 1.02 s, residual 2.2e-13 against 1.5e-13;
    m = 6, k = 8, 1,287 x 1,287: 0.22 s against 0.45 s, 7.9e-12 against 7.5e-12). A
    rank-deficient lattice (it is unisolvent: only a bug makes one) raises: a QR diagonal, or
    for LU the condition estimate ``|V|_1 |P|_1``, past 1e13."""
    if V.shape[0] == V.shape[1]:
        try:
            P = np.linalg.inv(V)
        except np.linalg.LinAlgError:
            raise np.linalg.LinAlgError("the lattice's monomial matrix is rank deficient") from None
        if not (np.linalg.norm(V, 1) * np.linalg.norm(P, 1) < 1e13):  # NaN too
            raise np.linalg.LinAlgError("the lattice's monomial matrix is rank deficient")
    else:
        Q, R = np.linalg.qr(V)
        d = np.abs(np.diag(R))
        if d.size and d.min() <= 1e-13 * d.max():
            raise np.linalg.LinAlgError("the lattice's monomial matrix is rank deficient")
        P = np.linalg.solve(R, Q.T)
    return P + (np.eye(V.shape[1]) - P @ V) @ P


@functools.lru_cache(maxsize=32)
def recovery_matrices(m: int, k: int) -> tuple:
    """For each degree ``j = 1..k``: the pseudo-inverse mapping the lattice jets to ``c_a``, ``|a| = j``."""
    b = basis(m, k)
    dirs = lattice(m, k)
    out = [None]
    for j in range(1, k + 1):
        out.append(_left_inverse(monomial_matrix(dirs, b.exponents[b.degree_slices[j]])))
    return tuple(out)


#: The lattice's recovery matrices are a function of ``(m, k)`` alone. From this many directions
#: they take longer to compute than to load, so :func:`lattice_recovery` keeps them in the
#: integrator cache: measured in one process, m = 8, k = 4 (330 directions) 31 ms, m = 6, k = 6
#: (462) 76 ms, m = 6, k = 8 (1,287) ~1 s, m = 8, k = 6 (1,716) ~1.2 s, m = 8, k = 8 (6,435) most of
#: a minute, in every process that expanded at that size (a warm run's "load" in
#: bench/results/expand_scaling.md); below it, 84-165 directions, 7-19 ms.
RECOVERY_CACHE_FROM = 300


def lattice_recovery(m: int, k: int, cache=None) -> tuple:
    """:func:`recovery_matrices`, through ``cache`` (an
    :class:`~ettcli.engine.cache.IntegratorCache`, authenticated like every entry) from
    :data:`RECOVERY_CACHE_FROM` directions; an entry of the wrong shapes is recomputed."""
    n_dirs = math.comb(m + k - 1, k)
    if cache is None or n_dirs < RECOVERY_CACHE_FROM:
        return recovery_matrices(m, k)
    b = basis(m, k)
    shapes = [None] + [(b.degree_slices[j].stop - b.degree_slices[j].start, n_dirs) for j in range(1, k + 1)]

    def fits(mats) -> bool:
        return (isinstance(mats, tuple) and len(mats) == k + 1 and mats[0] is None
                and all(isinstance(P, np.ndarray) and P.shape == s and P.dtype == np.float64
                        for P, s in zip(mats[1:], shapes[1:])))

    mats, _ = cache.get(f"recovery-v2-m{m}-k{k}", lambda: recovery_matrices(m, k))
    return mats if fits(mats) else recovery_matrices(m, k)


def pilot_directions(m: int, batch: int) -> np.ndarray:
    """The pilot's physical directions: the ``m`` axes, then seeded random unit vectors.

    At least :data:`N_CHECK_DIRECTIONS` random ones, and as many more as fill the last batch
    (free lanes cost nothing). The seed is fixed: the same problem always gets the same checks.
    """
    n = -(-(m + N_CHECK_DIRECTIONS) // batch) * batch
    rng = np.random.default_rng(20261216)
    r = rng.normal(size=(n - m, m))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    return np.vstack([np.eye(m), r])


def ruiz(A: np.ndarray, sweeps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Ruiz equilibration of a non-negative matrix: ``(rho, s)`` with ``A * s / rho[:, None]``
    having largest entry 1 in every non-zero row and column.

    Rows and columns are divided by the square roots of their largest entries; it converges
    linearly (the log-error halves each sweep): 60 sweeps leave the factors within rounding
    of 1. Zero rows and columns keep 1.
    """
    A = np.asarray(A, dtype=np.float64)
    rows = A.max(axis=1) > 0
    cols = A.max(axis=0) > 0
    s = np.ones(A.shape[1])
    rho = np.ones(A.shape[0])
    if rows.any():
        for _ in range(sweeps):
            B = A * s[None, :] / rho[:, None]
            rho[rows] *= np.sqrt(B[rows].max(axis=1))
            B = A * s[None, :] / rho[:, None]
            s[cols] /= np.sqrt(B[:, cols].max(axis=0))
    return rho, s


def balanced_scales(pure: np.ndarray) -> np.ndarray:
    """Direction scales ``s`` (one per variable) that balance the map, from its pure coefficients.

    ``pure[r, i, j-1] = |c_{r, j e_i}|``: the magnitude of the degree-``j`` coefficient of
    output ``r`` in variable ``i`` alone (``j = 1..k``). Ruiz equilibration (:func:`ruiz`) of
    the Jacobian ``pure[:, :, 0]`` gives row scales ``rho_r`` (output units) and column scales
    ``s_i`` (variable units) with ``max_i |c_{r,e_i}| s_i / rho_r = max_r |c_{r,e_i}| s_i / rho_r = 1``;
    then ``s_i`` is capped at ``min_{r, j >= 2} (rho_r / |c_{r, j e_i}|)^(1/j)`` over the rows with
    a first-order effect. A variable with no first-order effect takes its cap; one with no pure
    effect at all (only mixed terms, or none) takes the geometric mean of the others (1 if
    there are none).
    """
    pure = np.abs(np.asarray(pure, dtype=np.float64))
    n, m, k = pure.shape
    A = pure[:, :, 0]
    rows = A.max(axis=1) > 0
    cols = A.max(axis=0) > 0
    rho, s = ruiz(A)
    for i in range(m):
        cap = np.inf
        for j in range(1, k):  # degree j + 1
            c = pure[rows, i, j]
            ok = c > 0
            if ok.any():
                cap = min(cap, float(np.min((rho[rows][ok] / c[ok]) ** (1.0 / (j + 1)))))
        if cols[i]:
            s[i] = min(s[i], cap)
        elif np.isfinite(cap):
            s[i] = cap
        else:
            s[i] = np.nan
    known = np.isfinite(s)
    s[~known] = float(np.exp(np.mean(np.log(s[known])))) if known.any() else 1.0
    return s


def default_threads() -> int:
    """The cores this process may run on (its CPU affinity), else ``os.cpu_count()``."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@dataclass
class DirectionalIntegrator:
    #: heyoka taylor_adaptive_batch of the jets' ODE: the integrator (``taylor``), or the final time
    #: Taylor coefficients' source (``extrapolation`` with a time-dependent or variational right-hand
    #: side); None where those come from ``rhs`` alone (:mod:`ettcli.engine.time_jets`)
    ta: object
    n_orig: int
    order: int
    names: list[str]
    s_index: int  # parameter index of the curve variable s
    w_index: dict[str, int]  # expanded parameter -> parameter index of its direction component
    slices: list  # state slice of the order-j jets, j = 0..order
    batch: int
    formulate_seconds: float = 0.0
    compile_seconds: float = 0.0
    #: "series": the state holds the normalised jets (1/j!) d^j x/ds^j (:mod:`ettcli.engine.series_jets`);
    #: "variational": heyoka's var_ode_sys, the raw derivatives d^j x/ds^j
    formulation: str = "variational"
    #: the jets' right-hand side as a heyoka compiled function of (state, pars, time), evaluated on
    #: every direction at once by the extrapolation integrator (:mod:`ettcli.engine.extrapolation`)
    rhs: object = None
    #: 2: ``rhs`` is a :class:`~ettcli.engine.staged_rhs.StagedRhs` (two compiled stages), else 1
    stages: int = 1
    #: the networks ``rhs`` evaluates as matrix products (a
    #: :class:`~ettcli.engine.network_blocks.BlockedJetRhs`), else 0
    network_blocks: int = 0

    @property
    def n_rows(self) -> int:
        """Rows of the jets' state (``n (k + 1)`` in the series formulation)."""
        return int(self.ta.state.shape[0]) if self.ta is not None else int(self.rhs.nvars)

    @property
    def n_pars(self) -> int:
        """Runtime parameters of the jets' ODE (the system's, ``s``, the directions' components)."""
        return int(self.ta.pars.shape[0]) if self.ta is not None else int(self.rhs.nparams)

    def jet_factor(self, j: int) -> float:
        """What turns the order-``j`` block of the state into the normalised jet."""
        return 1.0 if self.formulation == "series" else 1.0 / math.factorial(j)


#: The time coefficients from lines (:mod:`ettcli.engine.time_jets`) are used when two sets of
#: lines give each time power of each state, on the pilot's columns, to this fraction of its
#: largest balanced term (the lattice's are then checked by the recovery's self-check); else the
#: Taylor integrator gives them. It is the recovery's bound (RECOVERY_TOLERANCE) over 10: the
#: lines' error must not be what the recovery's self-check sees.
#: The second set (``offset=1``) has the first's time scale and other angles, 1.6x its
#: conditioning at k = 8: its rounding dominates the difference, which overstates the first
#: set's error against heyoka's exact Taylor coefficients by 2.2-2.5x on siren_lander3d (m = 2,
#: 4 at k = 8, m = 6 at k = 6; the error itself 3-4e-13 of the part's largest term at k = 8) and
#: 0.7-1.2x on tests/test_time_jets.py's mixed-units case at orders 4, 6 and 8.
#: The second computation was once at time scale 2.5 T: that unbalances the time powers by up to
#: 2.5^k, and at k = 8 its difference overstated the error 45-60x (1.4-1.8e-11, failing the bound
#: on maps whose coefficients the lines gave to 1e-15 of the Taylor integrator's).
LINES_TOLERANCE = 1e-11
#: The highest order whose time coefficients come from lines by default (measured up to 8, the
#: scaling benchmark's grid); above it the Taylor integrator is built with the right-hand side.
#: At order 8 on siren_lander3d the lines' check gave 1.0e-12 (m = 2) and 7.9e-13 (m = 4) against
#: the bound 1e-11, and their maps agree with the Taylor integrator's to 1e-15 of each output's
#: largest coefficient; the cold expansion then compiles one build instead of two (m = 2: 3.4 s
#: against 4.5 s in one process).
LINES_MAX_ORDER = 8

#: Evaluations per SIMD call of the jets' compiled right-hand side: 8 lanes evaluated the
#: 462-direction SIREN jets 1.2-1.3x faster than heyoka's recommended width (4) on the
#: development machine (AVX-512), with the same compile time.
RHS_BATCH = 8
#: The jets' compiled right-hand side keeps heyoka's default LLVM optimisation (level 3). Level 0
#: compiles it faster but integrates about 2x slower, paid by every warm expansion that reuses
#: the build - the sweeps and the domain splitting - to save once on the cold one. Measured on
#: siren_lander3d (in one process, heyoka's disk cache off, level 3 -> 0): m = 4, k = 4 compile
#: 1.53 -> 0.43 s, integration 0.12 -> 0.22 s; m = 6, k = 6 1.92 -> 0.66 s, 2.1 -> 3.9 s; m = 8,
#: k = 4 1.42 -> 0.45 s, 0.93 -> 1.79 s; m = 2, k = 8 2.47 -> 2.06 s, 0.19 -> 0.46 s. (The nominal
#: event's integrator, which integrates one trajectory, is built at level 0:
#: :data:`ettcli.engine.integrators.EVENT_OPT_LEVEL`.)
#: With extrapolation (``settings.engine.jet_integrator``), the jets' Taylor batch integrator
#: (built above :data:`LINES_MAX_ORDER` or for a time-dependent right-hand side) never integrates:
#: it takes one zero-length step per batch for the final time Taylor coefficients, so it is built
#: at this level. Measured on siren_lander3d at m = 4, k = 8 (heyoka's disk cache off): its build
#: 3.2-3.6 -> 0.8-1.7 s, on the second thread alongside the right-hand side's compilation (which
#: it outlasted at level 3); the coefficients moved by 1e-18 of the largest (rounding). As a
#: ``taylor`` jet integrator it integrates, and keeps heyoka's default level.
TIME_COEFFICIENTS_OPT_LEVEL = 0
#: The jets' right-hand side is compiled in two stages at once (:mod:`ettcli.engine.staged_rhs`)
#: wherever its decomposition allows a cut (:func:`ettcli.engine.series_jets.choose_cut`): LLVM
#: optimises one function on one core, and two compile on two. Each evaluation then makes two
#: calls instead of one, each threaded over its columns (:data:`PARALLEL_FROM`). On siren_lander3d,
#: in one process, heyoka's disk cache off, single -> staged (build; one evaluation of the lattice's
#: columns, 2 threads, 3 repeats): m = 4, k = 4 (36 columns) 2.44 -> 1.63 s, 84-90 -> 96-100 us;
#: m = 6, k = 4 (126) 2.85 -> 1.59 s, 292-305 -> 325-345 us; m = 4, k = 6 (84) 3.03 -> 2.07 s,
#: 309-347 -> 319-370 us; m = 6, k = 2 (21) 1.57 -> 1.06 s, 52-64 -> 65-75 us; m = 8, k = 2 (36)
#: 1.48 -> 1.10 s, 74-86 -> 92-105 us; m = 4, k = 8 (165) 4.08 -> 2.61 s, 762-793 -> 764-785 us.
#: So 0.4-1.5 s off every cold expansion for 0-15% on each evaluation. Whole runs (fresh
#: processes as bench/expand_scaling.py runs them, 3 each, interleaved; single -> staged, both
#: threaded): m = 4, k = 6 cold 5.3-5.6 -> 3.9-4.4 s, warm integration 0.45-0.50 -> 0.40-0.50 s;
#: m = 6, k = 4 cold 5.0-5.7 -> 3.9-4.9 s, warm integration 0.60-0.73 -> 0.76-0.96 s (the one
#: point where a warm run lost, ~0.2 s); m = 4, k = 4 cold 4.5-4.8 -> 3.8-4.2 s (one run 5.5 s),
#: warm the same. Before the columns were threaded explicitly, heyoka's own cost model left each
#: stage's call single-threaded between 17 and 299 directions, and the single function was kept
#: there (up to 55% faster to evaluate).
#: How the directions' jets are integrated (``settings.engine.jet_integrator``).
JET_INTEGRATORS = ("extrapolation", "taylor")


def tc_tolerance(order: int) -> float:
    """A tolerance at which heyoka's Taylor integrator has order ``>= order`` and little more.

    The extrapolation path uses the Taylor integrator only for the time Taylor coefficients at
    the final instant (``step(0, write_tc=True)``): exact whatever the tolerance, which only sets
    the method's order (heyoka: about ``-ln(tol) / 2 + 1``) and with it the cost of a step,
    ``O(order^2)`` per product node.
    """
    return min(0.1, 0.999 * math.exp(-2.0 * (order - 2)))


def directional_integrator(system: System, names: list[str], order: int, cache: IntegratorCache,
                           options_key: tuple, kwargs: dict,
                           formulation: str = "auto",
                           integrator: str = "extrapolation",
                           threads: int | None = None,
                           network_blocks: bool = True) -> tuple[DirectionalIntegrator, str]:
    """The integrator of the jets along a direction, cached by structure.

    ``formulation``: ``series`` (truncated Taylor arithmetic in ``s``, :mod:`ettcli.engine.series_jets`),
    ``variational`` (heyoka's ``var_ode_sys`` in ``s``), or ``auto``: series when every operation
    of the right-hand side is supported, else variational (a function of the structure alone,
    so it is part of the cache key's inputs, not of the key). ``integrator``: ``extrapolation``
    builds the jets' right-hand side as a compiled function (``rhs``); the final time Taylor
    coefficients then come from it (:mod:`ettcli.engine.time_jets`: series formulation, autonomous
    right-hand side, order ``<= LINES_MAX_ORDER``) or, otherwise, from a Taylor batch integrator of
    order ``>= order``
    (:func:`tc_tolerance`); ``taylor`` builds the Taylor batch integrator at the case's tolerance.
    A series right-hand side is compiled in two stages (:mod:`ettcli.engine.staged_rhs`) where
    its decomposition allows a cut. ``threads``: the cores the build may use (default: every
    core, :func:`default_threads`); with two or more, the builds (the stages, the Taylor
    integrator) compile at once, else one after the other. ``network_blocks``: where the
    right-hand side's networks allow it (:mod:`ettcli.engine.network_blocks`) and the time
    coefficients come from lines, the networks are evaluated as matrix products and only the rest
    is compiled (False: the whole right-hand side is compiled; the tests compare the two).
    """
    import heyoka as hy

    if integrator not in JET_INTEGRATORS:
        raise ValueError(f"integrator must be one of {', '.join(JET_INTEGRATORS)} (got {integrator!r})")
    npar = len(system.par_values)
    par_names = [n for n in names if n not in system.state_names]
    s_index = npar
    w_index = {p: npar + 1 + i for i, p in enumerate(par_names)}
    batch = int(hy.recommended_simd_size())
    # staging is a function of the structure alone (never of the thread count: the coefficients
    # must not depend on it); the threads decide only whether the stages compile at once
    may_stage = integrator == "extrapolation"
    parallel = (threads or default_threads()) >= 2
    # a function of the structure (the build decides from the same structure whether it can)
    may_block = (network_blocks and integrator == "extrapolation" and formulation in ("auto", "series")
                 and order <= LINES_MAX_ORDER and _may_block(system))
    key = system.structure_key("directional-v4", formulation, integrator, names, order, batch, RHS_BATCH,
                               options_key, f"tc-opt{TIME_COEFFICIENTS_OPT_LEVEL}", f"lines-to{LINES_MAX_ORDER}",
                               *(("staged",) if may_stage else ()), *(("blocks-v1",) if may_block else ()))

    def build_blocked():
        """The integrator with the networks as blocks, or None where they cannot be (a
        time-dependent right-hand side among them: its time coefficients need a Taylor integrator)."""
        from .network_blocks import blocked_jet_ode, blocked_system, compile_blocked
        from .series_jets import Unsupported

        t = time.perf_counter()
        blocked = blocked_system(system)
        if blocked is None:
            return None
        par_series = {system.par_names.index(p): w_index[p] for p in par_names}
        try:
            ode = blocked_jet_ode(system, blocked, order, par_series, kwargs)
        except Unsupported:
            if formulation == "series":
                raise
            return None
        t1 = time.perf_counter()
        rhs = compile_blocked(system, blocked, ode, order, RHS_BATCH, npar + 1 + len(par_names))
        n = system.n_states
        return DirectionalIntegrator(ta=None, n_orig=n, order=order, names=list(names), s_index=s_index,
                                     w_index=w_index, slices=[slice(j * n, (j + 1) * n) for j in range(order + 1)],
                                     batch=batch, formulate_seconds=t1 - t, compile_seconds=time.perf_counter() - t1,
                                     formulation="series", rhs=rhs, stages=1, network_blocks=len(blocked.blocks))

    def build():
        # time is a scalar input of the cfunc: time_jets cannot shift it, a Taylor integrator must
        timed = any(depends_on_time(f) for f in system.rhs)
        if may_block and not timed:
            di = build_blocked()
            if di is not None:
                return di
        t = time.perf_counter()
        ode, used, staged = None, "variational", None
        if formulation in ("auto", "series"):
            from .series_jets import Unsupported, decomposition, staged_jet_ode, taylor_jet_ode

            try:
                dec = decomposition(system, kwargs)
                par_series = {system.par_names.index(p): w_index[p] for p in par_names}
                staged = staged_jet_ode(system, dec, order, par_series) if may_stage else None
                ode = taylor_jet_ode(system, dec, order, par_series) if staged is None else None
                used = "series"
            except Unsupported:
                if formulation == "series":
                    raise
        if used == "variational":
            s = hy.par[s_index]
            subs = {hy.par[system.par_names.index(p)]: hy.par[system.par_names.index(p)] + s * hy.par[w_index[p]]
                    for p in par_names}
            ode = hy.var_ode_sys([(x, hy.subs(f, subs) if subs else f) for x, f in system.ode], [s], order=order)

        def single_stage():  # the jets' ODE in one piece (heyoka's Taylor integrator needs it)
            if ode is not None:
                return ode
            return list(zip(staged.variables, hy.subs(staged.second, dict(zip(staged.interface, staged.first)))))

        def compile_rhs(fns, variables):
            return hy.cfunc(fns, variables, compact_mode=True, batch_size=RHS_BATCH)

        t1 = time.perf_counter()
        kw = dict(kwargs)
        state0 = np.zeros((system.n_states * (1 if used == "variational" else order + 1), batch))
        rhs = None
        ta = None
        if integrator == "extrapolation" and used == "series" and order <= LINES_MAX_ORDER and not timed:
            if staged is not None:
                rhs, _ = compile_staged(staged, compile_rhs, parallel=parallel)
            else:
                eqs = list(ode)
                rhs = compile_rhs([f for _, f in eqs], [x for x, _ in eqs])
        elif integrator == "extrapolation":
            # two builds of one system, each mostly heyoka's decomposition and LLVM (partly
            # without the GIL): the Taylor integrator on another thread while this one compiles the cfunc
            kw["tol"] = tc_tolerance(order)
            whole = single_stage()

            def build_ta():
                return hy.taylor_adaptive_batch(whole, state0, opt_level=TIME_COEFFICIENTS_OPT_LEVEL, **kw)

            if staged is not None:
                rhs, (ta,) = compile_staged(staged, compile_rhs, extra=[build_ta], parallel=parallel)
            else:
                eqs = list(ode.sys) if used == "variational" else list(ode)
                rhs, ta = concurrently(lambda: compile_rhs([f for _, f in eqs], [x for x, _ in eqs]), build_ta,
                                       parallel=parallel)
        else:
            ta = hy.taylor_adaptive_batch(ode, state0, **kw)
        if rhs is not None and rhs.is_time_dependent and ta is None:
            raise RuntimeError("the jets' right-hand side depends on time, which the system's did not show")
        if ta is not None and ta.order < order:  # the final time Taylor coefficients need powers 0..order
            raise RuntimeError(f"heyoka's Taylor order {ta.order} at tolerance {kw['tol']:g} is below {order}")
        n = system.n_states
        slices = ([ta.get_vslice(order=j) for j in range(order + 1)] if used == "variational"
                  else [slice(j * n, (j + 1) * n) for j in range(order + 1)])
        return DirectionalIntegrator(ta=ta, n_orig=n, order=order, names=list(names),
                                     s_index=s_index, w_index=w_index, slices=slices, batch=batch,
                                     formulate_seconds=t1 - t, compile_seconds=time.perf_counter() - t1,
                                     formulation=used, rhs=rhs, stages=1 if staged is None else 2)

    return cache.get(key, build)


#: heyoka evaluates a compiled function's columns in SIMD batches of its batch size
#: (:data:`RHS_BATCH`) and the rest one column at a time, in scalar code: on siren_lander3d's
#: order-6 jets (this AVX2 host, 2 threads) 1 column cost 18 us, 3 45 us, 4 59 us, 5 77 us, and 8
#: (one batch) 46 us; 84 columns 318 us, 88 284 us. So columns are padded, with copies of the
#: last one, to a whole batch when at least this many would be left over (at order 4: 4 columns
#: 42 us, 5 53 us, 8 30 us). The padding's results are dropped; a column's value does not depend
#: on its neighbours (the evaluation is pointwise).
PAD_FROM = 3
#: From this many (padded) columns an evaluation of the jets' compiled right-hand side is spread
#: over heyoka's threads (``batch_parallel=True``), whatever heyoka's own cost model says. That
#: model counts the entries of the compiled decomposition, and heyoka's compact mode fuses up to
#: ~200 operations into one entry (its "composite" functions), so it undercounts the work and
#: keeps calls of tens of columns on one thread. Measured on siren_lander3d (2 threads, one
#: evaluation, heyoka's choice -> threaded): m = 6, k = 2, 21 columns, 81-82 -> 52-64 us; m = 8,
#: k = 2, 36 columns, 97-99 -> 74-86 us; each stage of m = 4, k = 4, 36 columns: 144-153 -> 96-100
#: us for the two. From two batches (one per thread); a column's value does not depend on the
#: thread that computes it, so neither do the coefficients.
PARALLEL_FROM = 2 * RHS_BATCH


class _Columns:
    """Evaluations of the jets' compiled right-hand side ``rhs`` on ``N`` columns, padded as
    :data:`PAD_FROM` says: ``padded(A)`` gives an array of the padded width (the parameters,
    padded once per column set: a network's weights are thousands of rows per column), and
    ``ev(Y, P_padded, t)`` returns ``rhs`` on the ``N`` columns of ``Y`` (time ``t`` where ``rhs``
    depends on it)."""

    def __init__(self, rhs, N: int):
        self.rhs = rhs
        self.N = int(N)
        rest = self.N % RHS_BATCH
        self.pad = RHS_BATCH - rest if rest >= PAD_FROM else 0
        self.timed = bool(rhs.is_time_dependent)
        #: every call evaluates the same N + pad columns: threaded or heyoka's choice, decided once
        self.kw = {"batch_parallel": True} if self.N + self.pad >= PARALLEL_FROM else {}

    def padded(self, A: np.ndarray) -> np.ndarray:
        if not self.pad:
            return np.ascontiguousarray(A)
        out = np.empty((A.shape[0], self.N + self.pad))
        out[:, : self.N] = A
        out[:, self.N:] = A[:, -1:]
        return out

    def __call__(self, Y: np.ndarray, P: np.ndarray, t: float | None = None) -> np.ndarray:
        Yp = self.padded(Y)
        out = np.empty_like(Yp)
        if self.timed:
            self.rhs(Yp, pars=P, outputs=out, time=np.full(Yp.shape[1], t), **self.kw)
        else:
            self.rhs(Yp, pars=P, outputs=out, **self.kw)
        return out[:, : self.N] if self.pad else out


def _evaluator(rhs, cols: dict) -> tuple[_Columns, np.ndarray]:
    """The column set's evaluator and its padded parameters (made once per column set)."""
    ev = _Columns(rhs, cols["P"].shape[1])
    if cols.get("P_padded") is None:
        cols["P_padded"] = ev.padded(cols["P"][: rhs.nparams])
    return ev, cols["P_padded"]


class DirectionalFlow:
    """The flow's expansion at the current time, from lattice-direction jets.

    The lattice's scales are chosen by :func:`balanced_scales` from the pilot's jets at the
    first :meth:`propagate_to` (see the module docstring); every recovery is checked against
    the pilot. ``recovery_check`` holds the largest relative disagreement seen so far.
    The direction batches are integrated on ``threads`` threads (default: every core this
    process may use, :func:`default_threads`); the coefficients do not depend on it.
    """

    def __init__(self, system: System, di: DirectionalIntegrator, problem, threads: int | None = None,
                 integrator: str = "extrapolation", taylor=None, cache=None):
        if integrator not in JET_INTEGRATORS:
            raise ValueError(f"integrator must be one of {', '.join(JET_INTEGRATORS)} (got {integrator!r})")
        self.system = system
        self.threads = int(threads) if threads else default_threads()
        #: the Taylor batch integrator of the jets (the batches' and the time coefficients' source), or
        #: None: the time coefficients come from ``di.rhs`` along lines (:mod:`ettcli.engine.time_jets`)
        self._ta = di.ta
        self._tas = [di.ta] if di.ta is not None else []
        #: ``taylor()`` -> a Taylor batch integrator of the same jets, built or loaded only if the lines'
        #: coefficients fail the self-check (then it replaces them)
        self._taylor = taylor
        #: where the final time Taylor coefficients came from: "taylor", "lines", "lines, then taylor"
        self.time_coefficients_source = "taylor" if di.ta is not None else "lines"
        self.lines_check = 0.0  # the two sets of lines' disagreement (relative), the largest seen
        self.problem = problem
        self.di = di
        if (integrator == "extrapolation") != (di.rhs is not None):
            raise ValueError(f"the integrator was built for {'extrapolation' if di.rhs is not None else 'taylor'}, "
                             f"not {integrator!r}")
        self.integrator = integrator
        m, k = len(di.names), di.order
        self.m, self.k = m, k
        self.dirs = lattice(m, k)  # in scaled variables d / scales
        self.pinv = lattice_recovery(m, k, cache)  # the cache: from RECOVERY_CACHE_FROM directions
        self.pilot_dirs = pilot_directions(m, di.batch)  # physical
        self.scales: np.ndarray | None = None
        self.recovery_check = 0.0
        self.recover_seconds = 0.0  # time spent in the recoveries and their self-checks
        #: time spent on the final time Taylor coefficients outside :meth:`propagate_to`: along
        #: lines (:meth:`state_time_polys`: evaluations of the jets' right-hand side), or the
        #: fallback Taylor integrator's zero-length steps. The integration's own work: a Taylor
        #: integrator built with the right-hand side takes those steps inside :meth:`propagate_to`
        self.time_coefficients_seconds = 0.0
        self.stats = ExtrapolationStats()  # the extrapolation integrator's steps and evaluations
        self.time = problem.t0
        self._pilot = self._columns(self.pilot_dirs)
        self._lattice = None

    def _columns(self, phys_dirs: np.ndarray) -> dict:
        """The jets' initial states and parameters of ``phys_dirs``, one column per direction."""
        di, sysm, pb = self.di, self.system, self.problem
        n, N = di.n_orig, len(phys_dirs)
        n_par = di.n_pars
        base = np.zeros(n_par)
        base[: min(n_par, len(pb.pars))] = pb.pars[:n_par]
        Y = np.zeros((di.n_rows, N))
        Y[:n] = pb.x0[:, None]
        first = np.zeros((n, N))
        P = np.repeat(base[:, None], N, axis=1)
        for j, name in enumerate(di.names):
            if name in sysm.state_names:
                first[sysm.state_names.index(name)] = phys_dirs[:, j]
            elif di.w_index[name] < n_par:
                P[di.w_index[name]] = phys_dirs[:, j]
        Y[di.slices[1]] = first
        return {"Y": Y, "P": P, "t": float(pb.t0), "h": None}

    def _integrators(self, n: int) -> list:
        """``n`` independent integrators: the cached one, then shallow copies (heyoka copies the
        compiled code by reference: ~10 ms each), kept for the flow's later propagations."""
        while len(self._tas) < n:
            self._tas.append(copy.copy(self._ta))
        return self._tas[:n]

    def _run_one(self, ta, cols: dict, b: int, t: float | None) -> np.ndarray:
        """Batch ``b`` of ``cols`` (its lanes padded with repeats): integrated from ``cols['t']`` to
        ``t`` by the Taylor method and saved back (``t`` None: not moved); returns its time
        Taylor coefficients at the end, ``(n_eq, order + 1, lanes)``."""
        import heyoka as hy

        B = self.di.batch
        N = cols["Y"].shape[1]
        idx = np.arange(b * B, (b + 1) * B) % N
        ta.state[:] = cols["Y"][:, idx]
        ta.pars[:] = cols["P"][:, idx]
        ta.set_time(np.full(B, cols["t"]))
        if t is not None:
            ta.propagate_until(t)
            res = ta.propagate_res
            if any(r[0] != hy.taylor_outcome.time_limit for r in res):
                raise NumericalError(f"{self.problem.where_dynamics} the directional variational integration "
                                     f"stopped before t = {t:.17g}: {[r[0] for r in res]}")
            keep = np.arange(b * B, (b + 1) * B) < N  # the padding lanes are repeats
            cols["Y"][:, idx[keep]] = ta.state[:, keep]
        ta.step(max_delta_t=[0.0] * B, write_tc=True)
        return ta.tc.copy()

    def _batched(self, cols: dict, t: float | None) -> np.ndarray:
        """Every batch of ``cols`` through :meth:`_run_one` on ``self.threads`` threads (each
        with its own integrator; heyoka releases the GIL): ``(n_eq, order + 1, n_dirs)``. Each
        batch is computed alone by identical code, so the result does not depend on the threads."""
        N = cols["Y"].shape[1]
        nb = -(-N // self.di.batch)
        workers = max(1, min(self.threads, nb))
        tcs: list = [None] * nb
        if workers == 1:
            for b in range(nb):
                tcs[b] = self._run_one(self._ta, cols, b, t)
        else:
            tas = self._integrators(workers)
            errors: list[BaseException] = []
            stop = threading.Event()

            def work(w: int) -> None:
                try:
                    for b in range(w, nb, workers):
                        if stop.is_set():
                            return
                        tcs[b] = self._run_one(tas[w], cols, b, t)
                except BaseException as exc:  # re-raised in the calling thread (Ctrl-C there too)
                    errors.append(exc)
                    stop.set()

            pool = Workers(work, range(1, workers), stop)  # waited for through Ctrl-C (ettcli/workers.py)
            pool.start()
            work(0)  # the calling thread takes its share (a Ctrl-C in it is re-raised below)
            pool.wait()  # the others stop after their current batch
            if errors:
                raise errors[0]
        return np.concatenate(tcs, axis=2)[:, :, :N]

    @contextlib.contextmanager
    def _heyoka_threads(self):
        """heyoka's thread count set to ``self.threads`` while the compiled right-hand side runs
        (process-global: restored after)."""
        import heyoka as hy

        before = hy.get_nthreads()
        if self.threads != before:
            hy.set_nthreads(self.threads)
        try:
            yield
        finally:
            if self.threads != before:
                hy.set_nthreads(before)

    def _extrapolate(self, cols: dict, t: float) -> None:
        """Every column of ``cols`` from ``cols['t']`` to ``t`` at once by extrapolation, the jets'
        compiled right-hand side evaluated on all of them (heyoka's threads: ``self.threads``)."""
        ev, P = _evaluator(self.di.rhs, cols)

        def f(tt, Y):
            return ev(Y, P, tt)

        with self._heyoka_threads():
            Y, h, seen, st = extrapolate(f, cols["t"], t, np.ascontiguousarray(cols["Y"]),
                                         self.system.options.tolerance, h=cols["h"], scale=cols.get("scale"),
                                         where=f"{self.problem.where_dynamics} the directional jets")
        self.stats.add(st)
        cols["Y"], cols["h"], cols["scale"] = Y, h, seen

    def _time_coefficients(self, cols: dict, checked: bool = True) -> np.ndarray | None:
        """The columns' time Taylor coefficients at their instant from the compiled right-hand side
        (:func:`~ettcli.engine.time_jets.time_coefficients`), ``(n_eq, order + 1, n_dirs)``, or None
        when they are not accurate enough: computed twice, through two sets of lines at the same
        time scale ``T`` (``offset`` 0 and 1: other angles, other rounding; the second's is the
        larger), each time power of each state must agree to
        :data:`LINES_TOLERANCE` of its own largest balanced term, floored at 1e-3 of the state's
        largest balanced term of any power (a part that small moves the state by that little).
        ``checked=False``: computed once, unchecked (the lattice's, which the recovery's
        self-check compares with the pilot's checked ones: :meth:`state_time_polys`)."""
        t0 = time.perf_counter()
        try:
            return self._lines_coefficients(cols, checked)
        finally:
            self.time_coefficients_seconds += time.perf_counter() - t0

    def _lines_coefficients(self, cols: dict, checked: bool) -> np.ndarray | None:
        rhs, di = self.di.rhs, self.di
        ev, P = _evaluator(rhs, cols)  # P: padded (the lines' copies of it too); F pads Y
        n, k = di.n_orig, di.order
        scale = cols.get("scale")
        row_scale = np.asarray(scale)[:n] if scale is not None else np.abs(cols["Y"][:n]).max(axis=1)
        used: dict = {}

        def time_scale(first_jets, velocity):
            used["T"] = balancing_time_scale(first_jets, velocity, row_scale)
            return used["T"]

        def F(Y, Pc):
            return ev(Y, Pc)  # ev.padded makes the contiguous (padded) copy

        rows = sorted(w for w in di.w_index.values() if w < rhs.nparams)
        with self._heyoka_threads():
            a = time_coefficients(F, cols["Y"], P, rows, n, k, time_scale=time_scale)
            if k < 2 or not checked:  # k < 2: no lines, exact recurrences
                return a
            b = time_coefficients(F, cols["Y"], P, rows, n, k, time_scale=used["T"], offset=1)
        T = used["T"]
        N = a.shape[2]
        A = a.reshape(k + 1, n, k + 1, N) * T[None, None, None, :] ** np.arange(k + 1)[None, None, :, None]
        D = (b - a).reshape(k + 1, n, k + 1, N) * T[None, None, None, :] ** np.arange(k + 1)[None, None, :, None]
        part = np.abs(A).max(axis=(0, 3))  # (n, power): each time power's largest balanced term
        row = part.max(axis=1, keepdims=True)
        dev = np.abs(D).max(axis=(0, 3))
        bound = LINES_TOLERANCE * np.maximum(part, 1e-3 * row)
        worst = float(np.max(np.where(bound > 0, dev / np.where(bound > 0, bound, 1.0), np.where(dev > 0, np.inf, 0))))
        self.lines_check = max(self.lines_check, worst * LINES_TOLERANCE)
        return a if worst <= 1.0 else None

    def _run(self, cols: dict, t: float) -> np.ndarray:
        """Integrate ``cols`` to ``t``; its time Taylor coefficients there, ``(n_eq, order + 1, n_dirs)``."""
        if self.integrator == "extrapolation":
            self._extrapolate(cols, t)
            cols["t"] = float(t)  # the Taylor integrator's zero-length step below starts at the columns' time
            if self._ta is not None:
                tc = self._batched(cols, None)
            else:  # the jets alone; their time derivatives when state_time_polys asks for them
                tc = np.zeros((cols["Y"].shape[0], self.k + 1, cols["Y"].shape[1]))
                tc[:, 0, :] = cols["Y"]
        else:
            tc = self._batched(cols, t)
        cols["t"] = float(t)
        return tc

    def propagate_to(self, t: float) -> None:
        self._tc_pilot = self._run(self._pilot, t)
        if self._lattice is None:
            if not np.all(np.isfinite(self._tc_pilot)):
                self._tc = self._tc_pilot  # finite() reports it
                self.time = t
                return
            self.scales = balanced_scales(self._pure())
            self._lattice = self._columns(self.dirs * self.scales[None, :])
            # the lattice starts at t0 as the pilot did: its first step, the pilot's first accepted
            # one (the pilot's last size is one near t: at m = 6, k = 6 it cost the lattice two
            # rejected steps of 73 evaluations each, 19 accepted either way)
            self._lattice["h"] = self.stats.first_step or self._pilot["h"]
        self._tc = self._run(self._lattice, t)
        self.time = t

    def _pure(self) -> np.ndarray:
        """``|c_{r, j e_i}|`` of the states at the current time, ``(n, m, k)``, from the pilot's axes."""
        tc = self._tc_pilot
        return np.stack([np.abs(tc[self.di.slices[j], 0, : self.m]) * self.di.jet_factor(j)
                         for j in range(1, self.k + 1)], axis=2)

    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self._tc)) and np.all(np.isfinite(self._tc_pilot)))

    def _jets(self, tc: np.ndarray, power: int, top: int) -> np.ndarray:
        return np.stack([tc[self.di.slices[j], power, :].T * self.di.jet_factor(j) for j in range(top + 1)])

    def state_polys(self) -> np.ndarray:
        """States as polynomials in ``d`` over ``basis(m, k)``."""
        t = time.perf_counter()
        coeffs = self._recover(self._jets(self._tc, 0, self.k), self.k)
        self._check(coeffs, self._jets(self._tc_pilot, 0, self.k), self.k, "")
        self.recover_seconds += time.perf_counter() - t
        return coeffs

    def state_time_polys(self) -> np.ndarray:
        """States as polynomials in ``(d, dt)`` over ``basis(m + 1, k)``.

        Without a Taylor integrator the time coefficients come from lines
        (:meth:`_time_coefficients`, computed here, when first needed); if they fail their own
        two-set check or the recovery's self-check, the Taylor integrator (``taylor``, built or
        loaded then) gives them instead."""
        if self._ta is None and self.integrator == "extrapolation":
            # the two-set check on the pilot's few columns; the lattice's (most of the cost: at
            # m = 8, k = 6 1,716 columns against 10) computed once, and checked through the
            # recovery's self-check below, which compares the polynomial recovered from them with
            # the pilot's checked coefficients (other directions, other rounding) at every time power
            tc_pilot = self._time_coefficients(self._pilot)
            tc = self._time_coefficients(self._lattice, checked=False) if tc_pilot is not None else None
            check = self.recovery_check
            if tc is not None:
                self._tc, self._tc_pilot = tc, tc_pilot
                try:
                    return self._state_time_polys()
                except NumericalError:
                    if self._taylor is None:
                        raise
            elif self._taylor is None:
                raise NumericalError(f"{self.problem.where_dynamics} the jets' time coefficients from the compiled "
                                     f"right-hand side disagree between two sets of lines by {self.lines_check:.2e} "
                                     f"(bound {LINES_TOLERANCE:g}); expand with settings.engine.jet_integrator: taylor")
            log.info("the jets' time coefficients from lines are not accurate enough here (%.1e); using their "
                     "Taylor integrator", self.lines_check)
            self.recovery_check = check
            self._ta = self._taylor()
            self._tas = [self._ta]
            self.time_coefficients_source = "lines, then taylor"
            t = time.perf_counter()
            self._tc = self._batched(self._lattice, None)
            self._tc_pilot = self._batched(self._pilot, None)
            self.time_coefficients_seconds += time.perf_counter() - t
        return self._state_time_polys()

    def _state_time_polys(self) -> np.ndarray:
        m, k = self.m, self.k
        t = time.perf_counter()
        big = basis(m + 1, k)
        X = np.zeros((self.di.n_orig, big.n_terms))
        for i in range(k + 1):  # power of dt
            sub = basis(m, k - i)
            # recover degree <= k - i in d with the order-k lattice (unisolvent for all lower degrees)
            coeffs = self._recover(self._jets(self._tc, i, k - i), k - i)
            self._check(coeffs, self._jets(self._tc_pilot, i, k - i), k - i, f" (dt^{i} part)" if i else "")
            ex = np.hstack([sub.exponents, np.full((sub.n_terms, 1), i)])
            X[:, big.index(ex)] = coeffs
        self.recover_seconds += time.perf_counter() - t
        return X

    def _recover(self, jets: np.ndarray, top: int) -> np.ndarray:
        """Coefficients of degree <= ``top`` from ``jets[j]`` (n_dir, n_out), the degree-j jets."""
        b = basis(self.m, self.k)
        sub = basis(self.m, top)
        out = np.zeros((jets.shape[2], sub.n_terms))
        out[:, 0] = jets[0].mean(axis=0)
        inv_scale = 1.0 / np.prod(self.scales[None, :] ** b.exponents, axis=1)
        for j in range(1, top + 1):
            sl = b.degree_slices[j]
            out[:, sub.degree_slices[j]] = (self.pinv[j] @ jets[j]).T * inv_scale[sl]
        return out

    def _check(self, coeffs: np.ndarray, pilot_jets: np.ndarray, top: int, part: str) -> None:
        """Compare the recovered homogeneous parts with the pilot's jets; raise above the bound."""
        if top < 1:
            return
        sub = basis(self.m, top)
        # per output: the largest coefficient of degree >= 1, floored at the rounding of its
        # constant (a state that does not depend on d has only rounding-noise coefficients)
        size = np.maximum(np.abs(coeffs[:, 1:]).max(axis=1), 16 * np.finfo(float).eps * np.abs(coeffs[:, 0]))
        worst = np.zeros(len(size))
        for j in range(1, top + 1):
            sl = sub.degree_slices[j]
            V = np.prod(self.pilot_dirs[:, None, :] ** sub.exponents[sl][None, :, :], axis=2)
            dev = np.abs(V @ coeffs[:, sl].T - pilot_jets[j]).max(axis=0)
            worst = np.maximum(worst, dev)
        rel = np.where(size > 0, worst / np.where(size > 0, size, 1.0), np.where(worst > 0, np.inf, 0.0))
        r = int(np.argmax(rel))
        self.recovery_check = max(self.recovery_check, float(rel[r]))
        if rel[r] > RECOVERY_TOLERANCE:
            name = self.system.state_names[r] if r < len(self.system.state_names) else f"state {r}"
            raise NumericalError(
                f"{self.problem.where_dynamics} the directional-jet recovery failed its self-check: the "
                f"coefficients of {name}{part} disagree with independent jets by {rel[r]:.2e} of its largest "
                f"coefficient (bound {RECOVERY_TOLERANCE:g}); the map is not written. Expand with "
                "settings.engine.jets: multivariate")
