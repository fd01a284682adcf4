"""`ett validate`: Monte Carlo of the full system against the ETT polynomial."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CASES, harmonic
from ettcli import build_system, load_case
from ettcli.engine.integrators import event_integrator, reset
from ettcli.engine.cache import IntegratorCache
from ettcli.montecarlo.simulate import simulate
from ettcli.model.problem import problem_from_case
from ettcli.cli.app import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("val")
    out = {}
    for name in ("kepler_sphere", "siren_lander"):
        p = d / f"{name}.h5"
        assert run("expand", CASES / name / "case.yaml", "-o", p, "-q").exit_code == 0
        out[name] = p
    return out


def test_batch_monte_carlo_matches_scalar_runs_and_counts_misses(write_case):
    # amplitude ~0.7576; the event x = 0.757 is missed by samples whose amplitude is lower
    case = load_case(write_case(harmonic(event={"expression": "x - 0.757", "direction": "increasing",
                                                "t_max": 3.0}, expansion={"variables": ["x", "v"], "order": 3})))
    system = build_system(case)
    dev = np.random.default_rng(3).normal(scale=0.01, size=(37, 2))  # 37: a partial last batch
    problem = problem_from_case(system)
    out, hit = simulate(system, problem, dev, batch=8, threads=2)
    ta, _ = event_integrator(system, problem.event, IntegratorCache(enabled=False))
    n_ref = 0
    for i, d in enumerate(dev):
        reset(ta, system.t0, system.x0 + d, system.par_values)
        oc = ta.propagate_until(3.0)[0]
        fired = int(oc) == -1
        n_ref += fired
        assert hit[i] == fired
        if fired:
            np.testing.assert_allclose(out[i], np.r_[ta.state, ta.time], rtol=0, atol=1e-14)
        else:
            assert np.isnan(out[i]).all()
    assert 0 < n_ref < len(dev)  # the test exercises both


@pytest.mark.parametrize("name", ["kepler_sphere", "siren_lander"])
def test_validate_shipped_cases_errors_shrink_with_the_order(files, tmp_path, name):
    case = load_case(CASES / name / "case.yaml")
    unc = case.model.uncertainty
    results = []
    for factor in (1.0, 0.5):
        lines = []
        for k, dist in unc.items():
            dd = dist.model_dump(exclude_none=True)
            for key in ("std", "half_width"):
                if key in dd:
                    dd[key] *= factor
            lines.append(f"{k}: {json.dumps(dd)}")
        u = tmp_path / f"u{factor}.yaml"
        u.write_text("\n".join(lines) + "\n")
        r = run("validate", CASES / name / "case.yaml", files[name], "-n", 3000, "--json", "-q", "--uncertainty", u)
        assert r.exit_code == 0, r.output
        results.append(json.loads(r.stdout))
    full, half = results
    assert full["triggered"] == full["samples"] == 3000 and full["missed"] == 0
    # MC and ETT means agree within 4 MC standard errors (the map's bias is far smaller)
    z = [v for v in full["mean_z"] if v is not None]  # None: an output constant on the event (z = h)
    assert len(z) >= 4 and np.all(np.abs(z) < 4), full["mean_z"]
    assert full["disagreements"] == [] and half["disagreements"] == []  # a correct map is confirmed
    # the same latent draws at half the size: the order-4 error shrinks by ~2^5 = 32; the
    # next neglected order bends the ratio by a few tens of percent
    ratio = np.array(full["max_abs_error"]) / np.array(half["max_abs_error"])
    informative = np.array(full["max_abs_error"]) > 1e-12  # outputs not identically exact
    assert np.all((ratio[informative] > 20) & (ratio[informative] < 50)), ratio
    # errors are small against the spread of each output
    err, sd = np.array(full["max_abs_error"]), np.array(full["mc"]["std"])
    assert np.all(err[informative] < 1e-2 * sd[informative])
    # the trust estimate is of the right size: within a factor 10 of the measured RMS error
    est = np.array(full["trust"]["estimated_truncation_rms"])
    meas = np.array(full["trust"]["measured_rms_error"])
    assert np.all((est[informative] / meas[informative] > 0.1) & (est[informative] / meas[informative] < 10))


def test_validate_probabilities_quantiles_and_plots(files, tmp_path):
    plots = tmp_path / "plots"
    args = ["validate", CASES / "kepler_sphere" / "case.yaml", files["kepler_sphere"], "-n", 2000, "-q",
            "--prob", "vx < -0.63", "--quantiles", "sqrt((x-nominal.x)**2 + (y-nominal.y)**2)", "--plots", plots]
    r = run(*args, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for key in ("samples", "triggered", "outputs", "max_abs_error", "rms_error", "mc", "ett", "probabilities",
                "quantiles", "plots"):
        assert key in out
    # the map's figures come from its own draw, independent of the Monte Carlo's (a comparison on
    # the same draws shares their sampling error); the two agree within their combined standard
    # errors (3 sigma: a 0.3% chance of a false alarm for a correct map)
    p = out["probabilities"][0]
    assert p["samples"] == out["triggered"] and p["ett_samples"] == out["ett"]["samples"] >= 200_000
    se = np.hypot(*[np.sqrt(x["p"] * (1 - x["p"]) / n) for x, n in ((p["mc"], p["samples"]),
                                                                      (p["ett"], p["ett_samples"]))])
    assert abs(p["mc"]["p"] - p["ett"]["p"]) < 3 * se, (p, se)
    q = out["quantiles"][0]
    for a, b, ci in zip(q["mc"], q["ett"], q["mc_ci95"]):
        # the order-statistic 95% interval spans about +-1.96 standard errors of the quantile
        assert abs(b - a) < 3 / 1.96 * max(ci[1] - a, a - ci[0]), (a, b, ci)
    for f in ("histograms.png", "event_states.png", "error_vs_distance.png"):
        assert (plots / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # plots are never overwritten silently, and the refusal comes before the Monte Carlo
    r = run(*args)
    assert r.exit_code == 2 and "exists" in r.stderr and "--force" in r.stderr
    assert run(*args, "--force").exit_code == 0


def test_interrupt_leaves_no_partial_output(files, tmp_path, monkeypatch):
    import ettcli.montecarlo.validate as V

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(V, "simulate", boom)
    plots = tmp_path / "p"
    r = run("validate", CASES / "kepler_sphere" / "case.yaml", files["kepler_sphere"], "-n", 100, "--plots", plots)
    assert r.exit_code == 130 and "interrupted" in r.stderr
    assert not plots.exists() or not any(plots.iterdir())


def test_validate_rejects_a_file_of_another_case(files, write_case):
    r = run("validate", write_case(harmonic(event={"time": 1.0})), files["kepler_sphere"], "-n", 10)
    # (was `code == 2 and A in err or B in err`: `and` binds first, so any exit code passed)
    assert r.exit_code == 2, r.output
    assert "event map" in r.stderr and "time map" in r.stderr, r.stderr


def test_time_maps_validate_too(write_case, tmp_path):
    c = write_case(harmonic(event={"time": 2.0}, uncertainty={"x": {"distribution": "normal", "std": 0.05}}))
    assert run("expand", c, "-o", tmp_path / "t.h5", "-q").exit_code == 0
    r = run("validate", c, tmp_path / "t.h5", "-n", 500, "--json", "-q")
    out = json.loads(r.stdout)
    # linear dynamics in x, v: the STT map is exact up to rounding
    assert max(out["max_abs_error"][:2]) < 1e-13


def _result(**over):
    """A validate result with one output whose map and Monte Carlo agree (std 1, 10^4 samples)."""
    r = {"outputs": ["a"], "pinned": {}, "mean_z": [0.3], "std_z": [-0.8], "rms_error": [1e-6],
         "mc": {"mean": [2.0], "std": [1.0], "mean_se": [0.01], "std_se": [0.007]},
         "ett": {"mean": [2.003], "std": [0.9944]}, "trust": {"estimated_truncation_rms": [1e-6]}}
    r.update(over)
    return r


def test_disagreements_name_each_figure_beyond_its_limit():
    from ettcli.montecarlo.validate import TRUST_LIMIT, Z_LIMIT, disagreements

    assert disagreements(_result()) == []
    # the mean: Z_LIMIT standard errors is the line
    assert disagreements(_result(mean_z=[0.99 * Z_LIMIT])) == []
    [line] = disagreements(_result(mean_z=[-1.01 * Z_LIMIT]))
    assert line.startswith("output a: the map disagrees") and "mean 2.003" in line and "5.05 standard errors" in line
    # the std, the same way
    assert "its std 0.9944 is 6 standard errors" in disagreements(_result(std_z=[6.0]))[0]
    # the measured RMS error against the trust estimate, above the floor only
    tr = {"estimated_truncation_rms": [1e-4]}
    assert disagreements(_result(rms_error=[0.99 * TRUST_LIMIT * 1e-4], trust=tr)) == []
    assert "51 times its trust estimate" in disagreements(_result(rms_error=[51e-4], trust=tr))[0]
    assert disagreements(_result(rms_error=[5e-7], trust={"estimated_truncation_rms": [1e-12]})) == []  # < floor
    # an output the same for every sample (event t - 1.5: the Monte Carlo's std 3.6e-17 is
    # rounding): its rounding-level error is no disagreement, a real error still is
    const = dict(mean_z=[float("nan")], std_z=[float("nan")], trust={"estimated_truncation_rms": [0.0]},
                 mc={"mean": [1.5], "std": [3.6e-17], "mean_se": [3.6e-19], "std_se": [2.5e-19]})
    assert disagreements(_result(rms_error=[3.6e-17], **const)) == []
    assert "inf times its trust estimate" in disagreements(_result(rms_error=[1e-9], **const))[0]
    # NaN z (an output constant on the event) and pinned outputs are not compared
    assert disagreements(_result(mean_z=[float("nan")], std_z=[float("nan")])) == []
    assert disagreements(_result(mean_z=[9.0], pinned={"a": 2.0})) == []
    # probabilities: Fisher's exact test at the level of |z| > 5 (tests/test_validate_calibration.py)
    p = {"expr": "a < 2", "mc": {"p": 0.50}, "ett": {"p": 0.52}, "samples": 10_000, "ett_samples": 200_000}
    assert disagreements(_result(probabilities=[p])) == []  # p = 9e-5 (3.9 pooled standard errors)
    p["ett"]["p"] = 0.53  # 5.9 pooled standard errors
    assert disagreements(_result(probabilities=[p])) == [
        "P[a < 2]: the map's 0.53 (106000 of 200000 samples) and the Monte Carlo's 0.5 (5000 of 10000) differ "
        "beyond sampling: Fisher's exact test p = 4.9e-09, below 5.7e-07 (|z| > 5)"]
    q = {"expr": "a < 9", "mc": {"p": 1.0}, "ett": {"p": 1.0}, "samples": 100, "ett_samples": 1000}
    assert disagreements(_result(probabilities=[q])) == []  # both certain: no standard error, no difference


def test_validate_flags_a_wrong_map(files, tmp_path):
    """A map with one coefficient off: validate says so, on stdout with the figures and once on stderr
    (it exits 0: the Monte Carlo's figures are the result)."""
    import h5py
    import shutil

    bad = tmp_path / "bad.h5"
    shutil.copy(files["kepler_sphere"], bad)
    with h5py.File(bad, "r+") as f:
        c = f["coefficients"][...]
        i = int(np.argmax(np.abs(c[:, 1:]).max(axis=1)))  # the output with the largest linear term
        c[i, 1] *= 1.2  # its first linear coefficient 20% off
        f["coefficients"][...] = c
    r = run("validate", CASES / "kepler_sphere" / "case.yaml", bad, "-n", 2000, "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert any(line.startswith("output ") for line in res["disagreements"]), res["disagreements"]
    assert "not confirmed over this uncertainty" in r.stderr
    r = run("validate", CASES / "kepler_sphere" / "case.yaml", bad, "-n", 2000)
    assert "DISAGREES: output" in r.stdout


def test_validate_refuses_a_map_expanded_with_other_weights(files, tmp_path):
    """A map expanded with --weights u=other.h5 was 'validated' against the case's own network
    (z = -16, exit 0; a review). The recorded SHA-256 of each network's weights must match the
    weights the case (with its --weights) builds."""
    import shutil

    import h5py

    from cli_harness import assert_one_line_error

    case = CASES / "siren_lander" / "case.yaml"
    other = tmp_path / "u_scaled.h5"
    shutil.copy(CASES / "siren_lander" / "weights" / "u.h5", other)
    with h5py.File(other, "r+") as f:
        name = sorted(k for k in f.keys() if isinstance(f[k], h5py.Dataset))[0]
        f[name][...] = f[name][...] * 1.01
    m = tmp_path / "m.h5"
    assert run("expand", case, "--weights", f"u={other}", "-o", m, "-q").exit_code == 0
    r = run("validate", case, m, "-n", 100)
    assert_one_line_error(r, 2, str(m), "other weights of network 'u'", "--weights u=FILE")
    assert "Monte Carlo:" not in r.stderr  # refused before it
    r = run("validate", case, m, "-n", 200, "--weights", f"u={other}", "--json", "-q")  # the same network: runs
    assert r.exit_code == 0, r.output
    prov = json.loads(r.stdout)["provenance"]
    assert prov["case_matches_map"] and len(prov["ett_file_sha256"]) == 64 and prov["ettcli_version"]


def test_samples_that_blow_up_are_counted_as_diverged_not_as_late(write_case, tmp_path):
    """y' = y^2 from y0 ~ N(0.5, 0.3^2) to the event x = t = 1: y = y0 / (1 - y0 t) blows up at
    t = 1/y0 < 1 for every y0 > 1 (P = 0.048). Those samples miss the event because the solution
    ends, and raising t_max cannot help: validate counts them as diverged, says so, and the
    missed ones are exactly the closed form's (y0 >= 1). A point given with `at` that diverges
    is said to have missed the event, not printed as the number nan."""
    import h5py

    from cli_harness import run as run_cli

    case = write_case({"name": "blow", "state": ["x", "y"], "dynamics": {"x": "1.0", "y": "y**2"},
                       "initial_state": {"x": 0.0, "y": 0.5},
                       "event": {"expression": "x - 1", "direction": "increasing", "t_max": 5.0},
                       "expansion": {"variables": ["y"], "order": 4}, "outputs": ["y", "t"],
                       "uncertainty": {"y": {"distribution": "normal", "std": 0.3}}})
    ett = tmp_path / "blow.h5"
    assert run_cli("expand", case, "-o", ett, "-q").exit_code == 0
    r = run_cli("validate", case, ett, "-n", 1000, "--save-samples", tmp_path / "s.h5", "--at", "y=0.7", "-q")
    assert r.exit_code == 3, r.output  # more misses than settings.validate.max_miss_fraction
    with h5py.File(tmp_path / "s.h5") as f:
        y0 = 0.5 + f["deviations"][:, 0]
        reached = f["reached"][()]
    assert np.array_equal(~reached, y0 >= 1.0) and 20 < np.count_nonzero(~reached) < 80
    n = int(np.count_nonzero(~reached))
    assert f"{n} missed it ({n} diverged)" in r.stdout
    assert f"{n} of 1000 Monte Carlo samples" in r.stderr and "diverged before the event" in r.stderr
    assert "raise event.t_max" not in r.stderr
    assert "at y+0.7: y: ETT" in r.stdout and "the full system missed the event there" in r.stdout
    assert "full system nan" not in r.stdout
