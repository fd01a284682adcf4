"""The statistics layer tested like numerics: intervals by their coverage over repeated
simulation, standard errors against the spread of independent replicates, order statistics
exactly. Every reference is independent of ett: the normal distribution from the standard
library (``statistics.NormalDist``), binomial probabilities from exact integer arithmetic.

Bands. Over ``R`` independent replicates the number of intervals that contain the truth is
``Binomial(R, c)`` with ``c`` the interval's true coverage, so the observed fraction has a
standard deviation ``sqrt(c (1 - c) / R)``: 0.0069 at ``R = 1000``, ``c = 0.95``. The band
[0.93, 0.97] is +-2.9 of those around 0.95; the exact coverages of the rules at the sizes used
here lie in 0.950-0.958 (Clopper-Pearson: 0.9533 at n = 2000, p = 0.3204 and 0.9574 at
p = 0.0228, summed over the binomial; order statistics: 0.950-0.956 at the central levels). An interval 3x
too wide covers ~1.0000, one 3x too narrow ~0.49: both far outside.
"""

import json
import math
from fractions import Fraction
from statistics import NormalDist

import numpy as np
import pytest

from cli_harness import run
from conftest import harmonic
from ettcli.io.config import validate_uncertainty
from ettcli.engine.ettmap import EttMap
from ettcli.uncertainty.propagate import propagate
from ettcli.uncertainty.statistics import mean_std_se, order_statistic_ranks, quantiles_with_ci, samples_to_bound

R = 1000  # replicates of each coverage experiment (1.8 ms each through propagate)
N = 2000  # samples per replicate
BAND = (0.93, 0.97)  # see the module docstring
STD_NORMAL = NormalDist()


def identity_map(std: float = 1.0, mean: float = 0.0) -> tuple[EttMap, dict]:
    """The order-1 map ``y = x`` with ``x ~ N(mean, std^2)``: ``y`` is exactly that normal."""
    unc = validate_uncertainty({"x": {"distribution": "normal", "std": std, "mean": mean}}, "u")
    m = EttMap("time", 1, ["x"], ["y"], np.zeros(1), np.zeros(1), np.array([[0.0, 1.0]]), uncertainty=unc)
    return m, unc


@pytest.fixture(scope="module")
def replicates():
    """``R`` independent ``ett propagate`` results (seeds 0..R-1) of y ~ N(0.2, 1.5^2)."""
    m, unc = identity_map(std=1.5, mean=0.2)
    out = []
    for seed in range(R):
        out.append(propagate(m, unc, "u", max_moment=2, probs=["y < -0.5", "y > 3.2"], quants=["y"],
                             levels=[0.001, 0.1, 0.5, 0.9, 0.999], samples=N, seed=seed))
    return out


def test_binomial_intervals_cover_the_true_probability_95_percent(replicates):
    truth = {"y < -0.5": STD_NORMAL.cdf((-0.5 - 0.2) / 1.5),  # 0.3204
             "y > 3.2": 1.0 - STD_NORMAL.cdf((3.2 - 0.2) / 1.5)}  # 0.0228: a small p, np = 46
    for i, (expr, p) in enumerate(truth.items()):
        rows = [r["probabilities"][i] for r in replicates]
        assert all(row["expr"] == expr and row["samples"] == N for row in rows)
        covered = np.mean([row["ci95"][0] <= p <= row["ci95"][1] for row in rows])
        assert BAND[0] <= covered <= BAND[1], (expr, covered)
        # the point estimates are unbiased: their mean is within 4 standard errors of p
        est = np.array([row["p"] for row in rows])
        assert abs(est.mean() - p) < 4 * math.sqrt(p * (1 - p) / (N * R)), (expr, est.mean(), p)


@pytest.mark.parametrize("n", [1, 7, 1000, 200_000])
@pytest.mark.parametrize("alpha", [0.05, 1e-3])
def test_binomial_interval_at_no_or_all_successes_is_the_closed_form(n, alpha):
    """All successes: the upper end is 1.0 exactly and the lower the proportion at which n of n
    has probability alpha / 2, (alpha / 2)^(1/n); none: 0.0 and 1 - (alpha / 2)^(1/n)."""
    from ettcli.uncertainty.statistics import binomial_interval

    lo, hi = binomial_interval(n, n, alpha=alpha)
    assert hi == 1.0 and lo == pytest.approx((alpha / 2) ** (1 / n), rel=1e-12)
    lo, hi = binomial_interval(0, n, alpha=alpha)
    assert lo == 0.0 and hi == pytest.approx(-math.expm1(math.log(alpha / 2) / n), rel=1e-12)


