"""Exact moments of polynomial maps against tensor-product Gauss quadrature.

Gauss-Hermite with q nodes integrates polynomials of degree <= 2q - 1 exactly against the
normal density, Gauss-Legendre likewise against the uniform one. A map of order 4 raised to
the 4th power has degree 16 per variable, so q = 12 nodes per variable is exact; the only
differences are rounding (~1e-16 relative per node sum), hence the 1e-12 tolerances.
"""

import itertools

import numpy as np
import pytest
from numpy.polynomial.hermite_e import hermegauss
from numpy.polynomial.legendre import leggauss

from ettcli.io.config import validate_uncertainty
from ettcli.uncertainty.distributions import input_model, normal_raw_moments, uniform_raw_moments
from ettcli.errors import InputError
from ettcli.uncertainty.moments import moments
from ettcli.algebra.polynomial import basis

Q = 12


def gauss_normal(mean, std):
    x, w = hermegauss(Q)
    return mean + std * x, w / w.sum()


def gauss_uniform(lo, hi):
    x, w = leggauss(Q)
    return lo + (x + 1) * (hi - lo) / 2, w / 2


def quadrature_moments(C, b, rules, max_moment=4):
    grids = list(itertools.product(range(Q), repeat=len(rules)))
    idx = np.array(grids)
    pts = np.stack([rules[v][0][idx[:, v]] for v in range(len(rules))], axis=1)
    w = np.prod(np.stack([rules[v][1][idx[:, v]] for v in range(len(rules))], axis=1), axis=1)
    vals = b.evaluate(C, pts)
    mean = w @ vals
    cen = vals - mean
    cov = (cen * w[:, None]).T @ cen
    central = {r: w @ cen**r for r in range(2, max_moment + 1)}
    return mean, cov, central


def random_map(nvars, order=4, n_out=3, seed=0):
    rng = np.random.default_rng(seed)
    b = basis(nvars, order)
    # coefficients decaying with degree, like a real Taylor map
    C = rng.normal(size=(n_out, b.n_terms)) * 0.7 ** b.degrees[None, :]
    return C, b


def rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max()


def test_mixed_normal_uniform_matches_quadrature():
    C, b = random_map(3)
    unc = validate_uncertainty({"a": {"distribution": "normal", "std": 0.3, "mean": 0.1},
                                "b": {"distribution": "uniform", "low": -0.2, "high": 0.5},
                                "c": {"distribution": "uniform", "half_width": 0.4}}, "u")
    r = moments(C, b, input_model(unc, ["a", "b", "c"], "u"), max_moment=4)
    mean, cov, central = quadrature_moments(C, b, [gauss_normal(0.1, 0.3), gauss_uniform(-0.2, 0.5),
                                                   gauss_uniform(-0.4, 0.4)])
    assert rel(r["mean"], mean) < 1e-12
    assert rel(r["covariance"], cov) < 1e-12
    for k in (2, 3, 4):
        assert rel(r["central"][:, k], central[k]) < 1e-12, k
    np.testing.assert_allclose(r["skewness"], central[3] / np.diag(cov) ** 1.5, rtol=1e-11)
    np.testing.assert_allclose(r["kurtosis"], central[4] / np.diag(cov) ** 2, rtol=1e-11)  # not excess


def test_raw_moments_from_central_are_consistent():
    C, b = random_map(2, seed=4)
    unc = validate_uncertainty({"a": {"distribution": "normal", "std": 0.2}, "b": {"distribution": "normal",
                                                                                  "std": 0.1, "mean": 0.05}}, "u")
    r = moments(C, b, input_model(unc, ["a", "b"], "u"), max_moment=4)
    x, w = gauss_normal(0.0, 0.2)
    y, v = gauss_normal(0.05, 0.1)
    X, Y = np.meshgrid(x, y, indexing="ij")
    W = np.outer(w, v).ravel()
    vals = b.evaluate(C, np.c_[X.ravel(), Y.ravel()])
    for k in (1, 2, 3, 4):
        assert rel(r["raw"][:, k], W @ vals**k) < 1e-12


