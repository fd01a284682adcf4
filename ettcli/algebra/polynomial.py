"""Truncated multivariate polynomials on a fixed monomial basis.

A polynomial in ``n`` variables truncated at total degree ``k`` is a coefficient vector over
:class:`Basis` ``(n, k)``: every multi-index ``a`` with ``|a| <= k`` in *graded* order (the
zero index first, then degree 1 in variable order, then degree 2, ...). Coefficients are
Taylor coefficients, ``P(d) = sum_a c[a] * prod(d ** a)``. Arrays of polynomials carry the
term axis last: ``(..., n_terms)``.

Three operations are all the ETT engine needs:

* :meth:`Basis.mul`, the product truncated at degree ``k``;
* :meth:`Basis.compose`, ``P(Q_1(e), ..., Q_n(e))`` for inner polynomials ``Q_i`` *without a
  constant term* (so that truncating the result at degree ``k`` is exact);
* :meth:`Basis.evaluate`, fast evaluation at many points (chunked monomial recurrence and a
  matrix product).

Everything is vectorised numpy over precomputed index tables, which are built once per
``(n, k)`` and cached.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

__all__ = ["Basis", "basis"]


class Basis:
    """The monomials of total degree ``<= order`` in ``nvars`` variables, graded order."""

    def __init__(self, nvars: int, order: int):
        if nvars < 0 or order < 0:
            raise ValueError(f"Basis needs nvars >= 0 and order >= 0, got {nvars}, {order}")
        self.nvars = nvars
        self.order = order
        rows = [np.zeros((1, nvars), dtype=np.int64)]
        for deg in range(1, order + 1):
            # a degree's monomials as multisets of variables, each variable's count its power
            # (vectorised: a Python loop per term cost 25 ms a basis at n = 5, k = 8)
            combos = np.array(list(itertools.combinations_with_replacement(range(nvars), deg)), dtype=np.int64)
            rows.append((combos.reshape(-1, deg, 1) == np.arange(nvars)).sum(axis=1, dtype=np.int64))
        self.exponents = np.concatenate(rows).reshape(-1, nvars)
        self.n_terms = len(self.exponents)
        self.degrees = self.exponents.sum(axis=1)
        # index lookup by a mixed-radix key
        self._radix = order + 1
        self._weights = self._radix ** np.arange(nvars, dtype=np.int64)
        keys = self.exponents @ self._weights
        self._key_order = np.argsort(keys)
        self._sorted_keys = keys[self._key_order]
        # for every term of degree >= 1: a parent term and a variable, exps[t] = exps[p] + e_v
        self.parent = np.full(self.n_terms, -1, dtype=np.int64)
        self.parent_var = np.full(self.n_terms, -1, dtype=np.int64)
        if self.n_terms > 1 and nvars:
            rest = self.exponents[1:]
            v = np.argmax(rest > 0, axis=1)  # each term's first variable with a nonzero power
            e = rest.copy()
            e[np.arange(len(e)), v] -= 1
            self.parent[1:] = self.index(e)
            self.parent_var[1:] = v
        self.degree_slices = [
            slice(int(np.searchsorted(self.degrees, d, "left")), int(np.searchsorted(self.degrees, d, "right")))
            for d in range(order + 1)
        ]
        if order <= 20:  # prod_v a_v! <= k! <= 20! < 2^63: exact in int64, as the Python product was
            table = np.array([math.factorial(i) for i in range(order + 1)], dtype=np.int64)
            self.factorials = np.prod(table[self.exponents], axis=1).astype(np.float64)
        else:
            self.factorials = np.array(
                [math.prod(math.factorial(int(a)) for a in row) for row in self.exponents], dtype=np.float64
            )
        self._mul_tables = None
        self._last_split: dict = {}

    def __repr__(self) -> str:
        return f"Basis(nvars={self.nvars}, order={self.order}, n_terms={self.n_terms})"

    # ------------------------------------------------------------------ indexing
    def keys(self, exps: np.ndarray) -> np.ndarray:
        return np.asarray(exps, dtype=np.int64) @ self._weights

    def index(self, exps) -> int | np.ndarray:
        """Index (or indices) of multi-index rows ``exps``; raises KeyError when absent."""
        exps = np.asarray(exps, dtype=np.int64)
        scalar = exps.ndim == 1
        exps2 = exps.reshape(-1, self.nvars)
        if (exps2 < 0).any() or (exps2.sum(axis=1) > self.order).any():
            raise KeyError(f"multi-index out of basis {self}: {exps2.tolist()}")
        k = self.keys(exps2)
        pos = np.searchsorted(self._sorted_keys, k)
        idx = self._key_order[pos]
        return int(idx[0]) if scalar else idx

    def unit(self, var: int) -> np.ndarray:
        """The polynomial ``d_var``."""
        c = np.zeros(self.n_terms)
        c[1 + var] = 1.0
        return c

    def constant(self, value: float = 1.0) -> np.ndarray:
        c = np.zeros(self.n_terms)
        c[0] = value
        return c

    def identity(self) -> np.ndarray:
        """The identity map, ``(nvars, n_terms)``."""
        out = np.zeros((self.nvars, self.n_terms))
        out[np.arange(self.nvars), 1 + np.arange(self.nvars)] = 1.0
        return out

    # ------------------------------------------------------------------ algebra
    def _tables(self):
        if self._mul_tables is None:
            # terms are sorted by degree: the partners of a degree-d term are the prefix of the
            # terms of degree <= order - d (pairs listed directly: an n_terms^2 mask cost 2 s
            # and 200 MB at 9 variables, order 6)
            deg = self.degrees
            ends = np.array([self.degree_slices[self.order - int(d)].stop for d in range(self.order + 1)])
            counts = ends[deg]
            ii = np.repeat(np.arange(self.n_terms), counts)
            first = np.cumsum(counts) - counts
            jj = np.arange(int(counts.sum())) - np.repeat(first, counts)
            tgt = self.index(self.exponents[ii] + self.exponents[jj])
            order = np.argsort(tgt, kind="stable")
            ii, jj, tgt = ii[order], jj[order], tgt[order]
            starts = np.flatnonzero(np.r_[True, tgt[1:] != tgt[:-1]])
            # every term t is reached at least by the pair (0, t)
            assert len(starts) == self.n_terms
            self._mul_tables = (ii, jj, starts)
        return self._mul_tables

    def mul(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Product of ``a`` and ``b`` (broadcast over leading axes), truncated at ``order``."""
        ii, jj, starts = self._tables()
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        prod = a[..., ii] * b[..., jj]
        return np.add.reduceat(prod, starts, axis=-1)

    def pow(self, a: np.ndarray, n: int) -> np.ndarray:
        out = np.broadcast_to(self.constant(), np.shape(a)).copy()
        for _ in range(n):
            out = self.mul(out, a)
        return out

    def monomials_of(self, subs: np.ndarray, target: "Basis") -> np.ndarray:
        """All monomials ``prod(Q ** a)`` over this basis, as polynomials of ``target``.

        ``subs`` is ``(nvars, target.n_terms)``: ``Q_i`` for each variable of this basis.
        Returns ``(n_terms, target.n_terms)``. Products are truncated at ``target.order``:
        exact when the ``Q_i`` have no constant term, or when they are affine (degree <= 1)
        and ``target.order >= self.order``.
        """
        subs = np.asarray(subs, dtype=np.float64)
        if subs.shape != (self.nvars, target.n_terms):
            raise ValueError(f"compose: inner map has shape {subs.shape}, expected {(self.nvars, target.n_terms)}")
        mono = np.zeros((self.n_terms, target.n_terms))
        mono[0, 0] = 1.0
        for d in range(1, self.order + 1):
            sl = self.degree_slices[d]
            mono[sl] = target.mul(mono[self.parent[sl]], subs[self.parent_var[sl]])
        return mono

    def compose(self, coeffs: np.ndarray, subs: np.ndarray, target: "Basis") -> np.ndarray:
        """``P(Q(e))`` with ``P`` over this basis and ``Q`` (no constant terms) over ``target``.

        Truncation is exact because every ``Q_i`` vanishes at ``e = 0``; a constant term in
        ``Q`` is an error (it would mix orders and make truncation wrong).
        """
        subs = np.asarray(subs, dtype=np.float64)
        if np.any(subs[..., 0] != 0.0):
            raise ValueError("compose: the inner polynomials must have no constant term")
        mono = self.monomials_of(subs, target)
        return np.asarray(coeffs, dtype=np.float64) @ mono

    def compose_last(self, coeffs: np.ndarray, y: np.ndarray, target: "Basis") -> np.ndarray:
        """``P(e, y(e))``: ``P`` over this basis (``m + 1`` variables), its first ``m`` variables
        kept and the last replaced by ``y`` (over ``target`` = ``basis(m, order)``, no constant term).

        What :meth:`compose` gives with ``subs = [identity; y]``, by Horner's rule in the last
        variable, ``P = sum_j P_j(e) t^j = P_0 + y (P_1 + y (P_2 + ...))``: ``order`` truncated
        products instead of every monomial of this basis (at m = 4, order 8: 8 products of 495
        terms instead of 1,287 monomials). Truncation commutes with products, and ``y`` has no
        constant term, so it is exact.
        """
        y = np.asarray(y, dtype=np.float64)
        if target.nvars + 1 != self.nvars or target.order != self.order or y.shape != (target.n_terms,):
            raise ValueError("compose_last: needs basis(m + 1, k), y over basis(m, k)")
        if y[0] != 0.0:
            raise ValueError("compose: the inner polynomials must have no constant term")
        parts = self._last_split.get((target.nvars, target.order))
        if parts is None:
            last = self.exponents[:, -1]
            parts = [(np.flatnonzero(last == j), target.index(self.exponents[last == j, :-1]))
                     for j in range(self.order + 1)]
            self._last_split[(target.nvars, target.order)] = parts
        coeffs = np.asarray(coeffs, dtype=np.float64)
        out = None
        for j in range(self.order, -1, -1):
            src, dst = parts[j]
            pj = np.zeros(coeffs.shape[:-1] + (target.n_terms,))
            pj[..., dst] = coeffs[..., src]
            out = pj if out is None else target.mul(out, y) + pj
        return out

    def truncate_to(self, coeffs: np.ndarray, target: "Basis") -> np.ndarray:
        """Re-express ``coeffs`` on ``target`` (same nvars), dropping degrees above its order."""
        if target.nvars != self.nvars:
            raise ValueError("truncate_to needs the same number of variables")
        keep = self.degrees <= target.order
        out = np.zeros(np.shape(coeffs)[:-1] + (target.n_terms,))
        out[..., target.index(self.exponents[keep])] = np.asarray(coeffs)[..., keep]
        return out

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, coeffs: np.ndarray, points: np.ndarray, chunk: int = 32768) -> np.ndarray:
        """Evaluate ``coeffs`` ``(n_out, n_terms)`` at ``points`` ``(N, nvars)`` -> ``(N, n_out)``."""
        coeffs = np.atleast_2d(np.asarray(coeffs, dtype=np.float64))
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != self.nvars:
            raise ValueError(f"evaluate: points must be (N, {self.nvars}), got {points.shape}")
        n = len(points)
        out = np.empty((n, coeffs.shape[0]))
        ct = np.ascontiguousarray(coeffs.T)
        mono = np.empty((self.n_terms, min(chunk, max(n, 1))))
        parent, pvar = self.parent, self.parent_var
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            m = stop - start
            pts = points[start:stop].T
            mm = mono[:, :m]
            mm[0] = 1.0
            for d in range(1, self.order + 1):
                sl = self.degree_slices[d]
                np.multiply(mm[parent[sl]], pts[pvar[sl]], out=mm[sl])
            out[start:stop] = mm.T @ ct
        return out


@functools.lru_cache(maxsize=64)
def basis(nvars: int, order: int) -> Basis:
    """The cached :class:`Basis` ``(nvars, order)``."""
    return Basis(nvars, order)
