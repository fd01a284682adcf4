"""Statistics of samples: binomial (Clopper-Pearson) intervals, quantiles with order-statistic intervals,
standard errors of Monte Carlo means and standard deviations."""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function ``I_x(a, b)`` (``a, b > 0``, ``0 <= x <= 1``).

    The continued fraction of ``I_x`` (evaluated by the modified Lentz method) converges quickly
    for ``x < (a + 1) / (a + b + 2)``; above it ``I_x(a, b) = 1 - I_(1-x)(b, a)``. Its number of
    terms grows like ``sqrt(max(a, b))`` (~1,000 at a million samples). ``tests/test_statistics_
    coverage.py`` checks it against binomial sums: ``P(K <= k) = I_(1-p)(n - k, k + 1)``.
    """
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if x > (a + 1.0) / (a + b + 2.0):
        return 1.0 - betainc(b, a, 1.0 - x)
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 100_000):
        m2 = 2 * m
        num = m * (b - m) * x / ((a + m2 - 1.0) * (a + m2))
        d = 1.0 + num * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + num / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        num = -(a + m) * (a + b + m) * x / ((a + m2) * (a + m2 + 1.0))
        d = 1.0 + num * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + num / c
        c = c if abs(c) > tiny else tiny
        step = d * c
        h *= step
        if abs(step - 1.0) < 1e-15:
            break
    return math.exp(log_front) * h / a


def _beta_quantile(a: float, b: float, prob: float) -> float:
    """The ``x`` with ``I_x(a, b) = prob``, by bisection (``I_x`` increases with ``x``): 200 halvings
    of [0, 1] reach the spacing of doubles at any size of ``x`` (the lower end of the interval
    for no successes out of 10^9 is 3.7e-9)."""
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if betainc(a, b, mid) < prob:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def binomial_interval(successes: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """The Clopper-Pearson ("exact") ``1 - alpha`` interval of a binomial proportion.

    Its ends are the proportions at which ``successes`` or more (or fewer) would be seen with
    probability ``alpha / 2``: beta quantiles, ``I_lo(k, n - k + 1) = alpha / 2`` and
    ``I_hi(k + 1, n - k) = 1 - alpha / 2``; ``lo = 0`` at ``k = 0`` and ``hi = 1`` at ``k = n``
    exactly. Its coverage is at least ``1 - alpha`` for every ``n`` and every true proportion.
    It replaced the Wilson score interval, whose coverage falls to 0.84 where ``n p`` is about
    0.2 (no or one success observed: the rare-event probabilities users ask about; a review
    measured 84.7% on P(y > 3.6), y normal, 1,000 samples: with one success in 1,000 Wilson's
    lower end is 1.8e-4, above the true 1.6e-4; Clopper-Pearson's is 2.5e-5). Where ``n p`` is
    large the two differ in the third digit of the half-width (9,989 of 10,000: [0.99803,
    0.99945] against Wilson's [0.99803, 0.99939]).
    """
    if n == 0:
        return (math.nan, math.nan)
    k = int(successes)
    lo = 0.0 if k <= 0 else _beta_quantile(k, n - k + 1, alpha / 2)
    hi = 1.0 if k >= n else _beta_quantile(k + 1, n - k, 1.0 - alpha / 2)
    return (lo, hi)


def two_sample_p_value(k: int, n: int, j: int, m: int) -> float:
    """Two-sided p-value of Fisher's exact test that ``k`` successes of ``n`` and ``j`` of ``m``
    (independent samples) share one proportion: given the ``s = k + j`` successes of both, ``k``
    is hypergeometric (``s`` drawn from ``n + m``, ``n`` of them the first sample's) whatever the
    common proportion; the p-value is twice the smaller tail at ``k``, at most 1.

    It replaced a pooled normal z-test, which at small counts gave 2 of 10,000 against 0 of
    200,000 "6.3 standard errors" (exactly: p = 0.0045) and alarmed at 1e-2 where it promised 6e-7
    (a review)."""
    N, s = n + m, k + j
    if n <= 0 or m <= 0:
        return math.nan
    lo_x, hi_x = max(0, n - (N - s)), min(n, s)
    if lo_x == hi_x:
        return 1.0
    log_den = math.lgamma(N + 1) - math.lgamma(n + 1) - math.lgamma(N - n + 1)

    def logpmf(x: int) -> float:
        return (math.lgamma(s + 1) - math.lgamma(x + 1) - math.lgamma(s - x + 1)
                + math.lgamma(N - s + 1) - math.lgamma(n - x + 1) - math.lgamma(N - s - n + x + 1) - log_den)

    mean = n * s / N
    step = -1 if k <= mean else 1  # sum the tail at k, away from the mode: its terms decrease
    total, x = 0.0, k
    while lo_x <= x <= hi_x:
        term = math.exp(logpmf(x))
        total += term
        if term <= 1e-18 * total or total == 0.0:  # 0 at k itself: the tail is below 1e-308
            break
        x += step
    return min(1.0, 2.0 * total)


def _binomial_cdf_window(n: int, q: float) -> tuple[int, np.ndarray, np.ndarray]:
    """``(k0, cdf, sf)`` of ``K ~ Binomial(n, q)`` on the window ``k0 .. k0 + len - 1`` that holds
    all but ~1e-30 of its mass: ``cdf[i] = P(K <= k0 + i)``, ``sf[i] = P(K >= k0 + i)``.

    Below the window ``P(K <= k)`` and above it ``P(K >= k)`` are zero to double precision: the
    window reaches 12 standard deviations plus 40 counts either side of ``n q`` (Chernoff's bound
    puts the mass outside below 1e-30 even for tiny ``n q``, where the Poisson tail is wide).
    """
    sd = math.sqrt(n * q * (1 - q))
    k0 = max(0, int(math.floor(n * q - 12 * sd - 40)))
    k1 = min(n, int(math.ceil(n * q + 12 * sd + 40)))
    k = np.arange(k0, k1 + 1)
    lg = np.array([math.lgamma(j + 1) + math.lgamma(n - j + 1) for j in range(k0, k1 + 1)])
    logpmf = math.lgamma(n + 1) - lg + k * math.log(q) + (n - k) * math.log1p(-q)
    pmf = np.exp(logpmf)
    return k0, np.cumsum(pmf), np.cumsum(pmf[::-1])[::-1]


def order_statistic_ranks(n: int, q: float, alpha: float = 0.05) -> tuple[int, int]:
    """1-based ranks ``(l, u)`` of the exact equal-tailed ``1 - alpha`` interval ``[x_(l), x_(u)]``
    for the ``q`` quantile of a continuous distribution from ``n`` samples.

    ``K``, the number of samples below the true quantile, is ``Binomial(n, q)`` whatever the
    distribution; the interval misses on the left iff ``K < l`` and on the right iff ``K >= u``.
    ``l`` is the largest rank with ``P(K < l) <= alpha/2`` and ``u`` the smallest with
    ``P(K >= u) <= alpha/2``, so the coverage is at least ``1 - alpha`` for every ``n`` and ``q``
    (more where the binomial's steps are coarse). ``l = 0`` (``u = n + 1``) means that no order
    statistic bounds the quantile below (above) at this confidence: the sample is too small.
    """
    k0, cdf, sf = _binomial_cdf_window(n, q)
    half = alpha / 2
    # P(K < l) = P(K <= l - 1) <= half: the largest such l (l = 0 always qualifies)
    ok = np.flatnonzero(cdf <= half)
    l = 0 if len(ok) == 0 else int(k0 + ok[-1] + 1)
    if len(ok) == 0 and k0 > 0:  # the whole window lies above the lower tail
        l = k0
    # P(K >= u) <= half: the smallest such u (u = n + 1 always qualifies)
    ok = np.flatnonzero(sf <= half)
    u = n + 1 if len(ok) == 0 else int(k0 + ok[0])
    if len(ok) == 0 and k0 + len(sf) - 1 < n:  # the whole window lies below the upper tail
        u = k0 + len(sf)
    return l, u


def samples_to_bound(q: float, alpha: float = 0.05) -> int:
    """The fewest samples whose order statistics bound the ``q`` quantile on both sides at
    ``1 - alpha``: ``max(q, 1 - q)^n <= alpha/2`` (all samples on one side is then rare enough).
    ``log1p``: at a level below 1.1e-16, ``1 - q`` rounds to 1 and its log to 0 (a review's
    level 1e-20 was a ZeroDivisionError)."""
    return int(math.ceil(math.log(alpha / 2) / math.log1p(-min(q, 1.0 - q))))


def _finite(values, name: str) -> np.ndarray:
    """``values`` as float64, which must all be finite: a NaN dropped here would shrink the sample
    unseen and bias every figure (the callers refuse non-finite outputs with an error naming them,
    before they get here)."""
    v = np.asarray(values, dtype=np.float64)
    bad = int(np.count_nonzero(~np.isfinite(v)))
    if bad:
        raise ValueError(f"{name}: {bad} of {v.size} values are NaN or inf; refuse them where they arise, "
                         "with an error that names their source")
    return v


def quantiles_with_ci(values: np.ndarray, levels) -> tuple[list[float], list[list[float]]]:
    """Sample quantiles and distribution-free 95% intervals from order statistics.

    The point value is numpy's linear-interpolation quantile, kept inside its own interval
    (at an extreme level the interpolation can fall below ``x_(l)`` when ``l = n``: found by a
    review at level 1 - 1e-7 with 2,000 samples); the interval is ``[x_(l), x_(u)]`` with the
    exact binomial ranks of :func:`order_statistic_ranks` (coverage at least 95% for any
    continuous distribution and any sample size). A side that no order statistic can bound (too
    few samples for an extreme level, see :func:`samples_to_bound`) is reported as ``-inf`` /
    ``inf`` (``null`` in JSON), never as the sample's extreme value.
    """
    v = np.sort(_finite(values, "quantiles_with_ci"))
    n = len(v)
    qs, cis = [], []
    for q in levels:
        if n == 0:
            qs.append(math.nan)
            cis.append([math.nan, math.nan])
            continue
        l, u = order_statistic_ranks(n, q)
        lo, hi = float(v[l - 1]) if l >= 1 else -math.inf, float(v[u - 1]) if u <= n else math.inf
        qs.append(min(max(float(np.quantile(v, q)), lo), hi))
        cis.append([lo, hi])
    return qs, cis


def mean_std_se(values: np.ndarray) -> dict:
    """Mean and std of samples with their standard errors (the latter from the 4th moment)."""
    x = _finite(values, "mean_std_se")
    n = len(x)
    if n < 2:
        return {"mean": math.nan, "std": math.nan, "mean_se": math.nan, "std_se": math.nan, "n": n}
    mean = float(x.mean())
    c = x - mean
    var = float(c @ c / (n - 1))
    std = math.sqrt(var)
    m4 = float(np.mean(c**4))
    # Var(s^2) = (m4 - (n-3)/(n-1) s^4) / n; delta method for s
    var_s2 = max(m4 - (n - 3) / (n - 1) * var * var, 0.0) / n
    std_se = math.sqrt(var_s2) / (2 * std) if std > 0 else 0.0
    return {"mean": mean, "std": std, "mean_se": std / math.sqrt(n), "std_se": std_se, "n": n}


def check_sample_memory(n: int, floats_per_sample: int, where: str = "samples") -> None:
    """Refuse, before drawing them, ``n`` samples whose arrays (``floats_per_sample`` float64
    each) would need more memory than the machine has: ``samples`` of 2^53 were accepted and ended in
    an out-of-memory exit 3 after the work had started (a review)."""
    from ..errors import InputError
    from ..memory import physical_memory

    need = float(n) * floats_per_sample * 8.0
    have = physical_memory()
    if have is None:  # not a POSIX system: nothing to compare with
        return
    if need > have:
        raise InputError(where, f"got {n}: the samples would need about {need / 2**30:.3g} GiB of memory, more than this "
                                f"machine's {have / 2**30:.3g} GiB; give at most {int(have / (floats_per_sample * 8.0)):d}")
