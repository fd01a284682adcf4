"""The trust estimate against the measured RMS error of the map (docs/trust.md).

The estimate uses no samples (exact moments of the map's homogeneous orders); the measured
error is the exact RMS of ``map - truth`` over the input distribution, by tensor-product Gauss
quadrature (Gauss-Hermite for normal, Gauss-Legendre for uniform inputs), with the truth from
direct integration of the full system at every node (or a closed form). Quadrature, not Monte
Carlo: the error grows like |d|^5, so its square has tails that make a 2000-sample Monte Carlo
RMS uncertain by ~30%; with 6 nodes per variable the leading error term's square (degree 10)
is integrated almost exactly (5 and 6 nodes agree to 1% on both shipped cases).

What is asserted, per case: the geometric mean over the informative outputs of
``estimate / measured`` within a factor 1.5, and every informative output within a factor 2.5.
Measured (order 4): harmonic 0.77 and 0.68; kepler_sphere 2.06 (x), 0.62 (y), 0.99, 1.02,
0.83; siren_lander 0.67, 0.41 (vx), 1.22, 0.84. The two outliers beyond a factor 2 are the
ratio test's known limits (docs/trust.md): kepler x has a small linear part, so the rate from
order 1 is pessimistic; siren vx's terms decay faster up to order 4 (ratio 0.019) than beyond
(0.047), which no estimate from orders <= 4 can see. A trust estimate 3x too large or too small
moves every geometric mean outside its band (3x: 3.0, 2.2, 2.2).
"""

import itertools
import math

import numpy as np
import pytest
from numpy.polynomial.hermite_e import hermegauss
from numpy.polynomial.legendre import leggauss

from conftest import CASES, harmonic
from ettcli import build_system, expand, load_case
from ettcli._cache import IntegratorCache
from ettcli._config import validate_uncertainty
from ettcli._distributions import input_model
from ettcli._moments import moments
from ettcli._montecarlo import simulate
from ettcli._problem import problem_from_case
from ettcli._trust import trust_estimate


def gauss_nodes(model, q: int) -> tuple[np.ndarray, np.ndarray]:
    """Deviations and weights of a q-node-per-latent tensor Gauss rule for ``model``."""
    rules = []
    for lat in model.latents:
        if lat.kind == "normal":
            x, w = hermegauss(q)
            rules.append((x, w / w.sum()))
        else:
            x, w = leggauss(q)
            rules.append((lat.low + (x + 1) * (lat.high - lat.low) / 2, w / 2))
    idx = np.array(list(itertools.product(range(q), repeat=len(rules))))
    z = np.stack([rules[v][0][idx[:, v]] for v in range(len(rules))], axis=1)
    w = np.prod(np.stack([rules[v][1][idx[:, v]] for v in range(len(rules))], axis=1), axis=1)
    return model.c[None, :] + z @ model.A.T, w


def estimate_over_measured(m, model, truth_at, q: int) -> dict:
    """``{output: estimate / measured RMS error}`` over the informative outputs (not an output
    that the event pins, whose error is rounding)."""
    mom = moments(m.coefficients, m.basis, model, max_moment=2)
    est = np.array(trust_estimate(m.coefficients, m.basis, model, mom["std"])["estimated_truncation_rms"])
    d, w = gauss_nodes(model, q)
    err = m.evaluate(d) - truth_at(d)
    measured = np.sqrt(w @ err**2)
    pinned = mom["std"] <= 1e-12 * (1.0 + np.abs(m.nominal_outputs))
    return {o: est[i] / measured[i] for i, o in enumerate(m.outputs) if not pinned[i]}


def check(ratios: dict, case: str) -> None:
    r = np.array(list(ratios.values()))
    assert len(r) >= 2 and np.all(np.isfinite(r)), (case, ratios)
    geo = math.exp(np.mean(np.log(r)))
    assert 1 / 1.5 < geo < 1.5, (case, geo, ratios)
    assert np.all((r > 1 / 2.5) & (r < 2.5)), (case, ratios)


def test_trust_estimate_on_a_harmonic_oscillator_at_a_wide_uncertainty(write_case):
    unc = {"x": {"distribution": "normal", "std": 0.1}, "v": {"distribution": "normal", "std": 0.2},
           "k": {"distribution": "uniform", "half_width": 0.4}}  # 30%, 18% and 16% of nominal
    m = expand(build_system(load_case(write_case(harmonic(uncertainty=unc)))))
    assert m.outputs == ["x", "v", "t"]

    def truth(d):  # the first maximum of x: amplitude and phase / frequency, in closed form
        x0, v0, k = 0.3 + d[:, 0], 1.1 + d[:, 1], 2.5 + d[:, 2]
        w = np.sqrt(k)
        return np.stack([np.hypot(x0, v0 / w), np.zeros_like(x0), np.arctan2(v0 / w, x0) / w], axis=1)

    ratios = estimate_over_measured(m, input_model(validate_uncertainty(unc, "u"), m.variables, "u"), truth, 10)
    assert set(ratios) == {"x", "t"}  # v = 0 is the event itself
    check(ratios, "harmonic")
    assert all(0.5 < r < 2 for r in ratios.values()), ratios  # here within a factor 2 each


@pytest.mark.parametrize("name", ["kepler_sphere", "siren_lander"])
def test_trust_estimate_on_the_shipped_cases(name):
    case = load_case(CASES / name / "case.yaml")
    system = build_system(case)
    cache = IntegratorCache(enabled=False)
    m = expand(system, cache)
    problem = problem_from_case(system)
    problem.variables, problem.outputs = list(m.variables), list(m.outputs)

    def truth(d):
        out, hit = simulate(system, problem, d, cache=cache)
        assert hit.all()
        return out

    ratios = estimate_over_measured(m, input_model(case.model.uncertainty, m.variables, "u"), truth, 6)
    check(ratios, name)
