"""Exact moments of polynomial maps under independent inputs (no sampling).

For a polynomial ``P(z) = sum_a p_a z^a`` in independent ``z`` with raw moments
``mu_v[n] = E[z_v^n]``, ``E[P] = sum_a p_a prod_v mu_v[a_v]``. Products of polynomials
are formed exactly (no truncation) on sparse exponent sets, so every moment of the
*truncated* map is exact up to rounding (Park & Scheeres 2006; Acciarini et al. 2024, as
the paper's Methods describe):

* covariance from the moment matrix ``M[a, b] = E[z^(a+b)]``: ``C M C^T - mean mean^T``;
* central moments ``E[(P - mean)^r] = E[Q^r1 Q^r2]`` with ``Q = P - mean``, ``r1 + r2 = r``
  and ``Q^r1``, ``Q^r2`` exact polynomials.

The map is first carried to the latent variables of :mod:`ettcli.uncertainty.distributions` by an
exact affine substitution ``d = c + A z`` (a degree-k polynomial stays degree k).
"""

from __future__ import annotations

import math

import numpy as np

from ..algebra.polynomial import Basis, basis
from ..errors import InputError
from .distributions import InputModel

__all__ = ["to_latent", "moments", "expectation", "sparse_mul", "MomentResult"]

#: Largest number of term pairs one expectation of a product may take (memory/time bound).
MAX_PAIRS = 2_000_000_000


def to_latent(coeffs: np.ndarray, b: Basis, model: InputModel) -> tuple[np.ndarray, Basis]:
    """Coefficients of ``P(c + A z)`` over ``basis(n_latent, order)``."""
    q = model.n_latent
    target = basis(q, b.order)
    subs = np.zeros((b.nvars, target.n_terms))
    subs[:, 0] = model.c
    subs[:, 1 : 1 + q] = model.A
    # affine inner polynomials: every monomial has degree <= |a| <= order, so this is exact
    return np.atleast_2d(coeffs) @ b.monomials_of(subs, target), target


def _keys(exps: np.ndarray, radix: int) -> np.ndarray:
    w = radix ** np.arange(exps.shape[1], dtype=np.int64)
    return exps @ w


