"""Bad inputs of the statistics settings (``settings.validate.max_miss_fraction``) and of the
quantile levels: one line naming the YAML path or flag and the value, exit 2, before any
Monte Carlo, and no output file left."""

import pytest
import yaml

from cli_harness import assert_bad_input, run
from conftest import harmonic

CASE = harmonic(event={"time": 1.0}, expansion={"variables": ["x"], "order": 2},
                uncertainty={"x": {"distribution": "normal", "std": 0.01}})


@pytest.fixture(scope="module")
def ett_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "case.yaml").write_text(yaml.safe_dump(CASE))
    assert run("expand", d / "case.yaml", "-o", d / "t.h5", "-q").exit_code == 0
    return d / "t.h5"


ROWS = [  # (settings.validate.max_miss_fraction or extra flags, exit code, words)
    ({"max_miss_fraction": -0.1}, 2, ["settings.validate.max_miss_fraction", "greater than or equal to 0", "-0.1"]),
    ({"max_miss_fraction": 1.5}, 2, ["settings.validate.max_miss_fraction", "less than or equal to 1", "1.5"]),
    ({"max_miss_fraction": "a lot"}, 2, ["settings.validate.max_miss_fraction", "valid number", "'a lot'"]),
    ({"max_miss_fraction": float("nan")}, 2, ["settings.validate.max_miss_fraction", "finite", "nan"]),
    ({"max_miss_fraction": float("inf")}, 2, ["settings.validate.max_miss_fraction", "finite", "inf"]),
    ({"max_miss_fraction": True}, 2, ["settings.validate.max_miss_fraction", "expected a number", "got true"]),
    ({"max_miss_fraction": None}, 2, ["settings.validate.max_miss_fraction", "valid number", "None"]),
    ({"max_miss_fraction": [0.1]}, 2, ["settings.validate.max_miss_fraction", "[0.1]"]),
    (["--levels", "0.5,1"], 2, ["--levels", "'0.5,1'", "strictly between 0 and 1"]),
    (["--levels", "0,0.5"], 2, ["--levels", "strictly between 0 and 1"]),
    (["--levels", "nan"], 2, ["--levels", "'nan'", "strictly between 0 and 1"]),
    (["--levels", "median"], 2, ["--levels", "'median'", "comma-separated probabilities"]),
]


@pytest.mark.parametrize("row,code,words", ROWS, ids=[str(r[0]) for r in ROWS])
def test_bad_statistics_inputs(ett_file, tmp_path, row, code, words):
    out, plots = tmp_path / "r.json", tmp_path / "plots"
    case, flags = tmp_path / "case.yaml", []
    if isinstance(row, dict):
        case.write_text(yaml.safe_dump({**CASE, "settings": {"validate": row}}))
    else:
        case.write_text(yaml.safe_dump(CASE))
        flags = row
    args = ["validate", case, ett_file, "-n", 5, "-q", "--quantiles", "x", "--json-file", out, "--plots", plots,
            *flags]
    assert_bad_input(args, code, words, outputs=[out, plots / "histograms.png"])
    if not isinstance(row, dict):  # propagate takes the same flags and says the same
        assert_bad_input(["propagate", ett_file, "-q", "--quantiles", "x", "--json-file", out, *flags], code,
                         words, outputs=[out])


@pytest.mark.parametrize("args,words", [
    (["propagate", "{f}", "--samples", str(10**20), "--prob", "x > 0"], ["--samples"]),
    (["propagate", "{f}", "--at", "x=0.01,x=0.02"], ["--at", "x is given twice"]),
    (["propagate", "{f}", "--at", ""], ["--at", "NAME=DEVIATION"]),
], ids=["samples 1e20", "at repeated", "at empty"])
def test_bad_propagate_flags_found_by_a_review(ett_file, args, words):
    """--samples 1e20 was numpy's 'Maximum allowed dimension exceeded' (internal error);
    --at x=1,x=2 silently evaluated at x+2; --at '' was the nominal point."""
    assert_bad_input([a.format(f=ett_file) for a in args], 2, words)


def test_a_quantile_estimate_stays_inside_its_own_interval_at_an_extreme_level():
    """At level 1 - 1e-7 with 2,000 samples the lower rank is n: the interpolated estimate fell
    below x_(n), outside [x_(n), inf); it is now clamped into the interval, and the level's label
    keeps its digits (99.99999%, not 100.000%)."""
    import numpy as np

    from ettcli.cli.report import _level
    from ettcli.uncertainty.statistics import quantiles_with_ci

    v = np.random.default_rng(5).normal(size=2000)
    for q in (1 - 1e-7, 1e-12, 0.5, 0.999):
        (est,), ((lo, hi),) = quantiles_with_ci(v, [q])
        assert lo <= est <= hi, (q, est, lo, hi)
    assert _level(1 - 1e-7).strip() == "99.99999%" and _level(0.5).strip() == "50.000%"


def test_erf_is_available_in_probabilities(ett_file):
    """erf was listed among the known functions but refused in --prob ('not available here');
    erf is increasing, so P[erf(x) > erf(c)] is P[x > c] on the same samples, exactly."""
    import json
    import math

    c = 0.3
    a = run("propagate", ett_file, "--prob", f"erf(x) > {math.erf(c)!r}", "--json")
    b = run("propagate", ett_file, "--prob", f"x > {c!r}", "--json")
    assert a.exit_code == 0 and b.exit_code == 0, a.output
    pa, pb = (json.loads(r.stdout)["probabilities"][0]["p"] for r in (a, b))
    assert pa == pb
