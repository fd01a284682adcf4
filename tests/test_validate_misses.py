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
