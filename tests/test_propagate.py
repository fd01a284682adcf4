"""`ett propagate`: exact moments, sampled probabilities against exact distributions, errors."""

import json
import math

import pytest
from typer.testing import CliRunner

from conftest import CASES, harmonic
from ettcli import build_system, expand, load_case
from ettcli.io.ettfile import write_ett
from ettcli.cli.app import app

runner = CliRunner()


def run(*args, input=None):
    return runner.invoke(app, [str(a) for a in args], input=input)


def one_line_error(r, *fragments):
    assert r.exit_code == 2, (r.exit_code, r.output)
    errs = [l for l in r.stderr.splitlines() if l.startswith("ett: error")]
    assert len(errs) == 1 and "Traceback" not in r.output, r.output
    for f in fragments:
        assert f in errs[0], (f, errs[0])


@pytest.fixture(scope="module")
def linear_file(tmp_path_factory):
    """Harmonic STTs at a fixed time: a linear map, so Gaussian inputs give Gaussian outputs."""
    d = tmp_path_factory.mktemp("lin")
    case = harmonic(event={"time": 1.3}, expansion={"variables": ["x", "v"], "order": 4},
                    uncertainty={"x": {"distribution": "normal", "std": 0.02},
                                 "v": {"distribution": "normal", "std": 0.05, "mean": 0.01}})
    import yaml

    p = d / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    m = expand(build_system(load_case(p)))
    write_ett(m, d / "lin.h5")
    return d / "lin.h5"


def test_json_moments_of_a_linear_gaussian_map(linear_file):
    w, t = math.sqrt(2.5), 1.3
    a, b = math.cos(w * t), math.sin(w * t) / w  # x(t) = a x0 + b v0
    r = run("propagate", linear_file, "--json", "-q")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for key in ("outputs", "mean", "std", "covariance", "skewness", "kurtosis", "probabilities", "quantiles"):
        assert key in out
    i = out["outputs"].index("x")
    x0 = a * 0.3 + b * 1.1
    assert abs(out["mean"][i] - (x0 + b * 0.01)) < 1e-13
    assert abs(out["std"][i] - math.hypot(a * 0.02, b * 0.05)) < 1e-13
    assert abs(out["skewness"][i]) < 1e-9 and abs(out["kurtosis"][i] - 3.0) < 1e-9  # Gaussian


def test_sampled_probability_and_quantiles_match_the_exact_gaussian(linear_file):
    w, t = math.sqrt(2.5), 1.3
    a, b = math.cos(w * t), math.sin(w * t) / w
    mu = a * 0.3 + b * (1.1 + 0.01)
    sd = math.hypot(a * 0.02, b * 0.05)
    c = mu + 0.7 * sd
    p_exact = 0.5 * (1 + math.erf(0.7 / math.sqrt(2)))
    n = 200_000
    r = run("propagate", linear_file, "--json", "-q", "--samples", n, "--prob", f"x < {c!r}",
            "--quantiles", "x - nominal.x", "--levels", "0.1,0.5,0.975")
    out = json.loads(r.stdout)
    p = out["probabilities"][0]
    se = math.sqrt(p_exact * (1 - p_exact) / n)
    assert abs(p["p"] - p_exact) < 4 * se
    assert p["ci95"][0] < p["p"] < p["ci95"][1] and p["samples"] == n
    q = out["quantiles"][0]
    # normal quantiles of x - x_nominal: N(b*0.01, sd^2)
    z = {0.1: -1.2815515655446004, 0.5: 0.0, 0.975: 1.959963984540054}
    for lev, val, ci in zip(q["levels"], q["values"], q["ci95"]):
        exact = b * 0.01 + z[lev] * sd
        assert ci[0] - 1e-12 <= exact <= ci[1] + 1e-12, (lev, val, exact, ci)
    # reproducible: the same seed gives the same numbers
    again = json.loads(run("propagate", linear_file, "--json", "-q", "--samples", n, "--prob", f"x < {c!r}").stdout)
    assert again["probabilities"][0]["p"] == p["p"]


@pytest.mark.parametrize("name,outputs", [("kepler_sphere", ["x", "y", "vx", "vy", "t"]),
                                          ("siren_lander", ["x", "z", "vx", "vz", "t"])])
def test_pipe_from_expand(name, outputs):
    r1 = run("expand", CASES / name / "case.yaml", "-o", "-", "-q")
    assert r1.exit_code == 0
    r2 = runner.invoke(app, ["propagate", "-", "--json", "-q"], input=r1.stdout_bytes)
    assert r2.exit_code == 0, r2.output
    out = json.loads(r2.stdout)
    assert out["outputs"] == outputs
    # every output spreads, except the event coordinate itself (z = h on the lander's event)
    spread = [s > 0 for o, s in zip(outputs, out["std"]) if not (name == "siren_lander" and o == "z")]
    assert all(spread)
    assert all(c is not False for c in out["trust"]["converging"])


def test_table_output(linear_file):
    r = run("propagate", linear_file, "-q", "--prob", "x < 0", "--samples", 1000)
    assert r.exit_code == 0
    assert "exact moments" in r.stdout and "P[x < 0]" in r.stdout


def test_uncertainty_file_overrides(linear_file, tmp_path):
    u = tmp_path / "u.yaml"
    u.write_text("x: {distribution: uniform, half_width: 0.01}\n")
    out = json.loads(run("propagate", linear_file, "--json", "-q", "--uncertainty", u).stdout)
    w, t = math.sqrt(2.5), 1.3
    a = math.cos(w * t)
    assert abs(out["std"][0] - abs(a) * 0.01 / math.sqrt(3)) < 1e-14  # v is now fixed


