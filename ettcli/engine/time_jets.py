"""The jets' time Taylor coefficients at one instant, from the jets' right-hand side alone.

The event map needs, at the final instant, the bivariate Taylor coefficients

    z(tau, s) = x(t + tau; x0 + s v) = sum_{i + j <= k} c_{i,j} tau^i s^j

of every direction's trajectory (:meth:`~ettcli.engine.jets.DirectionalFlow.state_time_polys`):
the jets ``c_{0,j}`` (the state of the jets' ODE) and their time derivatives. A Taylor
integrator of the jets' ODE computes them in one zero-length step, but it is a second compiled
build of a large system (on the SIREN closed loop at k = 6 it is as large as the compiled
right-hand side: twice the compile time, the cache entry and its load). Here they come from the
right-hand side ``F`` that the extrapolation integrator already evaluates: ``F`` maps the
s-series of a state to the s-series of ``f`` of it (truncated Taylor arithmetic in ``s``,
:mod:`ettcli.engine.series_jets`), and ``z' = f(z)`` gives, power by power in ``tau``,

    c_{i+1, j} = g^{(i)}_{i, j} / (i + 1),    g^{(i)} = f(z^{(i)}),  z^{(i)} = sum_{i' <= i} c_{i',.} tau^i',

(the ``tau^i`` coefficient of ``f`` of the truncated ``z^{(i)}`` is exact: it depends on the
powers ``<= i`` only). The bivariate ``g^{(i)}`` is read from univariate evaluations along lines
``s = sigma cos(theta)``, ``tau = sigma T sin(theta)``: ``F`` on the sigma-series of ``z^{(i)}``
along a line returns, at sigma-power ``r``, the homogeneous part
``sum_{i'} g_{i', r-i'} cos^{r-i'} (T sin)^{i'}``. Its powers ``i' < i`` are known from the rounds
before (``g_{i', .}`` of ``z^{(i)}`` is that of ``z^{(i')}``) and are subtracted; the
``r - i + 1 <= k - i`` unknown ones (the wanted ``g_{i, r-i}`` and the powers above ``i``, which
the truncation of ``z`` makes differ from ``f(z)``'s) are separated by ``k - i`` lines
``theta_l = pi l / (k - i + 1)`` (the lattice trick of :mod:`ettcli.engine.jets` in the two
variables ``(s, tau)``; these matrices have condition numbers 1 to 8 for ``k <= 6``, 27 at
``k = 8``). A second set, ``theta_l = pi (l + 1/2) / (k - i + 2)`` (``offset=1``: as symmetric
about ``pi / 2``, more closely spaced, conditioning 13 at ``k = 6`` and 44 at ``k = 8``), gives
the same coefficients through other lines (both sets hold ``pi / 2`` when ``k - i`` is odd) and
other rounding: the engine's accuracy check compares the two. The expanded parameters'
direction components scale with ``cos(theta)`` on a line (the dynamics see ``p + s w``). ``T``,
per column, balances the two variables: the time shift that moves the state, row-normalised, as
far as a unit step in ``s``.

Cost: ``1 + k (k - 1) / 2`` evaluations of ``F`` per column (at k = 6, 16 against the ~3,000 of
the integration; 26 when every round solved for all ``r + 1`` powers on ``k`` lines). Exact in
exact arithmetic; in floating point each coefficient carries the rounding of ``F`` times the
lines' conditioning, like the directions' recovery. Needs an autonomous right-hand side (time enters ``f`` as a scalar, not as
a series): for a time-dependent one the engine builds the Taylor integrator instead.
``tests/test_time_jets.py`` checks this against a closed form (``x' = x^2``) and against
heyoka's Taylor coefficients.
"""

from __future__ import annotations

import functools
from typing import Callable

import numpy as np

__all__ = ["time_coefficients", "line_matrices", "balancing_time_scale"]


