"""Numerical degradation and pinned outputs, against independent references.

* pinned outputs: the harmonic oscillator's energy gives the event state in closed form;
* the double-root test: synthetic local polynomials with known roots, in any units;
* invalid samples: counts against a direct numpy count.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from cli_harness import run
from conftest import harmonic
from ettcli import build_system, expand, load_case
from ettcli.errors import DoubleRootEvent, NonFiniteValues
from ettcli.io.ettfile import read_ett, write_ett
from ettcli.engine.ettmap import EttMap
from ettcli.engine.expansion import DOUBLE_ROOT, check_double_root
from ettcli.algebra.polynomial import basis

K, X0, V0 = 2.5, 0.3, 1.1  # the harmonic case: x'' = -k x


def _expand(tmp_path, **over) -> EttMap:
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(harmonic(**over), sort_keys=False))
    return expand(build_system(load_case(p)))


def _plane(expression: str, **over):
    return dict(event={"expression": expression, "direction": "increasing", "t_max": 10.0}, **over)


def test_a_plane_event_pins_its_coordinate_exactly_and_the_rest_matches_the_energy(tmp_path):
    m = _expand(tmp_path, **_plane("x - 0.5"), expansion={"variables": ["x", "v", "k"], "order": 4})
    assert m.attrs["pinned_outputs"] == ["x"] and m.pinned == {"x": 0.5}
    i = m.outputs.index("x")
    assert m.coefficients[i, 0] == 0.5 and not np.any(m.coefficients[i, 1:])  # exactly a constant
    # independent reference: energy v^2 + k x^2 is conserved, so v at x = 0.5 is closed-form
    rng = np.random.default_rng(3)
    d = rng.uniform(-1e-3, 1e-3, size=(20, 3))
    x0, v0, k = X0 + d[:, 0], V0 + d[:, 1], K + d[:, 2]
    v_exact = np.sqrt(v0**2 + k * (x0**2 - 0.25))
    v_ett = m.evaluate(d)[:, m.outputs.index("v")]
    # order-4 truncation at |d| <= 1e-3: ~|d|^5 ~ 1e-15, plus the integrator's ~1e-15 relative
    assert np.max(np.abs(v_ett - v_exact)) < 1e-12
    assert np.all(m.evaluate(d)[:, i] == 0.5)


@pytest.mark.parametrize("expression, value", [("2*x - 1", 0.5), ("x**2 - 0.25", 0.5), ("1e10*(x - 0.5)", 0.5)])
def test_any_event_of_one_state_pins_it_whatever_its_form(tmp_path, expression, value):
    """g(x) = 0 with g' != 0 fixes x locally (implicit function theorem), affine or not."""
    m = _expand(tmp_path, **_plane(expression), expansion={"variables": ["x", "v"], "order": 3})
    assert m.pinned == {"x": value}


@pytest.mark.parametrize("expression", ["x - 0.2*t - 0.45", "x - k/5"])
def test_an_event_that_moves_with_time_or_an_expanded_parameter_pins_nothing(tmp_path, expression):
    m = _expand(tmp_path, **_plane(expression), expansion={"variables": ["x", "v", "k"], "order": 3})
    assert m.pinned == {} and m.attrs["pinned_outputs"] == []
    if expression == "x - k/5":  # reference: x = k/5 at the event, so dx/dk = 1/5 exactly
        i = m.outputs.index("x")
        assert abs(m.coefficients[i, 1 + 2] - 0.2) < 1e-14 and abs(m.coefficients[i, 0] - K / 5) < 1e-15


def test_propagate_reports_a_pinned_output_as_its_value_with_zero_variance(tmp_path):
    m = _expand(tmp_path, **_plane("x - 0.5"), expansion={"variables": ["x", "v"], "order": 4},
                uncertainty={"x": {"distribution": "normal", "std": 0.01},
                             "v": {"distribution": "uniform", "half_width": 0.02}})
    write_ett(m, tmp_path / "p.h5")
    r = run("propagate", tmp_path / "p.h5", "--json", "-q", "--samples", 1000, "--quantiles", "x")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    i = out["outputs"].index("x")
    assert out["pinned"] == {"x": 0.5}
    assert out["mean"][i] == 0.5 and out["std"][i] == 0.0 and out["skewness"][i] is None
    assert all(c == 0.0 for c in np.array(out["covariance"])[i])
    assert out["quantiles"][0]["values"] == [0.5, 0.5, 0.5]
    # the other outputs keep their statistics: v's std against the energy relation, linearised
    # v_e = sqrt(v0^2 + k (x0^2 - 1/4)): dv/dx0 = k x0 / v_e, dv/dv0 = v0 / v_e
    ve = math.sqrt(V0**2 + K * (X0**2 - 0.25))
    sd_lin = math.hypot(K * X0 / ve * 0.01, V0 / ve * 0.02 / math.sqrt(3))
    j = out["outputs"].index("v")
    assert abs(out["std"][j] - sd_lin) < 2e-3 * sd_lin  # nonlinear terms: O(std^2 / v) ~ 1e-3 relative
    r = run("propagate", tmp_path / "p.h5", "-q")
    assert "pinned by the event: x = 0.5 " in r.stdout


