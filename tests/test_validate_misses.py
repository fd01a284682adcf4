"""``settings.validate.max_miss_fraction``: validate prints its results, then exits 3 when more
Monte Carlo samples than that fraction missed the event (the comparison excludes them, so it
describes a conditioned population, not the stated uncertainty)."""

import json

import pytest
import yaml

from cli_harness import assert_one_line_error, run
from conftest import harmonic

# the first crossing of x = 0.74 upwards: the nominal amplitude is 0.7576 and its spread under
# these deviations ~0.014, so about 10% of the samples never reach x = 0.74 (they miss)
MISSING = harmonic(event={"expression": "x - 0.74", "direction": "increasing", "t_max": 3.0},
                   expansion={"variables": ["x", "v"], "order": 3},
                   uncertainty={"x": {"distribution": "normal", "std": 0.02},
                                "v": {"distribution": "normal", "std": 0.02}})


@pytest.fixture(scope="module")
def missing(tmp_path_factory):
    d = tmp_path_factory.mktemp("miss")
    (d / "case.yaml").write_text(yaml.safe_dump(MISSING))
    assert run("expand", d / "case.yaml", "-o", d / "m.h5", "-q").exit_code == 0
    return d


def with_settings(d, name, settings):
    p = d / name
    p.write_text(yaml.safe_dump({**MISSING, "settings": settings}))
    return p


def test_too_many_misses_print_the_results_then_exit_3(missing, tmp_path):
    out = tmp_path / "r.json"
    r = run("validate", missing / "case.yaml", missing / "m.h5", "-n", 400, "-q", "--json", "--json-file", out)
    line = assert_one_line_error(r, 3, "missed the event", "settings.validate.max_miss_fraction = 0.001",
                                 "raise event.t_max", "raise the setting")
    res = json.loads(r.stdout)  # the results came first, complete
    assert res == json.loads(out.read_text())
    assert res["samples"] == 400 and 0.05 * 400 < res["missed"] < 0.2 * 400 and res["triggered"] + res["missed"] == 400
    assert f"{res['missed']} of 400 Monte Carlo samples ({res['missed'] / 400:.3g})" in line
    # the table too, then the error
    r = run("validate", missing / "case.yaml", missing / "m.h5", "-n", 400, "-q")
    assert r.exit_code == 3 and f"{res['missed']} missed it" in r.stdout


def test_the_threshold_is_a_setting(missing):
    n = 400
    base = json.loads(run("validate", missing / "case.yaml", missing / "m.h5", "-n", n, "-q", "--json").stdout)
    frac = base["missed"] / n
    # at the observed fraction the check passes (not more than), just below it fails
    ok = with_settings(missing, "ok.yaml", {"validate": {"max_miss_fraction": frac}})
    r = run("validate", ok, missing / "m.h5", "-n", n, "-q", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["missed"] == base["missed"]
    strict = with_settings(missing, "strict.yaml", {"validate": {"max_miss_fraction": frac - 1 / (2 * n)}})
    assert_one_line_error(run("validate", strict, missing / "m.h5", "-n", n, "-q"), 3, "strict.yaml",
                          "settings.validate.max_miss_fraction")


def test_no_misses_pass_at_a_zero_threshold(missing):
    # a small uncertainty (given with --uncertainty: it overrides the file's): every sample
    # crosses x = 0.74, so even a zero threshold passes
    p = with_settings(missing, "zero.yaml", {"validate": {"max_miss_fraction": 0}})
    u = missing / "small.yaml"
    u.write_text("x: {distribution: normal, std: 1.0e-4}\n")
    r = run("validate", p, missing / "m.h5", "-n", 100, "-q", "--json", "--uncertainty", u)
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["missed"] == 0


def test_stop_events_stop_a_sample_short_of_its_event_and_nothing_else(tmp_path):
    """``simulate(..., stops=...)``: a sample stops where a stop expression crosses zero and has
    missed the event. On the harmonic oscillator to its maximum amplitude A = sqrt(x0^2 + v0^2/k)
    (closed form), a stop at x = 0.74 is crossed first exactly by the samples with A > 0.74; a
    stop never crossed changes nothing but the last bits of the event's root (a second event in
    heyoka's search: measured 5e-16 at most)."""
    import numpy as np

    from ettcli import build_system, load_case
    from ettcli.model.expressions import parse
    from ettcli.montecarlo.simulate import simulate

    p = tmp_path / "h.yaml"
    p.write_text(yaml.safe_dump(harmonic(expansion={"variables": ["x", "v"], "order": 2})))
    system = build_system(load_case(p))
    d = np.random.default_rng(5).normal(0, 0.02, (200, 2))
    stop = [system.resolver.expression(parse("x - 0.74", "test"))]
    never = [system.resolver.expression(parse("x + 5", "test"))]
    out0, hit0 = simulate(system, system.problem, d)
    out1, hit1 = simulate(system, system.problem, d, stops=stop)
    out2, hit2 = simulate(system, system.problem, d, stops=never)
    x0, v0 = 0.3 + d[:, 0], 1.1 + d[:, 1]
    amp = np.sqrt(x0**2 + v0**2 / 2.5)
    assert hit0.all() and 0 < np.sum(amp > 0.74) < 200  # the sample has both kinds
    np.testing.assert_array_equal(hit1, amp < 0.74)
    np.testing.assert_allclose(out1[hit1], out0[hit1], rtol=0, atol=4e-15)  # O(1) values: a few ulps
    assert np.isnan(out1[~hit1]).all()
    np.testing.assert_allclose(out2, out0, rtol=0, atol=4e-15)
    np.testing.assert_array_equal(hit2, hit0)
