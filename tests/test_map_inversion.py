"""Partial and full map inversion against closed forms and the identity."""

import math

import numpy as np
import pytest

from ettcli.algebra.map_inversion import SingularJacobian, invert_map, solve_implicit
from ettcli.algebra.polynomial import basis


def test_inverse_of_x_plus_x2_is_catalan_series():
    # y = x + x^2  =>  x = sum_n (-1)^(n-1) C_(n-1) y^n, C the Catalan numbers (Lagrange inversion)
    k = 7
    M = np.zeros((1, k + 1))
    M[0, 1] = M[0, 2] = 1.0
    inv = invert_map(M, k)[0]
    catalan = [math.comb(2 * n, n) // (n + 1) for n in range(k)]
    ref = [0.0] + [(-1) ** (n - 1) * catalan[n - 1] for n in range(1, k + 1)]
    np.testing.assert_array_equal(inv, ref)


def test_inverse_composes_to_identity():
    rng = np.random.default_rng(3)
    b = basis(3, 4)
    M = rng.normal(scale=0.3, size=(3, b.n_terms))
    M[:, 0] = 0.0
    M[:, 1:4] += np.eye(3)
    Mi = invert_map(M, 4)
    for comp in (b.compose(M, Mi, b), b.compose(Mi, M, b)):
        np.testing.assert_allclose(comp, b.identity(), atol=1e-12)


def test_solve_implicit_closed_form_sqrt():
    # F(d, y) = y^2 + 2y - d = 0  =>  y = sqrt(1 + d) - 1 (the root with y(0) = 0)
    k = 6
    big = basis(2, k)
    F = np.zeros(big.n_terms)
    F[big.index([0, 2])] = 1.0
    F[big.index([0, 1])] = 2.0
    F[big.index([1, 0])] = -1.0
    y = solve_implicit(F[None], 1, k)[0]
    ref = [0.0] + [math.comb(2 * n, n) * (-1) ** (n + 1) / ((2 * n - 1) * 4**n) for n in range(1, k + 1)]
    np.testing.assert_allclose(y, ref, rtol=1e-15, atol=1e-15)


def test_singular_jacobian_is_reported():
    big = basis(2, 3)
    F = np.zeros(big.n_terms)
    F[big.index([1, 0])] = 1.0
    F[big.index([0, 2])] = 1.0  # no linear term in y: dF/dy = 0
    with pytest.raises(SingularJacobian):
        solve_implicit(F[None], 1, 3)
