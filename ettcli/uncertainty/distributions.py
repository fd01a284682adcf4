"""Input uncertainty as independent latent variables and an affine map to the deviations.

Every uncertainty block (``normal``, ``uniform``, ``moments``, ``mvnormal``) becomes latent
variables ``z`` that are mutually independent, with known raw moments and (except for
``moments``) a sampler, plus an affine map ``d = c + A z`` to the map's deviations ``d``:

* ``normal``: ``z ~ N(0, 1)``, ``d = mean + std z``;
* ``uniform``: ``z ~ U(-h, h)``, ``d = (low + high) / 2 + z``, ``h = (high - low) / 2``;
* ``moments``: ``z`` with the central moments of the given raw ones, ``d = E[d] + z`` (cannot be
  sampled);
* ``mvnormal``: ``z ~ N(0, I)``, ``d = mean + L z`` with ``L L^T = covariance``.

Expansion variables without a distribution are fixed at their nominal value (``d = 0``).
Every latent is centred: the moment engine sums products of raw latent moments, and a latent
far from 0 against its width (``U(0.005, 0.0050005)``: 1e4 widths off) makes those sums cancel
catastrophically (a kurtosis of 1.5e6 for the exact 1.8 was measured before this was so); the
offset goes into ``c``, where the polynomial's shift is exact.
Because the map is a polynomial of degree ``k`` in ``d``, it is one of degree ``k`` in ``z``
too, and expectations factor over the independent ``z``: the moment engine
(:mod:`ettcli.uncertainty.moments`) works in latent space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["Latent", "InputModel", "input_model", "normal_raw_moments", "uniform_raw_moments"]


def normal_raw_moments(nmax: int, mean: float = 0.0, std: float = 1.0) -> np.ndarray:
    """``E[X^n]``, ``n = 0..nmax``, for ``X ~ N(mean, std^2)``: E X^n = m E X^(n-1) + (n-1) s^2 E X^(n-2)."""
    out = np.zeros(nmax + 1)
    out[0] = 1.0
    if nmax >= 1:
        out[1] = mean
    for n in range(2, nmax + 1):
        out[n] = mean * out[n - 1] + (n - 1) * std * std * out[n - 2]
    return out


def uniform_raw_moments(nmax: int, lo: float, hi: float) -> np.ndarray:
    """``E[X^n]`` for ``X ~ U(lo, hi)``: (hi^(n+1) - lo^(n+1)) / ((n+1)(hi - lo))."""
    n = np.arange(nmax + 1)
    if lo == -hi:  # symmetric: exact zeros for odd n, no cancellation for even n
        out = np.where(n % 2 == 0, hi**n / (n + 1.0), 0.0)
        return out.astype(np.float64)
    return np.array([(hi ** (j + 1) - lo ** (j + 1)) / ((j + 1) * (hi - lo)) for j in n])


#: A central moment of order n computed from raw moments must be known to this fraction of
#: sigma^n (its rounding bound, :func:`central_from_raw`), or the computation that needs it is
#: refused.
CENTRAL_PRECISION = 1e-4


def central_from_raw(raw) -> tuple[tuple, tuple]:
    """``((0, E[(X - m)^2], ..., E[(X - m)^n]), bounds)`` from ``raw = (E[X], ..., E[X^n])``,
    ``m = E[X]``: the binomial sums ``sum_j C(n, j) E[X^j] (-m)^(n - j)``, and for each a bound on
    its rounding, ``4 n eps sum_j C(n, j) |E[X^j]| |m|^(n - j)`` (each raw moment known to eps of
    itself, the sum's own rounding). They cancel as much as the raw moments are far from central
    ones: what the given digits do not hold, no later step can restore, so
    :meth:`Latent.raw_moments` refuses a central moment not known to :data:`CENTRAL_PRECISION`
    (a review: a three-point law at 0.5 +- 1e-4 gave a map's kurtosis 113.8 for 2.23)."""
    from math import comb

    r = [1.0] + [float(x) for x in raw]
    m = r[1]
    eps = float(np.finfo(np.float64).eps)
    vals, bounds = [], []
    for n in range(1, len(r)):
        terms = [comb(n, j) * r[j] * (-m) ** (n - j) for j in range(n + 1)]
        vals.append(0.0 if n == 1 else float(sum(terms)))
        bounds.append(0.0 if n == 1 else 4.0 * n * eps * float(sum(abs(t) for t in terms)))
    return tuple(vals), tuple(bounds)


@dataclass
class Latent:
    """One independent latent variable."""

    label: str  # e.g. "x" or "pos[1]"
    kind: str  # "normal" (standard), "uniform", "moments"
    low: float = 0.0
    high: float = 0.0
    raw: tuple = ()  # for "moments": E[z], E[z^2], ... of the centred z (E[z] = 0)
    where: str = ""
    raw_bound: tuple = ()  # for "moments": a bound on the rounding of each of ``raw``

    def raw_moments(self, nmax: int) -> np.ndarray:
        if self.kind == "normal":
            return normal_raw_moments(nmax)
        if self.kind == "uniform":
            return uniform_raw_moments(nmax, self.low, self.high)
        have = len(self.raw)
        if have < nmax:
            raise InputError(self.where, f"'moments' gives raw moments up to order {have}, but this computation "
                                         f"needs them up to order {nmax} (map order x moment order); give more "
                                         "raw moments or lower `max_moment`")
        var = self.raw[1] if len(self.raw) > 1 else 0.0
        for n in range(2, nmax + 1):
            # against the spread's own scale sigma^n (an odd central moment of a symmetric law is 0)
            mu, bound = self.raw[n - 1], self.raw_bound[n - 1] if self.raw_bound else 0.0
            if bound > CENTRAL_PRECISION * max(var, 0.0) ** (n / 2) or (n % 2 == 0 and not mu > bound):
                raise InputError(self.where, f"raw moments about 0 of a value this far from 0 against its spread "
                                             f"lose its central moment of order {n} to rounding ({mu:.3g} +- "
                                             f"{bound:.2g}), which this computation needs: give the raw moments of "
                                             "the deviation from a nearer centre (move the case's nominal value "
                                             "there), or lower `max_moment`")
        return np.r_[1.0, np.asarray(self.raw[:nmax], dtype=np.float64)]

    @property
    def can_sample(self) -> bool:
        return self.kind != "moments"

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.kind == "normal":
            return rng.standard_normal(n)
        if self.kind == "uniform":
            return rng.uniform(self.low, self.high, n)
        raise InputError(self.where, "a distribution given only by its raw moments cannot be sampled; give it as "
                                     "normal or uniform, or drop the options that sample (`prob`, `quantiles`, "
                                     "validate)")


@dataclass
class InputModel:
    variables: list[str]
    latents: list[Latent]
    A: np.ndarray  # (n_vars, n_latent)
    c: np.ndarray  # (n_vars,)

    @property
    def n_latent(self) -> int:
        return len(self.latents)

    def raw_moment_table(self, nmax: int) -> np.ndarray:
        """``(n_latent, nmax + 1)``: row ``v`` holds ``E[z_v^n]``."""
        if not self.latents:
            return np.ones((0, nmax + 1))
        return np.stack([l.raw_moments(nmax) for l in self.latents])

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(z, d)``: latent samples ``(n, n_latent)`` and deviations ``(n, n_vars)``."""
        z = np.stack([l.sample(rng, n) for l in self.latents], axis=1) if self.latents else np.zeros((n, 0))
        return z, self.c[None, :] + z @ self.A.T

    @property
    def can_sample(self) -> bool:
        return all(l.can_sample for l in self.latents)

    def require_sampling(self, what: str) -> None:
        """InputError naming the first distribution that cannot be sampled (``what`` needs samples)."""
        for l in self.latents:
            if not l.can_sample:
                raise InputError(l.where, f"a distribution given only by its raw moments cannot be sampled for "
                                          f"{what}; give it as normal or uniform")

    def scales(self) -> np.ndarray:
        """A deviation size per variable: the standard deviation (0 for fixed variables)."""
        var = np.zeros(len(self.variables))
        for j, l in enumerate(self.latents):
            m = l.raw_moments(2)
            var += self.A[:, j] ** 2 * (m[2] - m[1] ** 2)
        return np.sqrt(var)


def _at(where: str, key: str) -> str:
    """``where`` joined with ``key``: a file's location ends in ':' (``uncertainty file u.yaml:``), its
    keys follow after a space, as in :func:`ettcli.io.config.validate_uncertainty`."""
    return f"{where} {key}" if where.endswith(":") else f"{where}.{key}"


def input_model(uncertainty: dict, variables: list[str], where: str) -> InputModel:
    """Build the :class:`InputModel` of a validated uncertainty mapping over ``variables``."""
    check_uncertainty_names(uncertainty, variables, where)
    n = len(variables)
    cols, latents = [], []
    c = np.zeros(n)
    for key, dist in uncertainty.items():
        kind = dist.distribution
        path = _at(where, key)
        if kind == "normal":
            i = variables.index(key)
            col = np.zeros(n)
            col[i] = dist.std
            c[i] = dist.mean
            cols.append(col)
            latents.append(Latent(key, "normal", where=path))
        elif kind == "uniform":
            i = variables.index(key)
            col = np.zeros(n)
            col[i] = 1.0
            lo, hi = dist.bounds
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
            c[i] = mid
            cols.append(col)
            latents.append(Latent(key, "uniform", low=-half, high=half, where=path))
        elif kind == "moments":
            i = variables.index(key)
            col = np.zeros(n)
            col[i] = 1.0
            c[i] = float(dist.raw[0])
            cols.append(col)
            central, bound = central_from_raw(dist.raw)
            latents.append(Latent(key, "moments", raw=central, raw_bound=bound, where=path))
        else:  # mvnormal
            cov = np.asarray(dist.covariance, dtype=np.float64)
            if not np.allclose(cov, cov.T, rtol=1e-12, atol=0.0):
                raise InputError(f"{path}.covariance", "is not symmetric; give a symmetric matrix")
            w, V = np.linalg.eigh(cov)
            if w.min() < -1e-12 * max(w.max(), 0.0) or w.max() <= 0:
                raise InputError(f"{path}.covariance", f"is not positive semi-definite (smallest eigenvalue "
                                                       f"{w.min():.3g}); give a valid covariance matrix")
            try:
                L = np.linalg.cholesky(cov)
            except np.linalg.LinAlgError:  # singular but PSD: a square root from the eigen-decomposition
                L = V * np.sqrt(np.clip(w, 0.0, None))[None, :]
            idx = [variables.index(v) for v in dist.variables]
            mean = np.zeros(len(idx)) if dist.mean is None else np.asarray(dist.mean, dtype=np.float64)
            for a, i in enumerate(idx):
                c[i] = mean[a]
            for b in range(L.shape[1]):
                col = np.zeros(n)
                col[idx] = L[:, b]
                cols.append(col)
                latents.append(Latent(f"{key}[{b}]", "normal", where=path))
    A = np.stack(cols, axis=1) if cols else np.zeros((n, 0))
    return InputModel(list(variables), latents, A, c)


def check_uncertainty_names(unc: dict, variables: list[str], where: str) -> None:
    """Every uncertain variable must be an expansion variable, and appear once."""
    covered: dict[str, str] = {}
    for key, dist in unc.items():
        names = list(dist.variables) if dist.distribution == "mvnormal" else [key]
        for n in names:
            if n not in variables:
                raise InputError(_at(where, key), f"{n!r} is not an expansion variable; the map's variables are "
                                                   f"{', '.join(variables)}")
            if n in covered:
                raise InputError(_at(where, key), f"{n!r} already has a distribution (in {covered[n]!r})")
            covered[n] = key