def _binomial_pmf(n: int, p: Fraction) -> list[Fraction]:
    """Exact binomial probabilities (integer arithmetic): independent of ett's lgamma windows."""
    return [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]


@pytest.mark.parametrize("n", [10, 100, 1000])
def test_binomial_interval_covers_at_least_95_percent_at_every_proportion(n):
    """Exact coverage, summed over the binomial (no simulation): at least 0.95 at every true p
    of a grid from n p = 0.01 to p = 0.5 that includes n p ~ 0.18, where the Wilson interval
    the engine used before covered 0.84 (a review); symmetric in p, so p <= 0.5 suffices.
    Coverage above 0.95 comes from the binomial's steps; the grid's largest is below 0.999
    except where n p < 0.05 (no success almost surely, and [0, hi] then holds p)."""
    from ettcli.uncertainty.statistics import binomial_interval

    cis = [binomial_interval(k, n) for k in range(n + 1)]
    ps = sorted(set(np.geomspace(0.01 / n, 0.5, 60).tolist() + [0.18 / n, 0.2 / n, 1.0 / n]))
    for p in ps:
        pm = _binomial_pmf(n, Fraction(p))
        cover = float(sum(pk for pk, (lo, hi) in zip(pm, cis) if lo <= p <= hi))
        assert cover >= 0.95 - 1e-12, (n, p, cover)
        if n * p > 0.05:
            assert cover < 0.9995, (n, p, cover)  # not trivially wide


@pytest.mark.parametrize("n,k", [(10, 0), (10, 3), (25, 12), (60, 59), (200, 7)])
def test_betainc_matches_exact_binomial_sums(n, k):
    """P(K <= k) for K ~ Binomial(n, p) is I_(1-p)(n - k, k + 1): the regularised incomplete beta
    of the interval's ends against exact rational sums, to 1e-13 relative."""
    from ettcli.uncertainty.statistics import betainc

    for p in (Fraction(1, 1000), Fraction(1, 7), Fraction(1, 2), Fraction(9, 10)):
        exact = float(sum(_binomial_pmf(n, p)[: k + 1]))
        if k < n:
            got = betainc(n - k, k + 1, float(1 - p))
            assert got == pytest.approx(exact, rel=1e-13, abs=1e-300), (n, k, p, got, exact)


def test_quantile_intervals_cover_the_true_quantile_95_percent(replicates):
    rows = [r["quantiles"][0] for r in replicates]
    levels = rows[0]["levels"]
    for j, q in enumerate(levels):
        truth = 0.2 + 1.5 * STD_NORMAL.inv_cdf(q)
        cis = np.array([row["ci95"][j] for row in rows])
        covered = np.mean((cis[:, 0] <= truth) & (truth <= cis[:, 1]))
        if q in (0.1, 0.5, 0.9):
            assert BAND[0] <= covered <= BAND[1], (q, covered)
        else:
            # 2000 samples cannot bound the 0.1% quantiles on the far side (3688 can): that side
            # is infinite and the near side alone must still cover at least 95% (exactly:
            # P(K <= 5) = 0.983 for K ~ Binomial(2000, 0.001)); the normal-approximation rule
            # this replaced covered 81% here
            assert covered >= BAND[0], (q, covered)
            far = 0 if q < 0.5 else 1
            assert np.all(np.isinf(cis[:, far])) and np.all(np.isfinite(cis[:, 1 - far]))