def test_correlated_normal_matches_quadrature_after_cholesky():
    C, b = random_map(3, seed=1)
    cov = np.array([[0.04, 0.018, -0.01], [0.018, 0.09, 0.0], [-0.01, 0.0, 0.0225]])
    mean = np.array([0.02, -0.01, 0.0])
    unc = validate_uncertainty({"pos": {"distribution": "mvnormal", "variables": ["a", "b", "c"],
                                        "covariance": cov.tolist(), "mean": mean.tolist()}}, "u")
    r = moments(C, b, input_model(unc, ["a", "b", "c"], "u"), max_moment=4)
    # reference: d = mean + L z with z ~ N(0, I), integrated over z on a Gauss-Hermite grid
    L = np.linalg.cholesky(cov)
    x, w = hermegauss(Q)
    w = w / w.sum()
    idx = np.array(list(itertools.product(range(Q), repeat=3)))
    z = x[idx]
    W = np.prod(w[idx], axis=1)
    vals = b.evaluate(C, mean[None, :] + z @ L.T)
    m = W @ vals
    cen = vals - m
    assert rel(r["mean"], m) < 1e-12
    assert rel(r["covariance"], (cen * W[:, None]).T @ cen) < 1e-12
    for k in (3, 4):
        assert rel(r["central"][:, k], W @ cen**k) < 1e-12


def test_moments_distribution_matches_a_direct_sum_over_its_support():
    """A ``moments`` distribution of a skewed three-point law (neither normal nor uniform, so no
    code path of those is reused) against the exact expectation: a finite sum over the three
    support points times Gauss-Hermite nodes for the normal partner. The raw moments fed to ett
    are computed here from the support, independently of ett's moment formulas."""
    C, b = random_map(2, seed=2)
    pts = np.array([-0.25, 0.05, 0.4])
    prob = np.array([0.3, 0.5, 0.2])
    raw = [float(prob @ pts**j) for j in range(1, 17)]  # E[a^j], j = 1..16 (order 4 x moment 4)
    unc = validate_uncertainty({"a": {"distribution": "moments", "raw": raw},
                                "b": {"distribution": "normal", "std": 0.1}}, "u")
    r = moments(C, b, input_model(unc, ["a", "b"], "u"), max_moment=4)
    y, v = gauss_normal(0.0, 0.1)
    A, Y = np.meshgrid(pts, y, indexing="ij")
    W = np.outer(prob, v).ravel()
    vals = b.evaluate(C, np.c_[A.ravel(), Y.ravel()])
    mean = W @ vals
    cen = vals - mean
    assert rel(r["mean"], mean) < 1e-12
    assert rel(r["covariance"], (cen * W[:, None]).T @ cen) < 1e-12
    for k in (3, 4):
        assert rel(r["central"][:, k], W @ cen**k) < 1e-12, k
    for k in (1, 2, 3, 4):
        assert rel(r["raw"][:, k], W @ vals**k) < 1e-12, k


def test_too_few_raw_moments_is_an_input_error():
    C, b = random_map(1, seed=3)
    unc = validate_uncertainty({"a": {"distribution": "moments", "raw": [0.0, 0.01, 0.0]}}, "u")
    with pytest.raises(InputError, match="up to order 3.*up to order 16"):
        moments(C, b, input_model(unc, ["a"], "u"), max_moment=4)


def test_fixed_variables_and_closed_form_raw_moments():
    np.testing.assert_allclose(normal_raw_moments(6, 0.0, 2.0), [1, 0, 4, 0, 48, 0, 960])
    np.testing.assert_allclose(uniform_raw_moments(4, 0.0, 1.0), [1, 1 / 2, 1 / 3, 1 / 4, 1 / 5])
    # a variable without a distribution is fixed at nominal: P(d) = d_b has zero variance
    b = basis(2, 2)
    C = np.zeros((1, b.n_terms))
    C[0, 2] = 1.0
    unc = validate_uncertainty({"a": {"distribution": "normal", "std": 1.0}}, "u")
    r = moments(C, b, input_model(unc, ["a", "b"], "u"))
    assert r["std"][0] == 0.0 and r["mean"][0] == 0.0


def test_non_psd_covariance_is_rejected():
    with pytest.raises(InputError, match="positive semi-definite"):  # already when the uncertainty is read
        unc = validate_uncertainty({"g": {"distribution": "mvnormal", "variables": ["a", "b"],
                                          "covariance": [[1.0, 2.0], [2.0, 1.0]]}}, "u")
        input_model(unc, ["a", "b"], "u")