def test_files_without_the_attribute_fall_back_to_the_map():
    b = basis(2, 2)
    c = np.zeros((3, b.n_terms))
    c[0, 0], c[0, 1:] = 0.05, 1e-19  # rounding noise: pinned
    c[1, 0], c[1, 1] = 0.05, 1e-12 * 0.05 * 2  # a real (tiny) dependence: not pinned
    c[2, 0], c[2, 1] = 1.0, 0.3
    m = EttMap("event", 2, ["x", "v"], ["z", "w", "t"], np.zeros(2), c[:, 0].copy(), c, None, {})
    assert m.pinned == {"z": 0.05}
    assert not np.any(m.with_pinned_exact()[0, 1:]) and m.with_pinned_exact()[1, 1] == c[1, 1]
    m.attrs["pinned_outputs"] = []  # the writer's word wins
    assert m.pinned == {}


def _local(h: list[float], x_rates: list[float], m: int = 1):
    """G and X over basis(m + 1, k) whose only terms are in dt: h_j and the state's x_j."""
    k = len(h) - 1
    big = basis(m + 1, k)
    G, X = np.zeros(big.n_terms), np.zeros((1, big.n_terms))
    for j in range(k + 1):
        e = np.zeros(m + 1, dtype=np.int64)
        e[m] = j
        G[big.index(e)], X[0, big.index(e)] = h[j], x_rates[j]
    return G, X, m, k


@pytest.mark.parametrize("g_unit, t_unit", [(1.0, 1.0), (1e12, 1.0), (1e-9, 1e3), (1.0, 1e-6)])
def test_double_root_test_separates_simple_from_double_roots_in_any_units(g_unit, t_unit):
    """h(s) = (s + delta)^2 - delta^2 (a double root located to delta) against h(s) = s - s^2/4.

    Rescaling g (by g_unit) or time (by t_unit) must not change the verdict or the reported
    separation: the test compares a time with a time.
    """
    x = [1.0, -0.5 / t_unit, 0.1 / t_unit**2]  # a state whose time scale is ~t_unit
    delta = 1e-9 * t_unit
    double_h = [0.0, g_unit * 2 * delta / t_unit**2, g_unit / t_unit**2]  # other root at -2 delta
    simple_h = [0.0, g_unit / t_unit, -0.25 * g_unit / t_unit**2]  # other root at 4 t_unit
    for h, double in ((double_h, True), (simple_h, False)):
        G, X, m, k = _local(h, x)
        if double:
            with pytest.raises(DoubleRootEvent, match="double root"):
                check_double_root("event.expression", "g", G, X, m, k, 5.0 * t_unit, 0.0)
        else:
            sep = check_double_root("event.expression", "g", G, X, m, k, 5.0 * t_unit, 0.0)
            # other root at s = 4 t_unit; tau = heyoka's rho = min((1/0.5)^1, (1/0.1)^(1/2)) t_unit = 2 t_unit
            assert sep == pytest.approx(2.0, rel=1e-12)


def test_double_root_threshold_is_where_the_docs_say():
    x = [1.0, -1.0, 0.0]  # tau = 1 (from |x0/x1|; T - t0 = 5)
    for ratio, raises in ((0.5 * DOUBLE_ROOT, True), (2.0 * DOUBLE_ROOT, False)):
        G, X, m, k = _local([0.0, ratio, 1.0], x)  # other root at |h1/h2| = ratio
        if raises:
            with pytest.raises(DoubleRootEvent):
                check_double_root("e", "g", G, X, m, k, 5.0, 0.0)
        else:
            assert check_double_root("e", "g", G, X, m, k, 5.0, 0.0) == pytest.approx(ratio, rel=1e-9)