def test_mc_standard_errors_match_the_spread_of_independent_replicates():
    """``mean_std_se`` (validate's Monte Carlo standard errors) against the standard deviation
    of the mean and std over R independent replicates, on a skewed, heavy-tailed distribution
    (exponential: skewness 2, kurtosis 9) where a normal-theory std error would be 2x too small.

    The sample standard deviation of R = 1000 near-normal estimates has a relative error of
    ~1/sqrt(2 R) = 0.022; the band [0.9, 1.11] is +-4.5 of those, and a 3x (even a 1.5x) error
    in either standard error falls outside it."""
    rng = np.random.default_rng(7)
    n = 500
    res = [mean_std_se(rng.exponential(size=n)) for _ in range(R)]
    means = np.array([r["mean"] for r in res])
    stds = np.array([r["std"] for r in res])
    for est, reported in ((means, "mean_se"), (stds, "std_se")):
        rms_se = math.sqrt(np.mean([r[reported] ** 2 for r in res]))
        ratio = rms_se / est.std(ddof=1)
        assert 0.9 < ratio < 1.11, (reported, ratio)
    # and the truth they are the errors of: E = 1, sd = 1 for the unit exponential
    assert abs(means.mean() - 1.0) < 4 * means.std() / math.sqrt(R)
    assert abs(stds.mean() - 1.0) < 4 * stds.std() / math.sqrt(R) + 2e-3  # s is biased by O(1/n)
    assert all(r["n"] == n for r in res)


def _binomial_cdf_exact(n: int, q: Fraction, k: int) -> Fraction:
    """``P(K <= k)`` for ``K ~ Binomial(n, q)`` in exact rational arithmetic."""
    return sum((math.comb(n, j) * q**j * (1 - q) ** (n - j) for j in range(0, k + 1)), Fraction(0))


@pytest.mark.parametrize("n", [1, 2, 5, 10, 37, 100, 250])
@pytest.mark.parametrize("q", ["1/1000", "1/100", "1/10", "1/4", "1/2", "9/10", "99/100", "199/200"])
def test_order_statistic_intervals_are_exact(n, q):
    """The interval's ranks are the exact equal-tailed binomial ones (checked in rational
    arithmetic: each tail at most 2.5% and no tighter rank would do), and on the sample
    0, 1, ..., n-1 (shuffled) the reported values are those order statistics exactly."""
    qf = Fraction(q)
    l, u = order_statistic_ranks(n, float(qf))
    half = Fraction(1, 40)
    below = lambda r: _binomial_cdf_exact(n, qf, r - 1) if r >= 1 else Fraction(0)  # P(K < r)
    assert below(l) <= half and (l == n or below(l + 1) > half)  # l is the largest allowed rank
    assert 1 - below(u) <= half if u <= n else True  # P(K >= u) <= 2.5%
    assert 1 - below(u - 1) > half  # and u the smallest one
    assert 1 - below(u) + below(l) <= Fraction(1, 20)  # coverage >= 95% for every n and q
    rng = np.random.default_rng(n)
    vals, (ci,) = quantiles_with_ci(rng.permutation(n).astype(float), [float(qf)])
    assert ci[0] == (l - 1 if l >= 1 else -math.inf) and ci[1] == (u - 1 if u <= n else math.inf)
    # numpy's linear interpolation, kept inside its own interval (at an extreme level with few
    # samples it lies beyond the order statistic that bounds it)
    assert vals[0] == pytest.approx(min(max(float(qf) * (n - 1), ci[0]), ci[1]), abs=1e-12)
    # a side is unbounded exactly when fewer samples than samples_to_bound are given
    if n >= samples_to_bound(float(qf)):
        assert math.isfinite(ci[0]) and math.isfinite(ci[1])
    else:
        assert not (math.isfinite(ci[0]) and math.isfinite(ci[1]))


def test_order_statistic_ranks_at_large_n_match_the_normal_limit():
    # at n = 1e6 the binomial is normal to ~1e-3 of its sd: ranks n q -/+ 1.96 sqrt(n q (1-q)), +-2
    for q in (0.001, 0.5, 0.975):
        n = 1_000_000
        l, u = order_statistic_ranks(n, q)
        h = 1.959963984540054 * math.sqrt(n * q * (1 - q))
        assert abs(l - (n * q - h)) <= 2 and abs(u - (n * q + h)) <= 2, (q, l, u, n * q - h, n * q + h)