@pytest.mark.parametrize("c0,std", [(1e9, 1e-3), (7.6e5, 7e-3), (1.0, 1e-9), (0.0, 1e-9)])
def test_variance_of_a_small_spread_about_a_large_value_is_exact(c0, std):
    """p(d) = c0 + a d + b d^2 with d ~ N(0, s^2): var = a^2 s^2 + 2 b^2 s^4 (closed form).
    The variance used to be E[p^2] - E[p]^2, which cancels catastrophically when c0^2 dwarfs
    the variance (std printed 0 for x ~ 7.6e5 with std 7e-3, and for all stds below 1e-8):
    it is now the second moment of the centred polynomial. Tolerance 1e-12 relative: rounding
    of a handful of terms, no cancellation left."""
    a, bq = 0.8, 0.3
    b = basis(1, 2)
    C = np.zeros((1, b.n_terms))
    C[0, b.index(np.array([[0]]))[0]] = c0
    C[0, b.index(np.array([[1]]))[0]] = a
    C[0, b.index(np.array([[2]]))[0]] = bq
    unc = validate_uncertainty({"d": {"distribution": "normal", "std": std}}, "u")
    r = moments(C, b, input_model(unc, ["d"], "u"), max_moment=4)
    var = a**2 * std**2 + 2 * bq**2 * std**4
    assert r["std"][0] == pytest.approx(np.sqrt(var), rel=1e-12)
    assert r["covariance"][0, 0] == pytest.approx(var, rel=1e-12)
    assert r["mean"][0] == pytest.approx(c0 + bq * std**2, rel=1e-15, abs=1e-30)
    # skewness of the closed form: (6 a^2 b s^4 + 8 b^3 s^6) / var^1.5
    assert r["skewness"][0] == pytest.approx((6 * a**2 * bq * std**4 + 8 * bq**3 * std**6) / var**1.5, rel=1e-9)


@pytest.mark.parametrize("offset", [0.0, 1e3, 1e4, 1e6])
def test_a_uniform_far_from_zero_against_its_width_matches_quadrature(offset):
    """U(offset w, (offset + 1) w) with the width w = 5e-7 (a review's U(0.005, 0.0050005) is
    offset 1e4): the latent was U(low, high) itself, and the moment sums of its raw moments
    cancelled (kurtosis 1.5e6 for 1.8 at offset 1e4, std 0 at 1e6). Against Gauss-Legendre
    on the same order-4 map, to 1e-9 relative: the map's polynomial shifted to the interval's
    centre loses about offset x eps of its coefficients (2e-10 at 1e6), nothing more."""
    w = 5e-7
    lo, hi = offset * w, (offset + 1.0) * w
    C, b = random_map(2, seed=5)
    C = C * (1.0 / hi) ** b.degrees[None, :] if offset else C / w ** b.degrees[None, :]  # O(1) per term
    unc = validate_uncertainty({"a": {"distribution": "uniform", "low": lo, "high": hi},
                                "b": {"distribution": "normal", "std": 0.1}}, "u")
    r = moments(C, b, input_model(unc, ["a", "b"], "u"), max_moment=4)
    mean, cov, central = quadrature_moments(C, b, [gauss_uniform(lo, hi), gauss_normal(0.0, 0.1)])
    assert rel(r["mean"], mean) < 1e-9
    assert rel(r["covariance"], cov) < 1e-9
    for k in (3, 4):
        assert rel(r["central"][:, k], central[k]) < 1e-9, k
    np.testing.assert_allclose(r["kurtosis"], central[4] / np.diag(cov) ** 2, rtol=1e-6)


@pytest.mark.parametrize("offset", [1e2, 1e4, 1e6])
def test_the_identity_map_of_an_offset_uniform_has_the_uniforms_moments(offset):
    """y = d, d ~ U(offset, offset + 1): std 1/sqrt(12), skewness 0, kurtosis 9/5 exactly (a
    review's reproduction: kurtosis 1.58e6 at offset 1e4, std 0 at 1e6)."""
    b = basis(1, 1)
    C = np.zeros((1, b.n_terms))
    C[0, b.index(np.array([[1]]))[0]] = 1.0
    unc = validate_uncertainty({"d": {"distribution": "uniform", "low": offset, "high": offset + 1.0}}, "u")
    r = moments(C, b, input_model(unc, ["d"], "u"), max_moment=4)
    # 1e-12: the centred latent's moments are exact; only the mean carries offset's rounding
    assert r["mean"][0] == pytest.approx(offset + 0.5, rel=1e-15)
    assert r["std"][0] == pytest.approx(1 / np.sqrt(12), rel=1e-12)
    assert abs(r["skewness"][0]) < 1e-12 and r["kurtosis"][0] == pytest.approx(1.8, rel=1e-12)