def sparse_mul(ea: np.ndarray, ca: np.ndarray, eb: np.ndarray, cb: np.ndarray, chunk: int = 4_000_000):
    """Exact product of two sparse polynomials ``(exponents, coefficients)``."""
    if ea.shape[0] == 0 or eb.shape[0] == 0:
        return np.zeros((0, ea.shape[1]), dtype=np.int64), np.zeros(0)
    radix = int(ea.sum(axis=1).max() + eb.sum(axis=1).max() + 1)
    keys_all, vals_all = [], []
    rows = max(1, chunk // max(1, len(eb)))
    for s in range(0, len(ea), rows):
        e = ea[s : s + rows, None, :] + eb[None, :, :]
        v = ca[s : s + rows, None] * cb[None, :]
        k = _keys(e.reshape(-1, ea.shape[1]), radix)
        keys_all.append(k)
        vals_all.append(v.ravel())
    keys = np.concatenate(keys_all)
    vals = np.concatenate(vals_all)
    uk, inv = np.unique(keys, return_inverse=True)
    coeffs = np.bincount(inv, weights=vals, minlength=len(uk))
    n = ea.shape[1]
    exps = np.zeros((len(uk), n), dtype=np.int64)
    rem = uk.copy()
    for v in range(n):
        exps[:, v] = rem % radix
        rem //= radix
    return exps, coeffs


def _moment_of(exps: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``prod_v table[v, exps[:, v]]``."""
    if exps.shape[1] == 0:
        return np.ones(len(exps))
    out = np.ones(len(exps))
    for v in range(exps.shape[1]):
        out *= table[v, exps[:, v]]
    return out


def expectation(exps: np.ndarray, coeffs: np.ndarray, table: np.ndarray) -> float:
    return float(coeffs @ _moment_of(exps, table))


def expectation_of_product(ea, ca, eb, cb, table, chunk: int = 4_000_000, what: str = "") -> float:
    """``E[A B]`` without forming the product polynomial: sum_ij a_i b_j E[z^(e_i + e_j)].

    A latent whose odd moments vanish (a standard normal, a centred uniform) makes every pair
    with an odd sum of its exponents zero, so terms are paired only within the same parity class
    over those latents: about ``2^q`` times fewer pairs for ``q`` of them (E[Q^2 Q^2] of an
    order-4 map in 8 normals: 65 s -> 0.3 s, the same sum to rounding, measured by a review)."""
    n = ea.shape[1]
    odd = np.arange(table.shape[1]) % 2 == 1
    sym = np.array([not np.any(table[v, odd]) for v in range(n)], dtype=bool)
    if sym.any():  # terms sorted by their parity code, each class a contiguous slice (linear, not a mask per class)
        w = np.int64(1) << np.arange(int(sym.sum()), dtype=np.int64)
        sa, sb = (ea[:, sym] % 2) @ w, (eb[:, sym] % 2) @ w
        oa, ob = np.argsort(sa, kind="stable"), np.argsort(sb, kind="stable")
        ea, ca, eb, cb, sa, sb = ea[oa], ca[oa], eb[ob], cb[ob], sa[oa], sb[ob]
        ua, sa0, na = np.unique(sa, return_index=True, return_counts=True)
        ub, sb0, nb = np.unique(sb, return_index=True, return_counts=True)
        _, ia_, ib_ = np.intersect1d(ua, ub, return_indices=True)
        classes = [(slice(sa0[i], sa0[i] + na[i]), slice(sb0[j], sb0[j] + nb[j])) for i, j in zip(ia_, ib_)]
    else:
        classes = [(slice(0, len(ea)), slice(0, len(eb)))]
    pairs = sum((ia.stop - ia.start) * (ib.stop - ib.start) for ia, ib in classes)
    if pairs > MAX_PAIRS:
        raise InputError("max_moment", f"{what} needs {pairs:.2e} term pairs (over {MAX_PAIRS:.0e}); lower "
                                         "`max_moment` or the number of uncertain variables")
    total = 0.0
    for ia, ib in classes:
        xa, ya, xb, yb = ea[ia], ca[ia], eb[ib], cb[ib]
        rows = max(1, chunk // max(1, len(xb)))
        for s in range(0, len(xa), rows):
            e = xa[s : s + rows, None, :] + xb[None, :, :]
            mom = _moment_of(e.reshape(-1, n), table).reshape(e.shape[:2])
            total += float(ya[s : s + rows] @ mom @ yb)
    return total


class MomentResult(dict):
    """``mean``, ``covariance``, ``std``, ``skewness``, ``kurtosis``, ``central``, ``raw``."""


def moments(coeffs: np.ndarray, b: Basis, model: InputModel, max_moment: int = 4) -> MomentResult:
    """Exact moments of every output of the map ``coeffs`` over ``b`` under ``model``."""
    coeffs = np.atleast_2d(coeffs)
    n_out = coeffs.shape[0]
    L, lb = to_latent(coeffs, b, model)
    need = max(2, max_moment) * b.order
    table = model.raw_moment_table(need)
    ex = lb.exponents
    m1 = _moment_of(ex, table)
    # the mean of the non-constant part (term 0 of the graded basis is the constant, E[z^0] = 1):
    # E[p] = c0 + shift
    shift = L[:, 1:] @ m1[1:]
    mean = L[:, 0] + shift
    # the covariance of the *centred* polynomial p - E[p] (its constant term is -shift), through
    # the moment matrix: E[p p^T] - E[p] E[p]^T cancelled catastrophically when the spread is small
    # next to the nominal value (std 0 for x ~ 7.6e5 with std 7e-3, found by a review)
    Lc = L.copy()
    Lc[:, 0] = -shift
    cov = Lc @ _moment_matrix(lb, table) @ Lc.T
    cov = 0.5 * (cov + cov.T)
    var = np.clip(np.diag(cov), 0.0, None)
    std = np.sqrt(var)
    central = np.zeros((n_out, max_moment + 1))
    central[:, 0] = 1.0
    central[:, 2] = var if max_moment >= 2 else 0.0
    for o in range(n_out):
        Q = Lc[o].copy()
        nz = np.flatnonzero(Q)
        for r, v in higher_central_moments(ex[nz], Q[nz], table, max_moment).items():
            central[o, r] = v
    raw, skew, kurt = raw_and_shape(mean, std, central, max_moment)
    return MomentResult(mean=mean, covariance=cov, std=std, skewness=skew, kurtosis=kurt, central=central, raw=raw)


def raw_and_shape(mean: np.ndarray, std: np.ndarray, central: np.ndarray, max_moment: int):
    """``(raw, skewness, kurtosis)`` from the central moments ``central`` (n_out, max_moment + 1)
    (binomial expansion about ``mean``; NaN shape where ``std`` is 0 or the order was not asked)."""
    n_out = len(mean)
    raw = np.zeros((n_out, max_moment + 1))
    for r in range(max_moment + 1):
        raw[:, r] = sum(math.comb(r, j) * mean ** (r - j) * central[:, j] for j in range(r + 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        skew = np.where(std > 0, central[:, 3] / std**3, np.nan) if max_moment >= 3 else np.full(n_out, np.nan)
        kurt = np.where(std > 0, central[:, 4] / std**4, np.nan) if max_moment >= 4 else np.full(n_out, np.nan)
    return raw, skew, kurt


def higher_central_moments(eq: np.ndarray, cq: np.ndarray, table: np.ndarray, max_moment: int) -> dict:
    """``{r: E[P^r]}`` for ``r = 3..max_moment`` of the sparse latent polynomial ``P`` (exponents
    ``eq``, coefficients ``cq``; centred by the caller), from powers built by repeated halving."""
    powers = {1: (eq, cq)}
    out = {}
    for r in range(3, max_moment + 1):
        r1, r2 = r // 2, r - r // 2
        for p in (r1, r2):
            if p not in powers:
                lo = max(k for k in powers if k < p)
                powers[p] = sparse_mul(*powers[lo], *powers[p - lo])
        out[r] = expectation_of_product(*powers[r1], *powers[r2], table, what=f"the order-{r} moment")
    return out


def _moment_matrix(lb: Basis, table: np.ndarray) -> np.ndarray:
    """``M[a, b] = E[z^(e_a + e_b)]`` over the latent basis."""
    ex = lb.exponents
    e = ex[:, None, :] + ex[None, :, :]
    return _moment_of(e.reshape(-1, lb.nvars), table).reshape(lb.n_terms, lb.n_terms)


def homogeneous_rms(coeffs: np.ndarray, b: Basis, model: InputModel) -> np.ndarray:
    """``sqrt(E[P_j(d)^2])`` of each degree-j part (in the deviations d) of each output.

    Returns ``(n_out, order + 1)``; column 0 is the nominal value's magnitude.
    """
    coeffs = np.atleast_2d(coeffs)
    table = model.raw_moment_table(2 * b.order)
    lb = basis(model.n_latent, b.order)
    M = _moment_matrix(lb, table)
    out = np.zeros((coeffs.shape[0], b.order + 1))
    for j in range(b.order + 1):
        part = np.zeros_like(coeffs)
        sl = b.degree_slices[j]
        part[:, sl] = coeffs[:, sl]
        L, _ = to_latent(part, b, model)
        out[:, j] = np.sqrt(np.clip(np.einsum("oa,ab,ob->o", L, M, L), 0.0, None))
    return out