def test_no_samples_give_nan_not_numbers_and_non_finite_samples_are_refused_not_dropped():
    vals, cis = quantiles_with_ci(np.array([]), [0.5])
    assert math.isnan(vals[0]) and all(math.isnan(c) for c in cis[0])
    assert math.isnan(mean_std_se(np.array([1.0]))["mean_se"])
    # dropping them would report the other samples' figures as the whole sample's
    for bad in (np.array([np.nan, np.inf]), np.array([1.0, 2.0, np.nan, 3.0])):
        with pytest.raises(ValueError, match="NaN or inf"):
            quantiles_with_ci(bad, [0.5])
        with pytest.raises(ValueError, match="NaN or inf"):
            mean_std_se(bad)


def test_validate_standard_errors_match_the_spread_of_independent_runs(write_case, tmp_path):
    """End to end: ``ett validate``'s reported Monte Carlo standard errors of the mean and std
    against the spread of those estimates over 100 runs with independent seeds (a fixed-time
    harmonic map, so a run of 200 samples takes ~40 ms). With 100 replicates the spread is
    known to ~1/sqrt(2 * 99) = 7%; the band [0.75, 1.33] is about +-4 of those."""
    case = write_case(harmonic(event={"time": 2.0}, expansion={"variables": ["x", "v"], "order": 2},
                               uncertainty={"x": {"distribution": "normal", "std": 0.05},
                                            "v": {"distribution": "uniform", "half_width": 0.1}}))
    assert run("expand", case, "-o", tmp_path / "se.h5", "-q").exit_code == 0
    res = []
    for seed in range(100):
        r = run("validate", case, tmp_path / "se.h5", "-n", 200, "--seed", seed, "-q", "--json")
        assert r.exit_code == 0, r.output
        res.append(json.loads(r.stdout)["mc"])
    for est, reported in (("mean", "mean_se"), ("std", "std_se")):
        values = np.array([r[est] for r in res])  # (runs, outputs x, v)
        se = np.array([r[reported] for r in res])
        ratio = np.sqrt(np.mean(se**2, axis=0)) / values.std(axis=0, ddof=1)
        assert np.all((ratio > 0.75) & (ratio < 1.33)), (reported, ratio)


def test_validate_compares_the_map_on_draws_independent_of_the_monte_carlos(write_case, tmp_path):
    """``ett validate``'s map figures come from the map's own draw, not the Monte Carlo's: on a
    linear system at a fixed time the order-1 map is exact, so on shared draws the two
    probabilities would be equal for every seed (a comparison that cannot fail). Over 60 seeds
    of 200 samples, P[x < nominal.x] (exactly 1/2 by symmetry) differs between them with the
    spread of two independent estimates, sqrt(p (1 - p) (1/n + 1/N)) (60 replicates know that
    spread to ~9%; the band [0.7, 1.4] is about +-4 of those), and the Monte Carlo's Wilson
    interval holds the map's figure about 95% of the time (binomial(60, 0.95): >= 51 is 0.99)."""
    case = write_case(harmonic(event={"time": 2.0}, expansion={"variables": ["x", "v"], "order": 1},
                               uncertainty={"x": {"distribution": "normal", "std": 0.05},
                                            "v": {"distribution": "uniform", "half_width": 0.1}}))
    assert run("expand", case, "-o", tmp_path / "lin.h5", "-q").exit_code == 0
    diffs, covered, sd = [], 0, None
    for seed in range(60):
        r = run("validate", case, tmp_path / "lin.h5", "-n", 200, "--seed", seed, "-q", "--json",
                "--prob", "x < nominal.x")
        assert r.exit_code == 0, r.output
        out = json.loads(r.stdout)
        assert max(out["max_abs_error"]) < 1e-12  # the map is exact: pointwise, map = full system
        p = out["probabilities"][0]
        diffs.append(p["mc"]["p"] - p["ett"]["p"])
        covered += p["mc"]["ci95"][0] <= p["ett"]["p"] <= p["mc"]["ci95"][1]
        sd = np.sqrt(0.25 * (1 / p["samples"] + 1 / p["ett_samples"]))
        assert abs(p["ett"]["p"] - 0.5) < 4 * np.sqrt(0.25 / p["ett_samples"])
    ratio = np.std(diffs, ddof=1) / sd
    assert 0.7 < ratio < 1.4, (ratio, diffs)
    assert covered >= 51, covered
