"""Partial map inversion: solve ``F(d, y) = 0`` for ``y(d)`` as a truncated polynomial.

This is the exact map-inversion algorithm of Berz (Modern Map Methods in Particle Beam
Physics, 1999, ch. 2.3.1) restricted to the rows that are swapped. Write

    F(d, y) = A_d d + A_y y + N(d, y),    N = terms of degree >= 2,

with ``F(0, 0) = 0``. If ``A_y`` is invertible (the implicit function theorem), the solution
``y(d)`` with ``y(0) = 0`` is the fixed point of

    y  <-  -A_y^{-1} (A_d d + N(d, y)).

Because ``N`` starts at degree 2, an iterate correct through degree ``j`` gives the next one
correct through degree ``j + 1``; ``k`` iterations are exact at order ``k``.

ett uses it twice: for the event time (``F`` is the event function along the flow, ``y`` is
``dt``, one row) and for boundary conditions fixed by a shooting problem (``y`` are the free
initial costates and the final time). The full inverse of a square map ``M`` is the special
case ``F(y, x) = M(x) - y`` (:func:`invert_map`).
"""

from __future__ import annotations

import numpy as np

from .polynomial import basis

__all__ = ["solve_implicit", "invert_map", "SingularJacobian"]


class SingularJacobian(ArithmeticError):
    """The linear part ``A_y`` cannot be inverted: the implicit function theorem fails."""

    def __init__(self, message: str, condition: float):
        super().__init__(message)
        self.condition = condition


def solve_implicit(F: np.ndarray, n_known: int, order: int, *, max_condition: float = 1e12) -> np.ndarray:
    """Solve ``F(d, y) = 0`` for ``y(d)``.

    Parameters
    ----------
    F:
        ``(r, n_terms)`` coefficients over ``basis(n_known + r, order)``; the first
        ``n_known`` variables are ``d``, the last ``r`` are the unknowns ``y``. ``F(0, 0)``
        must vanish (pass residuals through the caller's own tolerance check first).
    n_known:
        Number of known variables ``m``.
    order:
        Truncation order ``k``.
    max_condition:
        Largest accepted condition number of ``A_y``.

    Returns
    -------
    ``(r, n_terms)`` coefficients of ``y(d)`` over ``basis(n_known, order)``, with no
    constant term.
    """
    F = np.atleast_2d(np.asarray(F, dtype=np.float64))
    r = F.shape[0]
    m = n_known
    big = basis(m + r, order)
    small = basis(m, order)
    if F.shape[1] != big.n_terms:
        raise ValueError(f"solve_implicit: F has {F.shape[1]} terms, basis({m + r}, {order}) has {big.n_terms}")
    if np.any(F[:, 0] != 0.0):
        raise ValueError("solve_implicit: F(0, 0) must be zero")
    A_d = F[:, 1 : 1 + m]
    A_y = F[:, 1 + m : 1 + m + r]
    cond = np.linalg.cond(A_y) if r > 1 else (np.inf if A_y[0, 0] == 0.0 else 1.0)
    if not np.isfinite(cond) or cond > max_condition:
        raise SingularJacobian(f"the Jacobian of the swapped rows is singular (condition {cond:.3g})", cond)
    A_y_inv = np.linalg.inv(A_y)
    N = F.copy()
    N[:, : 1 + m + r] = 0.0  # drop constant and linear parts
    lin = np.zeros((r, small.n_terms))
    lin[:, 1 : 1 + m] = A_d
    subs = np.zeros((m + r, small.n_terms))
    subs[:m] = small.identity()
    y = np.zeros((r, small.n_terms))
    for _ in range(order):
        subs[m:] = y
        # one unknown (an event time): Horner in it, the same polynomial at a fraction of the cost
        comp = big.compose_last(N, y[0], small) if r == 1 else big.compose(N, subs, small)
        y = -A_y_inv @ (lin + comp)
    return y


def invert_map(M: np.ndarray, order: int, **kwargs) -> np.ndarray:
    """The inverse of a square map ``y = M(x)`` with ``M(0) = 0``: ``x = M^{-1}(y)``."""
    M = np.atleast_2d(np.asarray(M, dtype=np.float64))
    n = M.shape[0]
    src = basis(n, order)
    big = basis(2 * n, order)
    # F(y, x) = M(x) - y over variables (y, x)
    subs = np.zeros((n, big.n_terms))
    subs[:, 1 + n : 1 + 2 * n] = np.eye(n)
    F = src.compose(M, subs, big)
    F[:, 1 : 1 + n] -= np.eye(n)
    return solve_implicit(F, n, order, **kwargs)
