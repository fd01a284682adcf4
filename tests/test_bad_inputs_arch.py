"""Bad inputs of the architecture work: every validation error of a case at once, the closest
key suggested at every level, discriminated event/uncertainty errors, and make_problem's and the
Python API's arguments. Table-driven: (input, exit code, words, no output file left)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from cli_harness import assert_bad_input, run
from conftest import harmonic

import ettcli


def _case(tmp_path, **changes) -> str:
    data = harmonic()
    for key, value in changes.items():
        parts = key.split(".")
        d = data
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        if value is None:
            d.pop(parts[-1], None)
        else:
            d[parts[-1]] = value
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(p)


# (changes to the harmonic case, exit code, words of the first line, number of lines after it)
CASES = [
    ({"dynamcs": {"x": "v"}}, 2, ["dynamcs", "unknown key", "did you mean 'dynamics'?"], 0),  # top level
    ({"expansion.ordr": 2}, 2, ["expansion.ordr", "did you mean 'order'?"], 0),  # nested
    ({"settings": {"integrator": {"tolerence": 1e-12}}}, 2,
     ["settings.integrator.tolerence", "did you mean 'tolerance'?"], 0),  # settings
    ({"event": {"time": 1.0, "tmax": 2}}, 2, ["event.tmax", "allowed keys here: time"], 0),  # union member
    ({"event": 5}, 2, ["event", "expected a mapping {expression, direction, t_max} or {time}", "got 5"], 0),
    ({"uncertainty": {"x": {"distribution": "gauss", "std": 1}}}, 2,
     ["uncertainty.x.distribution", "unknown distribution 'gauss'", "normal, uniform"], 0),
    ({"uncertainty": {"x": {"std": 1}}}, 2, ["uncertainty.x", "'distribution' key"], 0),
    ({"uncertainty": {"x": {"distribution": "normal", "stdd": 1}}}, 2,
     ["uncertainty.x.std", "missing required key"], 1),  # and uncertainty.x.stdd: did you mean 'std'
    ({"expansion.ordr": 2, "dynamcs": {}, "settings": {"seeed": 1}, "event": {"time": 1.0, "x": 1},
      "uncertainty": {"v": {"distribution": "nrmal"}}}, 2, ["unknown key", "allowed keys here"], 4),  # 5 errors
    ({"a1": 1, "a2": 1, "a3": 1, "a4": 1, "a5": 1, "a6": 1, "a7": 1}, 2, ["unknown key"], 5),  # 5 listed + "and 2 more"
    # names used as keys: the closest state or variable (the cross-checks after the schema)
    ({"dynamics": {"x": "v", "vv": "-k*x"}}, 2, ["dynamics", "no right-hand side for state 'v'",
                                                 "is 'vv' a misspelling of it?"], 0),
    ({"initial_state": {"x": 0.3, "vv": 1.1}}, 2, ["initial_state", "is 'vv' a misspelling of it?"], 0),
    ({"expansion.variables": ["x", "kk"]}, 2, ["expansion.variables[1]", "did you mean 'k'?"], 0),
]


@pytest.mark.parametrize("changes, code, words, more", CASES, ids=[str(i) for i in range(len(CASES))])
def test_case_errors_all_at_once(tmp_path, changes, code, words, more):
    """One ``ett: error`` line (the first error, in the format tests grep for), then one line per
    further error (up to five in all, then a count), exit 2, no output file."""
    out = tmp_path / "out.h5"
    assert_bad_input(["expand", _case(tmp_path, **changes), "-o", out], code, words, [out])
    r = run("expand", _case(tmp_path, **changes), "-o", out)
    rest = [l for l in r.stderr.splitlines() if l.startswith("  also: ") or l.startswith("  and ")]
    assert len(rest) == more, r.stderr


def test_five_errors_then_a_count(tmp_path):
    """Seven unknown keys: five reported, then 'and 2 more'."""
    r = run("expand", _case(tmp_path, **{f"a{i}": 1 for i in range(7)}), "-o", tmp_path / "o.h5")
    assert r.exit_code == 2 and sum(l.startswith("  also: ") for l in r.stderr.splitlines()) == 4
    assert "  and 2 more (fix these first)" in r.stderr.splitlines()


BASE = dict(state=["x", "v"], parameters={"k": 2.5}, dynamics={"x": "v", "v": "-k*x"},
            initial_state={"x": 0.3, "v": 1.1}, event={"expression": "v", "direction": "decreasing", "t_max": 10.0},
            variables=["x", "v"], order=2)

# (argument changes, exit code, words)
PROBLEMS = [
    ({"state": "x"}, 2, ["make_problem: state", "list of names"]),
    ({"state": ["x", "x"]}, 2, ["state[1]", "given twice"]),
    ({"state": ["x", "t"]}, 2, ["state[1]", "'t' is reserved"]),
    ({"dynamics": {"x": "v"}}, 2, ["dynamics.v", "missing"]),
    ({"dynamics": {"x": "v", "v": "-k*x", "w": "1"}}, 2, ["dynamics.w", "not one of x, v"]),
    ({"dynamics": {"x": "v", "vv": "-k*x"}}, 2, ["dynamics.vv", "did you mean 'v'?"]),
    ({"dynamics": {"x": "v", "v": "-kk*x"}}, 2, ["dynamics.v", "kk"]),
    ({"dynamics": {"x": "v", "v": [1]}}, 2, ["dynamics.v", "expression as text"]),
    ({"initial_state": {"x": 0.3, "v": float("nan")}}, 2, ["initial_state.v", "finite number"]),
    ({"initial_state": {"x": 0.3, "v": True}}, 2, ["initial_state.v", "finite number"]),
    ({"parameters": {"x": 1.0}}, 2, ["parameters.x", "also a state"]),
    ({"parameters": [1.0]}, 2, ["make_problem: parameters", "mapping"]),
    ({"event": {"expression": "v", "t_mx": 3}}, 2, ["event.t_mx", "did you mean 't_max'?"]),
    ({"event": {"expression": "v"}}, 2, ["event.t_max", "missing"]),
    ({"event": {"expression": "v", "t_max": 3, "direction": "down"}}, 2, ["event.direction", "increasing"]),
    ({"event": {"expression": "k", "t_max": 3}}, 2, ["event.expression", "depends on no state"]),
    ({"event": {"time": 1.0, "t_max": 3}}, 2, ["event.t_max", "'time' alone"]),
    ({"event": {"time": 0.0}}, 2, ["event.time", "equal to t0"]),
    ({"event": "v"}, 2, ["make_problem: event", "'time'"]),
    ({"variables": ["x", "kk"]}, 2, ["variables[1]", "did you mean 'k'?"]),
    ({"order": 0}, 2, ["make_problem: order", "1 to 12"]),
    ({"order": 2.0}, 2, ["make_problem: order", "integer"]),
    ({"outputs": ["x", "x"]}, 2, ["outputs[1]", "at most once"]),
    ({"outputs": ["t"], "event": {"time": 1.0}}, 2, ["outputs[0]", "'t'"]),
    ({"options": {"tolerance": 1e-12}}, 2, ["make_problem: options", "IntegratorOptions"]),
    ({"method": "jets"}, 2, ["make_problem: method", "directional, multivariate"]),
    ({"uncertainty": {"x": {"distribution": "gauss"}}}, 2, ["uncertainty.x.distribution", "unknown distribution"]),
    ({"uncertainty": {"k": {"distribution": "normal", "std": 0.1}}}, 2, ["uncertainty.k", "not an expansion variable"]),
    ({"definitions": {"r": "r + 1"}, "dynamics": {"x": "v", "v": "-r"}}, 2, ["definitions", "circular"]),
    ({"event": {"expression": "v", "direction": "decreasing", "t_max": 0.1}}, 3, ["event.expression", "does not cross"]),
    # found by a review of the Python API: each gave numbers (pi read as the constant; a NFKC
    # twin bound to another name; par[3] read as 0; an event searched backwards in time)
    ({"parameters": {"pi": 1.0}, "dynamics": {"x": "v", "v": "-pi*x"}}, 2, ["parameters", "'pi' is reserved"]),
    ({"definitions": {"pi": "2.0"}}, 2, ["definitions", "'pi' is reserved"]),
    ({"parameters": {"\uff4b": 2.5}, "dynamics": {"x": "v", "v": "-\uff4b*x"}}, 2, ["parameters", "NFKC", "'k'"]),
    ({"state": ["x", "lambda"], "dynamics": {"x": "v", "lambda": "0"}}, 2, ["state[1]", "keyword"]),
    ({"t0": 20.0}, 2, ["make_problem: event.t_max", "later than t0 = 20.0"]),
    ({"initial_state": {"x": 10**400, "v": 1.1}}, 2, ["initial_state.x", "finite number"]),  # was OverflowError
]


@pytest.mark.parametrize("changes, code, words", PROBLEMS, ids=[str(i) for i in range(len(PROBLEMS))])
def test_make_problem_bad_arguments(changes, code, words):
    """Each bad argument: an EttError with the exit code the CLI would give, naming the argument
    (``make_problem: ...``), the value or the choices, and the fix; nothing else is raised."""
    with pytest.raises(ettcli.EttError) as info:
        ettcli.expand(ettcli.make_problem(**{**BASE, **changes}))
    exc = info.value
    assert exc.exit_code == code, (exc.exit_code, str(exc))
    text = str(exc)
    assert "\n" not in text
    for w in words:
        assert w in text, (w, text)


def _ett():
    return ettcli.expand(ettcli.make_problem(**{**BASE, "event": {"time": 1.0}}))


UNC = {"x": {"distribution": "normal", "std": 0.01}}

# (call, exit code, words)
API = [
    (lambda m: ettcli.moments(m, UNC, max_moment=1), 2, ["max_moment", "2 to 8"]),
    (lambda m: ettcli.moments(m), 2, ["uncertainty", "carries no uncertainty"]),
    (lambda m: ettcli.moments(m, {"y": {"distribution": "normal", "std": 1}}), 2, ["uncertainty.y", "not an expansion"]),
    (lambda m: ettcli.probabilities(m, ["x <"], UNC, samples=10), 2, ["conditions[0]"]),
    (lambda m: ettcli.probabilities(m, ["x < 1", "x"], UNC, samples=10), 2, ["conditions[1]", "not a condition"]),
    (lambda m: ettcli.probabilities(m, ["x < 1"], UNC, samples=0), 2, ["samples", "positive"]),
    (lambda m: ettcli.probabilities(m, ["x < 1"], UNC, samples=10, seed=-1), 2, ["seed", "non-negative"]),
    (lambda m: ettcli.probabilities(m, [], UNC), 2, ["conditions", "list of expression texts"]),
    (lambda m: ettcli.quantiles(m, ["x"], UNC, levels=[1.0], samples=10), 2, ["levels", "strictly between"]),
    (lambda m: ettcli.quantiles(m, ["x < 1"], UNC, samples=10), 2, ["expressions[0]", "a comparison"]),
    (lambda m: ettcli.quantiles(m, ["x", "log(x - 5)"], UNC, samples=10), 3, ["expressions[1]", "NaN or inf"]),
    (lambda m: ettcli.probabilities(m, ["x > 0", "log(x - 5) > 0"], UNC, samples=10), 3,
     ["conditions[1]", "NaN or inf"]),  # were the CLI's `quantiles` and `prob`
    (lambda m: ettcli.simulate(ettcli.make_problem(**BASE), np.zeros((2, 3))), 2, ["deviations", "(N, 2)"]),
    (lambda m: ettcli.simulate(ettcli.make_problem(**BASE), [[np.inf, 0]]), 2, ["deviations", "finite"]),
    # found by a review of the Python API: each was a bare Python error, or silently accepted
    (lambda m: m.evaluate([[np.nan, 0.0]]), 2, ["deviations", "row 0", "not finite"]),  # was NaN outputs
    (lambda m: m.evaluate(np.zeros((3, 3))), 2, ["deviations", "shape (3, 3)", "(N, 2)"]),  # was ValueError
    (lambda m: m.evaluate([[0.1], [0.1, 0.2]]), 2, ["deviations", "rows of different lengths"]),
    (lambda m: m.evaluate([["a", "b"]]), 2, ["deviations", "(N, 2)"]),
    (lambda m: m.evaluate([[True, False]]), 2, ["deviations", "bool"]),
    (lambda m: m.truncated(5), 2, ["order", "from 2 to 5"]),
    (lambda m: m.truncated("1"), 2, ["order", "'1'"]),
    (lambda m: m.output_index("zz"), 2, ["'zz'", "x, v"]),
    (lambda m: ettcli.moments("file.h5", UNC), 2, ["ett", "'file.h5'", "read_ett"]),  # was AttributeError
    (lambda m: ettcli.probabilities(ettcli.make_problem(**BASE), ["x < 1"], UNC), 2, ["ett", "Problem", "expand"]),
    (lambda m: ettcli.quantiles(m, ["x"], UNC, levels=[10**400], samples=10), 2, ["levels", "..."]),  # not 401 digits
    (lambda m: ettcli.expand(ettcli.make_problem(**BASE), method="Multivariate"), 2,
     ["method", "'Multivariate'", "directional, multivariate"]),  # was computed directionally, recorded as given
    (lambda m: ettcli.expand("cases/kepler_sphere/case.yaml"), 2, ["target", "load_problem"]),
    (lambda m: ettcli.expand(ettcli.make_problem(**BASE).system, problem="x"), 2, ["problem", "'x'"]),
    (lambda m: ettcli.expand(ettcli.make_problem(**BASE), progress=1), 2, ["progress", "stage"]),
    (lambda m: ettcli.expand(ettcli.make_problem(**BASE), cache="/tmp/x"), 2, ["cache", "IntegratorCache"]),
    (lambda m: ettcli.simulate(m, [[0.0, 0.0]]), 2, ["problem", "simulate takes a Problem"]),  # said 'expand'
    (lambda m: ettcli.simulate(ettcli.make_problem(**BASE), [0.0, 0.0]), 2, ["deviations", "(N, 2)"]),
    (lambda m: ettcli.simulate(ettcli.make_problem(**BASE), [[0.0, 0.0]], threads=0), 2, ["threads", "positive"]),
    (lambda m: ettcli.IntegratorOptions(tolerance=10**400), 2, ["tolerance", "(0, 1)"]),  # was OverflowError
    (lambda m: ettcli.IntegratorCache(enabled="no"), 2, ["enabled", "'no'", "True or False"]),  # was truthy
    (lambda m: ettcli.write_ett(m, "/nonexistent-dir-ett/x.h5", force="no"), 2, ["force", "True or False"]),
    (lambda m: ettcli.write_ett(m, "x.h5", extra={"coefficients": "x"}), 2, ["extra['coefficients']", "the format"]),
    (lambda m: ettcli.write_ett(ettcli.make_problem(**BASE), "x.h5"), 2, ["m", "Problem", "expand"]),
    # files read_ett refuses are not written (a second review): the bytes are read back first
    (lambda m: ettcli.write_ett(_with(m, outputs=["x", "\uff56"]), "x.h5"), 2, ["m", "read_ett refuses", "NFKC"]),
    (lambda m: ettcli.write_ett(_with(m, nominal_inputs=np.array([np.nan, 0.0])), "x.h5"), 2,
     ["m", "read_ett refuses", "non-finite"]),
    (lambda m: ettcli.write_ett(m, "x.h5", extra={"case/": "x"}), 2, ["extra", "distinct relative names"]),
    (lambda m: ettcli.write_ett(m, "x.h5", extra={"a": "x", "a/b": "y"}), 2, ["extra", "distinct relative names"]),
    (lambda m: ettcli.read_ett(b"x.h5"), 2, ["path", "pathlib.Path"]),  # bytes paths failed in pathlib
    (lambda m: ettcli.read_ett(3), 2, ["path", "3"]),
    (lambda m: ettcli.load_problem({}), 2, ["path", "dict"]),
    (lambda m: ettcli.train("cases/lv_classical/case.yaml", epochs=-1), 2, ["epochs", "-1", "positive integer"]),
    (lambda m: ettcli.train("cases/lv_classical/case.yaml", epochs=True), 2, ["epochs", "True"]),
]


def _with(m, **changes):
    import dataclasses

    return dataclasses.replace(m, **changes)


@pytest.mark.parametrize("call, code, words", API, ids=[str(i) for i in range(len(API))])
def test_python_api_bad_arguments(call, code, words, tmp_path, monkeypatch):
    """The statistics and simulate functions name the argument, never a flag, and never return
    a NaN as a number; nothing is written."""
    monkeypatch.chdir(tmp_path)  # the relative paths above (x.h5) land here, and must not
    m = _ett()
    with pytest.raises(ettcli.EttError) as info:
        call(m)
    text = str(info.value)
    assert info.value.exit_code == code, text
    assert "--" not in text  # neutral names: the CLI adds the flags
    assert not list(tmp_path.iterdir())
    for w in words:
        assert w in text, (w, text)


def test_a_heyoka_runtime_parameter_beyond_the_given_ones_is_refused():
    """heyoka reads par[i] past the parameter array as 0: dx/dt = -par[3] x was integrated as
    dx/dt = 0 (a review), and the map came out x(1) = x0."""
    import heyoka as hy

    x = hy.make_vars("x")
    common = dict(state=["x"], parameters={"k": 1.0}, initial_state={"x": 1.0}, event={"time": 1.0},
                  variables=["x", "k"], order=1)
    with pytest.raises(ettcli.InputError, match=r"dynamics\.x.*'p3'.*k = heyoka\.par\[0\]"):
        ettcli.make_problem(dynamics={"x": -hy.par[3] * x}, **common)
    m = ettcli.expand(ettcli.make_problem(dynamics={"x": -hy.par[0] * x}, **common))
    np.testing.assert_allclose(m.coefficients[0], [np.exp(-1), np.exp(-1), -np.exp(-1)], rtol=1e-13)


def test_sampled_statistics_of_a_piecewise_map_take_only_the_uncertainty_it_was_split_for():
    """moments and the CLI refused another uncertainty; probabilities and quantiles sampled it,
    far outside the boxes (theta up to 3 where they end at 1: polynomial extrapolation)."""
    from pathlib import Path

    pm = ettcli.read_ett(Path(__file__).parent / "data" / "piecewise_v2_uncentred.h5", piecewise=True)
    other = {"theta": {"distribution": "uniform", "low": 0.001, "high": 3.0},
             "omega": {"distribution": "normal", "std": 0.1}}
    for call in (lambda: ettcli.quantiles(pm, ["omega"], other, samples=1000),
                 lambda: ettcli.probabilities(pm, ["omega < 0"], other, samples=1000),
                 lambda: ettcli.moments(pm, other)):
        with pytest.raises(ettcli.InputError, match="uncertainty"):
            call()
    assert len(ettcli.quantiles(pm, ["omega"], samples=1000)[0]["values"]) == 3  # its own: sampled


def test_reserved_names_in_a_map_are_refused_and_a_one_variable_map_takes_a_scalar(tmp_path):
    """An output named 'pi' was read as the constant by expressions of the outputs: quantiles of
    'pi' were 3.14159 for an output distributed N(0, 1) (a review); EttMap and read_ett refuse
    it. A one-variable map evaluates a scalar deviation as one point (as before the checks)."""
    import h5py

    with pytest.raises(ValueError, match="'pi' is reserved"):
        ettcli.EttMap("time", 1, ["x"], ["pi"], np.zeros(1), np.zeros(1), np.array([[0.0, 1.0]]))
    m = ettcli.EttMap("time", 1, ["x"], ["y"], np.zeros(1), np.zeros(1), np.array([[0.0, 2.0]]))
    assert m.evaluate(0.25).tolist() == [[0.5]] and m.evaluate(np.float64(0.25)).tolist() == [[0.5]]
    from fractions import Fraction

    assert m.evaluate([[Fraction(1, 4)]]).tolist() == [[0.5]]
    p = tmp_path / "m.h5"
    ettcli.write_ett(m, p)
    with h5py.File(p, "r+") as f:  # a file from another writer, with an output named 'pi'
        del f["outputs"]
        f.create_dataset("outputs", data=np.array([b"pi"]))
    with pytest.raises(ettcli.FileFormatError, match="'pi'.*constant or function"):
        ettcli.read_ett(p)
