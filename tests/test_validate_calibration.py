"""validate's verdicts tested like statistics: their false-alarm rate when the map is right
(the Monte Carlo drawn from exactly the map's distribution), their power when it is not, the
probability test against exact hypergeometric sums, and samples that miss the event.

Found by a review: z-scores with the sample's own standard errors alarmed in 35% of runs (n =
10) and 1% (n = 1,000) on a lognormal output the map had exactly; the pooled normal test of two
proportions called 2 of 10,000 against 0 of 200,000 "6.3 standard errors" (exactly p = 0.0045);
and misses (left out of the Monte Carlo's figures, not the map's) made an exact map
"disagree" in every figure."""

import math
from fractions import Fraction

import numpy as np
import pytest

from ettcli.montecarlo.validate import P_LIMIT, Z_LIMIT, disagreements, probability_p_value, z_scores
from ettcli.uncertainty.statistics import mean_std_se, two_sample_p_value

E = math.e
LOGNORMAL = {"mean": math.exp(0.5), "std": math.sqrt((E - 1) * E)}  # y = exp(x), x ~ N(0, 1)
LOGNORMAL["mu4"] = (E**4 + 2 * E**3 + 3 * E**2 - 3) * LOGNORMAL["std"] ** 4  # kurtosis 113.9


def _alarms(draw, mean, std, mu4, n, replicates, rng):
    mom = {"mean": np.array([mean]), "std": np.array([std])}
    out = 0
    for _ in range(replicates):
        mz, sz = z_scores(mom, [mean_std_se(draw(rng, n))], np.array([mu4]))
        out += abs(mz[0]) > Z_LIMIT or abs(sz[0]) > Z_LIMIT
    return out


@pytest.mark.parametrize("n", [10, 1000])
def test_no_false_alarm_on_a_heavy_tailed_output_the_map_has_exactly(n):
    """400 Monte Carlos of y = exp(x) against the exact lognormal moments: no |z| > 5 (before the
    fix about 140 at n = 10 and 4 at n = 1,000; with the map's sigma and mu4 the measured rate
    was 0 of 2,000 at n = 10 to 10,000, so one alarm here would be a defect)."""
    rng = np.random.default_rng(11)
    L = LOGNORMAL
    assert _alarms(lambda r, k: r.lognormal(0, 1, k), L["mean"], L["std"], L["mu4"], n, 400, rng) == 0


def test_without_the_maps_fourth_moment_the_sample_errors_are_used_and_alarm_as_before():
    """The regression the fix removes, shown on the same draws: with ``mu4`` unknown (None), the
    sample's own standard errors alarm in a visible fraction of lognormal runs at n = 10."""
    rng = np.random.default_rng(11)
    L = LOGNORMAL
    mom = {"mean": np.array([L["mean"]]), "std": np.array([L["std"]])}
    alarms = 0
    for _ in range(400):
        s = mean_std_se(rng.lognormal(0, 1, 10))
        s = {**s, "n": 0}  # the old formula: no map-based floor at all
        mz, sz = z_scores(mom, [s])
        alarms += abs(mz[0]) > Z_LIMIT or abs(sz[0]) > Z_LIMIT
    assert alarms > 40  # ~35% measured by the review


def test_a_map_whose_std_is_ten_percent_off_is_found():
    """Power: y ~ N(0, 1), the map claiming std 1.1 (and then 0.9), 10,000 samples: the std's
    z is about 14 (SE ~ 1 / sqrt(2 n) = 0.007): every one of 20 runs flags it; a mean 0.1 off
    (z ~ 10) likewise."""
    rng = np.random.default_rng(3)
    for mean, std, which in ((0.0, 1.1, 1), (0.0, 0.9, 1), (0.1, 1.0, 0)):
        mom = {"mean": np.array([mean]), "std": np.array([std])}
        for _ in range(20):
            z = z_scores(mom, [mean_std_se(rng.normal(0, 1, 10_000))], np.array([3.0 * std**4]))[which][0]
            assert abs(z) > Z_LIMIT, (mean, std, z)


def test_fishers_exact_test_against_the_hypergeometric_closed_form():
    """2 hits of 10,000 and 0 of 200,000: given the 2 hits, both fall in the first sample with
    probability C(10000, 2) / C(210000, 2); the p-value is twice that. The pooled z-test said
    6.3 standard errors."""
    exact = 2 * Fraction(math.comb(10_000, 2), math.comb(210_000, 2))
    # the log-pmf is a difference of lgammas near 2.4e6 (of 210,000!): their rounding, ~5e-10
    # in the log, is the pmf's relative error; 1e-8 is far below any decision's needs
    assert two_sample_p_value(2, 10_000, 0, 200_000) == pytest.approx(float(exact), rel=1e-8)
    assert two_sample_p_value(0, 10_000, 2, 200_000) == pytest.approx(1.0)  # 0 seen where 0.1 expected
    assert two_sample_p_value(5, 10, 5, 10) == 1.0


