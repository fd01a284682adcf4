"""Statistics of samples: binomial intervals, quantiles with order-statistic intervals,
standard errors of Monte Carlo means and standard deviations."""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    den = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, center - half), min(1.0, center + half))


def quantiles_with_ci(values: np.ndarray, levels) -> tuple[list[float], list[list[float]]]:
    """Sample quantiles and distribution-free 95% intervals from order statistics.

    For level q the interval is [x_(l), x_(u)] with l, u = n q -/+ z sqrt(n q (1 - q)) (the
    normal approximation of the binomial count below the true quantile).
    """
    v = np.sort(np.asarray(values, dtype=np.float64))
    v = v[np.isfinite(v)]
    n = len(v)
    qs, cis = [], []
    for q in levels:
        if n == 0:
            qs.append(math.nan)
            cis.append([math.nan, math.nan])
            continue
        qs.append(float(np.quantile(v, q)))
        half = Z95 * math.sqrt(n * q * (1 - q))
        lo = int(max(0, math.floor(n * q - half)))
        hi = int(min(n - 1, math.ceil(n * q + half)))
        cis.append([float(v[lo]), float(v[hi])])
    return qs, cis


def mean_std_se(values: np.ndarray) -> dict:
    """Mean and std of samples with their standard errors (the latter from the 4th moment)."""
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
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