@pytest.mark.parametrize("ufile,fragments", [
    ("q: {distribution: normal, std: 0.1}\n", ["--uncertainty", "uncertainty", "'q' is not an expansion variable"]),
    ("x: {distribution: normal}\n", ["x.std", "missing"]),
    ("x: {distribution: normal, std: -1}\n", ["x.std", "greater than 0"]),
    ("x: {distribution: uniform, half_width: 0}\n", ["x.half_width", "greater than 0"]),
    ("x: {distribution: uniform}\n", ["x", "half_width, or both low and high"]),
    ("x: [1, 2]\n", ["x", "'distribution' key"]),
])
def test_bad_uncertainty_is_one_line(linear_file, tmp_path, ufile, fragments):
    u = tmp_path / "u.yaml"
    u.write_text(ufile)
    one_line_error(run("propagate", linear_file, "--uncertainty", u), *fragments)


def test_bad_files_and_expressions(linear_file, tmp_path):
    (tmp_path / "x.h5").write_text("nope")
    one_line_error(run("propagate", tmp_path / "x.h5"), "not an HDF5 file")
    one_line_error(run("propagate", tmp_path / "missing.h5"), "not found")
    import h5py

    newer = tmp_path / "newer.h5"
    newer.write_bytes(linear_file.read_bytes())
    with h5py.File(newer, "a") as f:
        f.attrs["format_version"] = 99
    one_line_error(run("propagate", newer), "newer than this ett reads")
    one_line_error(run("propagate", linear_file, "--prob", "zz < 1"), "--prob", "unknown name 'zz'", "known names: x, v")
    one_line_error(run("propagate", linear_file, "--prob", "x + 1"), "--prob", "not a condition")
    one_line_error(run("propagate", linear_file, "--quantiles", "x < 1"), "--quantiles", "a comparison")
    one_line_error(run("propagate", linear_file, "--quantiles", "x", "--levels", "0.5,1.5"), "--levels")
    one_line_error(run("propagate", linear_file, "--prob", "nominal.q > 0"), "unknown name 'nominal.q'")


def test_raw_moment_distributions_cannot_be_sampled(linear_file, tmp_path):
    u = tmp_path / "u.yaml"
    u.write_text("x: {distribution: moments, raw: [0, 1.0e-4, 0, 3.0e-8, 0, 1.5e-11, 0, 1.05e-14, 0, 9.45e-18, 0, "
                 "1.0395e-20, 0, 1.35e-23, 0, 2.0e-26]}\n")
    r = run("propagate", linear_file, "--json", "-q", "--uncertainty", u)
    assert r.exit_code == 0, r.output  # exact moments need no samples
    one_line_error(run("propagate", linear_file, "--uncertainty", u, "--prob", "x < 0"), "cannot be sampled")


def test_a_condition_guarded_where_it_is_undefined_is_computed():
    """'y > 0 and sqrt(y) < 0.2': where y <= 0 the guard decides, and the sqrt's NaN there does
    not matter (the refusal's advice; it was refused at every guarded sample whatever the
    guard). The same for '&', and for 'or' with the guard True. An unguarded sqrt, or a guard
    that does not decide (y > -1), is still refused."""
    import numpy as np
    import pytest

    from ettcli.engine.ettmap import EttMap
    from ettcli.errors import NonFiniteValues
    from ettcli.uncertainty.propagate import summarize_samples

    ett = EttMap("time", 1, ["a"], ["y"], np.zeros(1), np.zeros(1), np.array([[0.0, 1.0]]), None, {})
    y = np.random.default_rng(1).normal(size=(4000, 1))
    inside = float(np.mean((y[:, 0] > 0) & (y[:, 0] < 0.04)))
    for text in ("y > 0 and sqrt(y) < 0.2", "(y > 0) & (sqrt(y) < 0.2)", "sqrt(y) < 0.2 and y > 0"):
        [p], _ = summarize_samples(ett, y, [text], [], [])
        assert p["p"] == inside, text
    [p], _ = summarize_samples(ett, y, ["y <= 0 or sqrt(y) >= 0.2"], [], [])
    assert p["p"] == 1.0 - inside
    for text in ("sqrt(y) < 0.2", "y > -1 and sqrt(y) < 0.2", "y > 0 or sqrt(y) < 0.2"):
        with pytest.raises(NonFiniteValues, match="NaN or inf at"):
            summarize_samples(ett, y, [text], [], [])


def test_an_order_1_map_says_it_has_no_trust_estimate(tmp_path):
    """At order 1 the trust estimate has no lower order to compare with: '-' and a warning, not a
    silent blank (a review found the pendulum's order-1 std of t 11% low with no word);
    splitting, which needs the estimate, refuses order 1 before any work."""
    import yaml

    from cli_harness import assert_one_line_error, run

    case = yaml.safe_load((CASES / "pendulum_wide" / "case.yaml").read_text())
    case["expansion"]["order"] = 1
    case.get("settings", {}).pop("splitting", None)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(case))
    r = run("expand", p, "-o", tmp_path / "o.h5", "-q", "--no-split")
    assert r.exit_code == 0, r.output
    r = run("propagate", tmp_path / "o.h5")
    assert r.exit_code == 0 and "order 1: the trust estimate" in r.stderr and "needs order >= 2" in r.stderr
    r = run("expand", p, "-o", tmp_path / "s.h5", "--split", "0.01")
    assert_one_line_error(r, 2, "expansion.order", "got 1", "needs order >= 2")
    assert not (tmp_path / "s.h5").exists()
    # the value from the flag is the flag's (the file's order is 4)
    r = run("expand", CASES / "pendulum_wide" / "case.yaml", "-o", tmp_path / "s.h5", "--order", 1)
    assert_one_line_error(r, 2, "--order", "got 1", "--no-split")