@pytest.mark.parametrize("n,m,p", [(20, 30, Fraction(1, 10)), (40, 200, Fraction(1, 50)), (15, 15, Fraction(1, 2))])
def test_fishers_test_rejects_at_most_alpha_when_the_proportions_are_equal(n, m, p):
    """Its size, summed exactly over both binomials (no simulation): P(p-value < alpha) <= alpha
    at alpha = 0.05 and 0.01 (the test is conditional and exact, so it holds at every level)."""
    pk = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    pj = [math.comb(m, j) * p**j * (1 - p) ** (m - j) for j in range(m + 1)]
    pv = {(k, j): two_sample_p_value(k, n, j, m) for k in range(n + 1) for j in range(m + 1)}
    for alpha in (0.05, 0.01):
        size = float(sum(pk[k] * pj[j] for (k, j), v in pv.items() if v < alpha))
        assert size <= alpha + 1e-12, (alpha, size)


def test_a_probability_is_tested_with_the_misses_counted_either_way():
    """The Monte Carlo's count over all its samples lies in [k, k + missed]: a map inside that
    range is never flagged; outside, it is tested at the nearer end."""
    k, n, missed, m = 2_000, 9_000, 1_000, 200_000  # the Monte Carlo's P in [0.2, 0.3] over 10,000
    assert probability_p_value(k, n, 50_000, m, missed) == 1.0  # 0.25: inside
    assert probability_p_value(k, n, 40_000, m, missed) == two_sample_p_value(k, n + missed, 40_000, m)
    assert probability_p_value(k, n, 62_000, m, missed) == two_sample_p_value(k + missed, n + missed, 62_000, m)
    assert probability_p_value(k, n, 62_000, m, 0) == two_sample_p_value(k, n, 62_000, m)


def _result(missed, mc_p=0.25, ett_p=0.25, n=9000):
    return {"outputs": ["t"], "pinned": {}, "missed": missed, "mean_z": [12.0], "std_z": [0.0], "rms_error": [0.0],
            "trust": {"estimated_truncation_rms": [0.0]},
            "mc": {"mean": [1.0], "std": [0.1], "mean_se": [0.001], "std_se": [0.001]},
            "ett": {"mean": [1.012], "std": [0.1]},
            "probabilities": [{"expr": "t > 1", "mc": {"p": mc_p}, "ett": {"p": ett_p}, "samples": n,
                               "ett_samples": 200_000}]}


def test_misses_are_named_in_a_moments_verdict_and_spare_a_probability_they_can_explain():
    """A mean 12 standard errors off with 1,000 of 10,000 samples missed: the line says that the
    misses alone can make it; P 0.2222 over the 9,000 that reached against the map's 0.3 is
    inside [2000, 3000] / 10,000 and is not flagged; without misses it is (p ~ 1e-60)."""
    lines = disagreements(_result(1000, mc_p=2000 / 9000, ett_p=0.3))
    assert len(lines) == 1 and "misses alone can make this difference" in lines[0] and "1000 samples" in lines[0]
    lines = disagreements(_result(0, mc_p=2000 / 9000, ett_p=0.3))
    assert len(lines) == 2 and "misses" not in lines[0] and lines[1].startswith("P[t > 1]")
    assert "Fisher's exact test" in lines[1] and "(2000 of 9000)" in lines[1]
    assert P_LIMIT == pytest.approx(5.733e-7, rel=1e-3)