def line_matrices(k: int, offset: int = 0) -> tuple[tuple[np.ndarray, tuple[np.ndarray, ...]], ...]:
    """Per round ``i = 1..k-1``: the round's ``k - i`` line angles
    ``theta_l = pi (l + offset / 2) / (k - i + 1 + offset)`` (``l = 1..k-i``, all off ``tau = 0``,
    symmetric about ``pi / 2``; ``offset`` 0 or 1, see the module's docstring) and, for each
    degree ``r = i..k-1``, the left inverse of ``A[l, q] = cos^(r-i-q)(theta_l) sin^(i+q)(theta_l)``
    (``(k - i) x (r - i + 1)``: the columns of the unknown powers ``i' = i + q``). Entry ``i - 1``
    is round ``i``. Computed once per ``(k, offset)`` (every expansion calls it three times); the
    arrays are read-only."""
    if offset not in (0, 1):
        raise ValueError(f"offset must be 0 or 1 (got {offset!r})")
    return _line_matrices(int(k), int(offset))


@functools.lru_cache(maxsize=32)
def _line_matrices(k: int, offset: int) -> tuple:
    rounds = []
    for i in range(1, k):
        L = k - i
        theta = np.pi * (np.arange(1, L + 1) + offset / 2) / (L + 1 + offset)
        c, s = np.cos(theta), np.sin(theta)
        inverses = []
        for r in range(i, k):
            q = np.arange(r - i + 1)
            A = c[:, None] ** (r - i - q)[None, :] * s[:, None] ** (i + q)[None, :]
            inverses.append(np.linalg.pinv(A))
        for arr in (theta, *inverses):
            arr.flags.writeable = False  # shared by every caller
        rounds.append((theta, tuple(inverses)))
    return tuple(rounds)


def time_coefficients(F: Callable[[np.ndarray, np.ndarray], np.ndarray], Y: np.ndarray, P: np.ndarray,
                      direction_rows: list[int], n: int, k: int,
                      time_scale: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                      offset: int = 0) -> np.ndarray:
    """The time Taylor coefficients of the jets ``Y`` at their instant: ``(n (k+1), k+1, N)``.

    ``F(Y, P)``: the jets' right-hand side on columns (``Y`` ``(n (k+1), N)``, rows ``j n + q``: the
    ``s^j`` coefficient of state ``q``; ``P`` the columns' parameters), autonomous. ``direction_rows``:
    the rows of ``P`` that hold expanded parameters' direction components (scaled in place for each
    line when ``P`` is a writeable C-contiguous float array, and restored before this returns or
    raises: no other thread may read ``P`` meanwhile). Entry ``[j n + q, i, c]`` is ``c_{i,j}`` of state
    ``q`` in column ``c`` for ``i + j <= k``, and 0 outside that triangle (never needed: a map of
    order ``k`` uses ``tau^i s^j`` with ``i + j <= k`` only).

    ``time_scale``: ``T`` per column (``(N,)``), or a function of the order-1 jets and the velocity
    (both ``(n, N)``) that returns it; default :func:`balancing_time_scale` with the columns' own
    largest ``|x_q|`` as the rows' scales. The lines' rounding
    is relative to the largest term ``|c_{i',j'}| T^i'`` of each degree: a time power much smaller
    than the others in that measure is computed less accurately relative to itself, which the
    caller checks (:meth:`~ettcli.engine.jets.DirectionalFlow._time_coefficients`: the two sets of
    lines). ``offset``: which set of lines (:func:`line_matrices`).
    """
    Y = np.asarray(Y, dtype=float)
    N = Y.shape[1]
    C = np.zeros((k + 1, k + 1, n, N))  # C[i, j]: the tau^i s^j coefficient
    C[0] = Y.reshape(k + 1, n, N)
    out = np.zeros((n * (k + 1), k + 1, N))
    out[:, 0, :] = Y
    if k == 0:
        return out
    F0 = np.asarray(F(Y, P)).reshape(k + 1, n, N)  # g_{0, j} for every j: the tau^0 part of f
    C[1, :k] = F0[:k]
    if k >= 2:
        if time_scale is None:
            T = balancing_time_scale(C[0, 1], C[1, 0], np.abs(C[0, 0]).max(axis=1))
        elif callable(time_scale):
            T = np.asarray(time_scale(C[0, 1], C[1, 0]), dtype=float)
        else:
            T = np.asarray(time_scale, dtype=float)
        if T.shape != (N,) or not np.all(np.isfinite(T) & (T > 0)):
            raise ValueError(f"time_scale must be {N} positive finite numbers")
        rows = list(direction_rows)
        # one line at a time, on the parameters themselves (a network's weights are parameters:
        # thousands of rows per column; a copy of them cost 0.03 s a call at m = 8, k = 6), their
        # direction rows scaled by cos(theta) for each line and restored, bit for bit, at the end
        P_line = np.ascontiguousarray(P, dtype=float)
        if rows and (P_line is not P or not P_line.flags.writeable):
            P_line = P_line.copy()  # not the caller's array (or read-only): scale a copy
        saved = P_line[rows].copy()
        try:
            _rounds(F, C, P_line, saved, rows, T, n, N, k, offset)
        finally:
            P_line[rows] = saved
    for i in range(1, k + 1):
        for j in range(k + 1 - i):
            out[j * n:(j + 1) * n, i, :] = C[i, j]
    return out