def test_shipped_events_are_far_from_double_roots(tmp_path):
    from conftest import CASES

    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", tmp_path / "k.h5", "-q")
    assert r.exit_code == 0, r.output
    m = read_ett(tmp_path / "k.h5")
    assert m.attrs["root_separation"] > 1e-2 and m.pinned == {}  # a sphere: x and y both vary


def test_an_event_at_t0_in_the_other_direction_is_skipped_to_the_next_crossing(tmp_path):
    """Defined behaviour: x0 = 0.3 is on x - 0.3 = 0 but x increases there; with direction
    'decreasing' that is no crossing, and the map is the one of the next (decreasing) one."""
    m = _expand(tmp_path, event={"expression": "x - 0.3", "direction": "decreasing", "t_max": 10.0},
                expansion={"variables": ["x", "v"], "order": 2})
    w = math.sqrt(K)
    # x(t) = A sin(w t + phi) returns to 0.3, decreasing, at t = (pi - 2 phi) / w
    phi = math.atan2(X0 * w, V0)
    assert abs(m.attrs["t_event"] - (math.pi - 2 * phi) / w) < 1e-13
    assert m.pinned == {"x": 0.3}


def _linear_map() -> EttMap:
    b = basis(1, 1)
    c = np.array([[0.0, 1.0], [1.0, 2.0]])  # a = d, w = 1 + 2 d
    return EttMap("time", 1, ["x"], ["a", "w"], np.zeros(1), c[:, 0].copy(), c, None, {})


def test_invalid_samples_are_counted_exactly_and_refused():
    from ettcli.uncertainty.propagate import summarize_samples

    m = _linear_map()
    rng = np.random.default_rng(7)
    vals = m.evaluate(rng.normal(size=(5000, 1)))
    expected = int(np.count_nonzero(vals[:, 0] < 0))  # sqrt(a) is NaN exactly there
    for probs, quants in ((["sqrt(a) < 1"], []), ([], ["sqrt(a)"])):
        with pytest.raises(NonFiniteValues, match=f"at {expected} of 5000 samples"):
            summarize_samples(m, vals, probs, quants, [0.5])
    # a conjunction is undefined only where its defined operands do not decide it (w > 0 there)
    guarded = int(np.count_nonzero((vals[:, 0] < 0) & (vals[:, 1] > 0)))
    assert 0 < guarded < expected
    with pytest.raises(NonFiniteValues, match=f"at {guarded} of 5000 samples"):
        summarize_samples(m, vals, ["w > 0 and not sqrt(a) > 1"], [], [0.5])
    bad_w = int(np.count_nonzero(vals[:, 1] <= 0))  # log(w): NaN below 0, -inf at 0
    with pytest.raises(NonFiniteValues, match=f"at {bad_w} of 5000"):
        summarize_samples(m, vals, ["log(w) < 0"], [], [0.5])
    # defined everywhere: a number, equal to the direct count
    p, _ = summarize_samples(m, vals, ["sqrt(a**2) < 1"], [], [0.5])
    assert p[0]["p"] == np.count_nonzero(np.abs(vals[:, 0]) < 1) / 5000


def test_validate_marks_a_pinned_output_and_leaves_it_out_of_the_plots(tmp_path, monkeypatch):
    from ettcli import figures as _plots

    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(harmonic(**_plane("x - 0.5"), expansion={"variables": ["x", "v"], "order": 3},
                                         uncertainty={"x": {"distribution": "normal", "std": 0.01}}), sort_keys=False))
    assert run("expand", p, "-o", tmp_path / "p.h5", "-q").exit_code == 0
    seen = {}
    real = _plots.histograms

    def spy(outputs, mc, ev, *a, **k):
        seen["outputs"], seen["cols"] = list(outputs), mc.shape[1]
        return real(outputs, mc, ev, *a, **k)

    monkeypatch.setattr(_plots, "histograms", spy)
    r = run("validate", p, tmp_path / "p.h5", "-n", 64, "--json", "-q", "--plots", tmp_path / "figs")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["pinned"] == {"x": 0.5} and seen == {"outputs": ["v", "t"], "cols": 2}
    i = out["outputs"].index("x")
    assert out["ett"]["mean"][i] == 0.5 and out["ett"]["std"][i] == 0.0
    # the Monte Carlo's x at its own located events: 0.5 to the event location's rounding
    assert out["max_abs_error"][i] < 1e-13