def test_end_to_end_an_exact_map_with_misses_is_not_blamed_for_its_probability(tmp_path):
    """The pendulum (theta0 ~ N(1.4, 0.05^2), order 6: its map is exact to 1e-9 on t) validated
    with t_max cut to 1.82286, so that the slowest ~3% of samples miss the event: P(t > 1.8)
    over the samples that reached it is lower than the map's, which counts the misses too; the
    misses counted either way explain it, and no probability line is printed."""
    import yaml

    from cli_harness import run

    case = {"name": "pend_miss", "state": ["theta", "omega"], "parameters": {"w2": 1.0},
            "dynamics": {"theta": "omega", "omega": "-w2*sin(theta)"},
            "initial_state": {"theta": 1.4, "omega": 0.0},
            "event": {"expression": "theta", "direction": "decreasing", "t_max": 20.0},
            "expansion": {"variables": ["theta"], "order": 6}, "outputs": ["omega", "t"],
            "uncertainty": {"theta": {"distribution": "normal", "std": 0.05}}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(case))
    r = run("expand", str(tmp_path / "c.yaml"), "-o", str(tmp_path / "m.h5"), "-q", "--no-cache")
    assert r.exit_code == 0, r.output
    case["event"]["t_max"] = 1.82286
    case["settings"] = {"validate": {"max_miss_fraction": 0.05}}
    (tmp_path / "cut.yaml").write_text(yaml.safe_dump(case))
    r = run("validate", str(tmp_path / "cut.yaml"), str(tmp_path / "m.h5"), "-n", "4000", "--prob", "t > 1.8",
            "--quantiles", "t", "--levels", "0.5,0.9",
            "--json", "-q", "--no-cache")
    assert r.exit_code == 0, r.output
    import json

    res = json.loads(r.stdout)
    assert 40 < res["missed"] < 400, res["missed"]
    assert not [d for d in res["disagreements"] if d.startswith(("P[", "quantile"))], res["disagreements"]
    assert all("misses alone" in d for d in res["disagreements"] if "standard errors" in d), res["disagreements"]


def _identity():
    from ettcli.engine.ettmap import EttMap

    return EttMap("time", 1, ["x"], ["y"], np.zeros(1), np.zeros(1), np.array([[0.0, 1.0]]))


def _quantile_lines(mc, ett, missed=0):
    from ettcli.montecarlo.validate import compare_samples

    r = compare_samples(_identity(), mc[:, None], ett[:, None], [], ["y"], [0.1, 0.5, 0.9])
    r.update(outputs=[], missed=missed)
    return [d for d in disagreements(r) if d.startswith("quantile")]


def test_quantiles_are_tested_and_calibrated():
    """A quantile of the map is tested as the probability of lying at or below it (a review:
    quantiles were never tested). The same normal for both, 30 seeds: no line at the 10/50/90%
    levels; the map 0.15 std off (10,000 Monte Carlo samples: z ~ 12 at the median, ~9 at the
    10% and 90% levels): flagged at every level; 0.02 off (z ~ 2): not."""
    rng = np.random.default_rng(5)
    for _ in range(30):
        assert _quantile_lines(rng.normal(0, 1, 10_000), rng.normal(0, 1, 200_000)) == []
    lines = _quantile_lines(rng.normal(0, 1, 10_000), rng.normal(0.15, 1, 200_000))
    assert len(lines) == 3 and all("Fisher's exact test" in ln for ln in lines), lines
    assert lines[1].startswith("quantile 0.5 of y: the map's 0.1")
    assert _quantile_lines(rng.normal(0, 1, 10_000), rng.normal(0.02, 1, 200_000)) == []


def test_a_quantile_is_tested_with_the_misses_counted_either_way():
    """The slowest 3% of the Monte Carlo's samples missed (cut off), the map has them: its 90%
    quantile lies above the Monte Carlo's, which the misses counted at or below... or above it
    explain; without the misses counted it would be flagged."""
    rng = np.random.default_rng(6)
    mc = rng.normal(0, 1, 10_000)
    cut = mc < np.quantile(mc, 0.97)
    ett = rng.normal(0, 1, 200_000)
    assert _quantile_lines(mc[cut], ett, missed=int((~cut).sum())) == []
    assert len(_quantile_lines(mc[cut], ett, missed=0)) >= 1


def test_a_diverging_outputs_own_moments_do_not_set_its_standard_errors():
    """The comet's vx: the map's std 22% wide, its kurtosis 6.7 (a diverging series' heavy
    polynomial tails), 1,000 flights of kurtosis ~3. With the map's sigma and mu4 the std's z
    falls under 5 (the wide tails hide the disagreement they are part of); an output whose trust
    figure says 'diverging' is tested with the sample's standard errors: flagged, as before."""
    rng = np.random.default_rng(9)
    mc = rng.normal(0.0685, 0.00468, 1000)
    mom = {"mean": np.array([0.0690]), "std": np.array([0.0057])}
    mu4 = np.array([6.7 * 0.0057**4])
    s = [mean_std_se(mc)]
    assert abs(z_scores(mom, s, mu4, [True])[1][0]) < Z_LIMIT
    assert abs(z_scores(mom, s, mu4, [False])[1][0]) > 1.5 * Z_LIMIT  # (0.0057 - 0.00468) / (0.00468 / sqrt(2000)) ~ 9.7
    assert z_scores(mom, s, mu4, [None]) == z_scores(mom, s, mu4)  # no estimate (order 1): the map's are used