def _rounds(F, C, P_line, P_rows, rows, T, n, N, k, offset) -> None:
    """The rounds ``i = 1..k-1`` of :func:`time_coefficients`, filling ``C[i + 1]``."""
    for i, (theta, inverses) in enumerate(line_matrices(k, offset), start=1):
        cs, sn = np.cos(theta), np.sin(theta)
        Ts = T[None, None, :] * sn[:, None, None]  # (lines, 1, columns)
        # the sigma-series along each line of z^(i), tau-powers <= i, sigma-degrees <= k - 1
        # (the degrees used): W_r = sum_i' c_{i', r-i'} cos^(r-i') (T sin)^i'
        W = np.zeros((len(theta), k + 1, n, N))
        for ip in range(i + 1):
            for j in range(k - ip):
                W[:, ip + j] += C[ip, j][None, :, :] * (cs[:, None, None] ** j) * Ts ** ip
        vals = np.empty((len(theta), k + 1, n, N))
        for line in range(len(theta)):
            if rows:
                P_line[rows] = P_rows * cs[line]
            vals[line] = np.asarray(F(W[line].reshape((k + 1) * n, N), P_line)).reshape(k + 1, n, N)
        for j in range(k - i):  # c_{i+1, j} for j <= k - i - 1: degree r = i + j <= k - 1
            r = i + j
            # the known powers i' < i of this degree (g_{i', r-i'} = (i' + 1) c_{i'+1, r-i'}, found
            # in earlier rounds) leave the unknown ones i' = i..r: the wanted g_{i, j} T^i and the
            # powers > i of f(z^(i)), which z's truncation makes different from f(z)'s
            R = vals[:, r].copy()
            for ip in range(i):
                R -= (ip + 1) * C[ip + 1, r - ip][None, :, :] * (cs[:, None, None] ** (r - ip)) * Ts ** ip
            u_i = np.tensordot(inverses[j][0], R, axes=(0, 0))  # g_{i, j} T^i, (q, c)
            C[i + 1, j] = u_i / T[None, :] ** i / (i + 1)


def balancing_time_scale(first_jets: np.ndarray, velocity: np.ndarray, row_scale: np.ndarray) -> np.ndarray:
    """``T`` per column: the time shift that moves the state, each row divided by ``row_scale``, as
    far (2-norm) as a unit step in ``s`` does. ``first_jets``, ``velocity``: ``(n, N)``, the order-1
    jets and ``f`` (the order-0 right-hand side). 1 where either vanishes."""
    S = np.asarray(row_scale, dtype=float)
    live = S > 0
    w = np.where(live, 1.0 / np.where(live, S, 1.0), 0.0)[:, None]
    num = np.linalg.norm(first_jets * w, axis=0)
    den = np.linalg.norm(velocity * w, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        T = num / den
    return np.where(np.isfinite(T) & (T > 0), T, 1.0)

