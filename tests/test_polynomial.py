"""Truncated polynomial algebra against an independent dict-of-monomials implementation."""

import itertools
import math

import numpy as np
import pytest

from ettcli.algebra.polynomial import Basis, basis


def to_dict(b: Basis, c):
    return {tuple(int(v) for v in e): float(x) for e, x in zip(b.exponents, c) if x != 0.0}


def dict_mul(p, q, order):
    out = {}
    for (ea, a), (eb, b) in itertools.product(p.items(), q.items()):
        e = tuple(i + j for i, j in zip(ea, eb))
        if sum(e) <= order:
            out[e] = out.get(e, 0.0) + a * b
    return out


def dict_compose(p, qs, order):
    """P(Q_1, ..., Q_n) by brute-force expansion of every monomial."""
    n_inner = len(next(iter(qs[0])))
    one = {(0,) * n_inner: 1.0}
    out = {}
    for e, c in p.items():
        term = one
        for var, power in enumerate(e):
            for _ in range(power):
                term = dict_mul(term, qs[var], order)
        for k, v in term.items():
            out[k] = out.get(k, 0.0) + c * v
    return out


def assert_dict_close(a, b, tol):
    keys = set(a) | set(b)
    for k in keys:
        assert abs(a.get(k, 0.0) - b.get(k, 0.0)) <= tol, (k, a.get(k), b.get(k))


@pytest.mark.parametrize("n,k", [(1, 5), (2, 4), (3, 3), (5, 4)])
def test_basis_counts_and_order(n, k):
    b = basis(n, k)
    assert b.n_terms == math.comb(n + k, k)
    assert (b.exponents[0] == 0).all()
    assert (np.diff(b.degrees) >= 0).all()  # graded
    if n:
        assert (b.exponents[1 : 1 + n] == np.eye(n, dtype=int)).all()  # degree 1 in variable order
    assert len({tuple(e) for e in b.exponents}) == b.n_terms
    for t in range(b.n_terms):
        assert b.index(b.exponents[t]) == t


@pytest.mark.parametrize("n,k", [(1, 5), (3, 3), (5, 4), (4, 8), (3, 22)])
def test_basis_tables_match_their_definitions(n, k):
    # the vectorised tables against a term-by-term reading of their definitions: within a degree
    # the order of itertools' multisets of variables; each term's parent is the term with one
    # power less of its first variable; factorials are prod_v a_v! (k = 22: the Python-int path)
    import itertools

    b = basis(n, k)
    ref = [np.zeros(n, dtype=int)]
    for deg in range(1, k + 1):
        for combo in itertools.combinations_with_replacement(range(n), deg):
            ref.append(np.bincount(np.array(combo), minlength=n))
    assert np.array_equal(b.exponents, np.array(ref))
    for t in range(1, b.n_terms):
        v = int(np.flatnonzero(b.exponents[t])[0])
        assert b.parent_var[t] == v
        assert np.array_equal(b.exponents[b.parent[t]] + np.eye(n, dtype=int)[v], b.exponents[t])
        assert b.factorials[t] == float(math.prod(math.factorial(int(a)) for a in b.exponents[t]))
    assert b.parent[0] == -1 and b.factorials[0] == 1.0


@pytest.mark.parametrize("n,k", [(2, 4), (3, 4), (4, 3)])
def test_mul_matches_brute_force(n, k):
    rng = np.random.default_rng(0)
    b = basis(n, k)
    p, q = rng.normal(size=(2, b.n_terms))
    # integers-valued random coefficients would be exact; with floats rounding is ~1e-15
    assert_dict_close(to_dict(b, b.mul(p, q)), dict_mul(to_dict(b, p), to_dict(b, q), k), 1e-12)


def test_compose_matches_brute_force():
    rng = np.random.default_rng(1)
    src, dst = basis(3, 4), basis(2, 4)
    P = rng.normal(size=src.n_terms)
    Q = rng.normal(size=(3, dst.n_terms))
    Q[:, 0] = 0.0
    got = src.compose(P, Q, dst)
    ref = dict_compose(to_dict(src, P), [to_dict(dst, q) for q in Q], 4)
    assert_dict_close(to_dict(dst, got), ref, 1e-11)


def test_compose_rejects_constant_terms():
    b = basis(1, 3)
    with pytest.raises(ValueError, match="constant term"):
        b.compose(b.unit(0), b.constant(1.0)[None, :], b)


def test_evaluate_matches_direct_sum():
    rng = np.random.default_rng(2)
    b = basis(4, 4)
    c = rng.normal(size=(3, b.n_terms))
    pts = rng.normal(size=(1000, 4))
    ref = np.stack([(c[o] * np.prod(pts[:, None, :] ** b.exponents[None], axis=2)).sum(1) for o in range(3)], 1)
    # chunk smaller than N exercises the chunk loop
    np.testing.assert_allclose(b.evaluate(c, pts, chunk=333), ref, rtol=1e-12, atol=1e-12)


def test_truncate_to_drops_high_orders():
    b4, b2 = basis(2, 4), basis(2, 2)
    c = np.arange(b4.n_terms, dtype=float)
    t = b4.truncate_to(c, b2)
    assert t.shape == (b2.n_terms,)
    assert (t == c[: b2.n_terms]).all()  # graded order: the low orders come first


@pytest.mark.parametrize("m, k", [(1, 3), (3, 4), (4, 6)])
def test_compose_last_equals_compose_with_identity_and_y(m, k):
    """Horner in the last variable gives the general composition's polynomial, and both agree
    with evaluating P(e, y(e)) directly at small e (truncation error ~|e|^(k+1))."""
    rng = np.random.default_rng(m * 10 + k)
    big, small = basis(m + 1, k), basis(m, k)
    P = rng.normal(size=(3, big.n_terms))
    y = rng.normal(size=small.n_terms)
    y[0] = 0.0
    fast = big.compose_last(P, y, small)
    slow = big.compose(P, np.vstack([small.identity(), y[None, :]]), small)
    # the same sums in another order: rounding, measured <= 5e-16 relative
    assert np.abs(fast - slow).max() < 1e-13 * np.abs(slow).max()
    e = rng.normal(size=(5, m)) * 1e-3
    direct = big.evaluate(P, np.hstack([e, small.evaluate(y[None, :], e)]))
    assert np.abs(small.evaluate(fast, e) - direct).max() < 1e-10  # the dropped degrees > k: measured 3e-12 at k = 3, 1e-15 at k = 6
    with pytest.raises(ValueError):
        big.compose_last(P, np.r_[1.0, y[1:]], small)  # a constant term would mix orders