def test_a_moments_distribution_far_from_zero_is_refused_where_its_digits_are_lost():
    """The three-point law shifted far from 0 against its spread, given as raw moments about 0:
    their central parts lose ~(shift / spread)^n eps to rounding, which no later step restores
    (a review: at 0.5 +- 1e-4 a map's kurtosis came out 113.8 for 2.23, and 2.43 for 2.2318 at
    300 +- 1). Refused, naming the input and the order, where a needed central moment is not
    known to 1e-4 of sigma^n; the same law 4.4 sigma from 0 is computed, against its direct sum
    (the rounding left is ~(4.4)^8 eps)."""
    prob = np.array([0.3, 0.5, 0.2])
    b = basis(1, 2)
    C = np.array([[0.3, 1.2, -0.7]])
    for shift, ok in ((650.0, False), (0.5, False), (1.0, True)):
        pts = shift + np.array([-0.25, 0.05, 0.4]) * (1e-3 if shift == 0.5 else 1.0)
        raw = [float(prob @ pts**j) for j in range(1, 9)]  # order 2 x moment 4
        unc = validate_uncertainty({"a": {"distribution": "moments", "raw": raw}}, "u")
        if not ok:
            with pytest.raises(InputError, match=r"^u.a: raw moments about 0 .* central moment of order \d"):
                moments(C, b, input_model(unc, ["a"], "u"), max_moment=4)
            continue
        r = moments(C, b, input_model(unc, ["a"], "u"), max_moment=4)
        vals = b.evaluate(C, pts[:, None])[:, 0]
        mean = prob @ vals
        cen = vals - mean
        assert r["mean"][0] == pytest.approx(mean, rel=1e-12)
        assert r["covariance"][0, 0] == pytest.approx(prob @ cen**2, rel=1e-10)
        assert r["kurtosis"][0] == pytest.approx((prob @ cen**4) / (prob @ cen**2) ** 2, rel=1e-8)


@pytest.mark.parametrize("raw,says", [
    ([0.0, 1.0, 2.0, 1.5], "kurtosis 1.5 is below 1 + skewness^2 = 5"),  # passed before, then exit 3 'rounding'
    ([0.0, 1.0, 0.0, 3.0, 0.0, 5.0], "Hankel matrix of order 4"),  # E[z^6] = 5 < E[z^4]^2 = 9
    ([0.0, 0.0], "the variance E[d^2] - E[d]^2 is 0"),  # blamed on rounding before
    ([0.5, 0.25, 0.125, 0.0625], "the variance E[d^2] - E[d]^2 is 0"),  # a point mass at 0.5
])
def test_raw_moments_no_distribution_has_are_refused_by_their_path(raw, says):
    """A review: moments with a kurtosis below 1 + skewness^2 were accepted (the pairwise
    Cauchy-Schwarz test sees 2 x 2 minors only) and failed later as a rounding problem (exit
    3); a variance of 0 got the rounding message too. Both are input errors naming the path."""
    from ettcli.errors import InputError
    from ettcli.io.config import validate_uncertainty

    with pytest.raises(InputError) as e:
        validate_uncertainty({"x": {"distribution": "moments", "raw": raw}}, "uncertainty")
    assert "uncertainty.x" in str(e.value) and says in str(e.value), str(e.value)


@pytest.mark.parametrize("raw", [
    [0.0, 1.0, 0.0, 3.0, 0.0, 15.0, 0.0, 105.0],  # the standard normal's
    [0.0, 1.0 / 3.0, 0.0, 1.0 / 5.0, 0.0, 1.0 / 7.0],  # uniform on [-1, 1]
    [10.0, 100.01, 1000.3, 10006.0006],  # N(10, 0.1^2) about 0: its central moments lose ~8 digits
    [1.0, 2.0, 5.0, 15.0, 52.0, 203.0],  # Poisson(1): the Bell numbers
])
def test_raw_moments_of_real_distributions_pass_the_hankel_test(raw):
    from ettcli.io.config import validate_uncertainty

    validate_uncertainty({"x": {"distribution": "moments", "raw": raw}}, "uncertainty")
