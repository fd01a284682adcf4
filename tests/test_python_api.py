"""The public Python API: docs/python-api.md executed, every public name documented and its
example run, and a problem from Python giving the same ETT file as the same case from YAML."""

from __future__ import annotations

import doctest
import inspect
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

import ettcli
from ettcli import build_system, expand, load_case, make_problem, read_ett, write_ett

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(page: Path) -> list[str]:
    """The ```python blocks of a Markdown page, in order."""
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), re.S | re.M)


def test_python_api_page_runs(monkeypatch):
    """Every python block of docs/python-api.md, in order, in one namespace (its asserts are the
    checks: the map against a direct heyoka integration, the moments against a Monte Carlo)."""
    blocks = python_blocks(ROOT / "docs" / "python-api.md")
    assert len(blocks) >= 5  # imports, problem, expand, direct check, moments (the page's structure)
    assert any("make_problem" in b for b in blocks) and any("heyoka" in b for b in blocks)
    assert not any("load_case" in b or ".yaml" in b for b in blocks)  # no YAML on the page's path
    monkeypatch.chdir(ROOT)
    ns: dict = {"__name__": "python_api_page"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/python-api.md block {i}", "exec"), ns)
    assert ns["ett"].kind == "event" and ns["ett"].order == 4


PUBLIC = [n for n in ettcli.__all__ if n != "__version__"]


@pytest.mark.parametrize("name", PUBLIC)
def test_public_name_is_documented(name):
    """Every public name: a docstring with its arguments (or attributes), returns (functions)
    and an example."""
    obj = getattr(ettcli, name)
    doc = inspect.getdoc(obj) or ""
    assert "Example" in doc and ">>>" in doc, name
    if inspect.isfunction(obj):
        assert "Args:" in doc and "Returns:" in doc, name
    elif inspect.isclass(obj) and not issubclass(obj, ettcli.EttError):
        assert "Args:" in doc or "Attributes:" in doc, name


@pytest.mark.parametrize("name", PUBLIC)
def test_public_examples_run(name, monkeypatch):
    """The examples in the public docstrings are executed (doctest), so they cannot rot."""
    monkeypatch.chdir(ROOT)
    obj = getattr(ettcli, name)
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    tests = finder.find(obj, name, globs={})
    assert tests and any(t.examples for t in tests), name
    for t in tests:
        runner.run(t)
    assert runner.failures == 0, f"{name}: {runner.failures} failing example(s)"


KEPLER = dict(
    state=["x", "y", "vx", "vy"], parameters={"mu": 1.0, "R": 1.0}, definitions={"r": "sqrt(x**2 + y**2)"},
    dynamics={"x": "vx", "y": "vy", "vx": "-mu*x/r**3", "vy": "-mu*y/r**3"},
    initial_state={"x": 0.1, "y": 2.3, "vx": 0.4, "vy": 0.1},
    event={"expression": "x**2 + y**2 - R**2", "direction": "decreasing", "t_max": 10.0},
    variables=["x", "y", "vx", "vy"], order=3, outputs=["x", "y", "vx", "vy", "t"],
    uncertainty={"x": {"distribution": "normal", "std": 0.01}, "y": {"distribution": "normal", "std": 0.01},
                 "vx": {"distribution": "uniform", "half_width": 0.01},
                 "vy": {"distribution": "uniform", "half_width": 0.01}},
    name="kepler_sphere")

#: attributes that differ between any two runs, or between a file and a Python call by design:
#: the creation time, the hash of the case text (there is no text in Python), and the engine's
#: timings and cache provenance (whether an integrator was built or found in the cache)
RUN_SPECIFIC = {"created", "case_sha256", "timings", "integrator_source", "formulate_seconds", "compile_seconds",
                "recover_seconds", "time_coefficients_seconds"}


def _file_contents(path: Path) -> dict:
    """Every dataset and attribute of an HDF5 file, as ``{name: value}`` (case text excluded)."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            for k, v in obj.attrs.items():
                if k not in RUN_SPECIFIC:
                    out[f"{name}@{k}"] = v
            if isinstance(obj, h5py.Dataset) and name != "case/yaml":
                out[name] = obj[()]
        for k, v in f.attrs.items():
            if k not in RUN_SPECIFIC:
                out[f"/@{k}"] = v
        f.visititems(visit)
    return out


@pytest.mark.parametrize("method", ["directional", "multivariate"])
def test_python_problem_and_yaml_give_identical_ett_files(tmp_path, method):
    """The kepler_sphere case from its YAML and the same problem from make_problem: the same ETT
    file, coefficients bit for bit (the same expressions reach the same engine) and every
    attribute equal except those in RUN_SPECIFIC."""
    case = load_case(ROOT / "cases" / "kepler_sphere" / "case.yaml")
    case.model.expansion.order = 3  # order 3 keeps the test fast; the structure is the order-4 case's
    from_yaml = expand(build_system(case), method=method)
    from_python = expand(make_problem(**KEPLER, method=method))
    a, b = tmp_path / "yaml.h5", tmp_path / "python.h5"
    write_ett(from_yaml, a, extra={"case/yaml": case.text})
    write_ett(from_python, b)
    fa, fb = _file_contents(a), _file_contents(b)
    assert sorted(fa) == sorted(fb)
    for key in fa:
        va, vb = fa[key], fb[key]
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and np.array_equal(va, vb), key
        else:
            assert va == vb, (key, va, vb)
    assert np.array_equal(read_ett(a).coefficients, read_ett(b).coefficients)
    with h5py.File(a, "r") as f:
        assert "case/yaml" in f  # the YAML file keeps its case text; that is the one difference


def test_heyoka_expressions_equal_case_text():
    """Dynamics and event given as heyoka expressions (parameters as named variables, time as
    hy.time) give the same map as the case-syntax texts, bit for bit (the same expressions after
    substitution); the event's text is then heyoka's rendering."""
    import heyoka as hy

    x, v, k = hy.make_vars("x", "v", "k")
    common = dict(state=["x", "v"], parameters={"k": 2.5}, initial_state={"x": 0.3, "v": 1.1},
                  variables=["x", "v", "k"], order=3)
    a = expand(make_problem(dynamics={"x": "v", "v": "-k*x"},
                            event={"expression": "v", "direction": "decreasing", "t_max": 10.0}, **common))
    b = expand(make_problem(dynamics={"x": v, "v": -k * x},
                            event={"expression": v, "direction": "decreasing", "t_max": 10.0}, **common))
    assert np.array_equal(a.coefficients, b.coefficients)


def test_python_problem_matches_closed_form():
    """The harmonic oscillator x'' = -k x to its first maximum (v = 0, decreasing), built in
    Python: the event time t = atan2(v0, sqrt(k) x0) / sqrt(k) and amplitude sqrt(x0^2 + v0^2/k)
    as functions of (x0, v0) at a displaced point, to 1e-12 (order 6 at |d| = 1e-3: truncation
    ~|d|^7 = 1e-21; the rest is the integrator's rounding, ~1e-15)."""
    k, x0, v0 = 2.5, 0.3, 1.1
    pb = make_problem(state=["x", "v"], parameters={"k": k}, dynamics={"x": "v", "v": "-k*x"},
                      initial_state={"x": x0, "v": v0}, variables=["x", "v"], order=6,
                      event={"expression": "v", "direction": "decreasing", "t_max": 10.0})
    ett = expand(pb)
    d = np.array([1e-3, -1e-3])
    xa, va = x0 + d[0], v0 + d[1]
    w = np.sqrt(k)
    t = np.arctan2(va, w * xa) / w
    amp = np.hypot(xa, va / w)
    out = ett.evaluate(d[None])[0]
    assert ett.outputs == ["x", "v", "t"]
    assert abs(out[0] - amp) < 1e-12 and abs(out[1]) < 1e-12 and abs(out[2] - t) < 1e-12


def test_fixed_time_problem_and_simulate():
    """A fixed-time map (STTs) from Python against simulate (the full system): the same outputs
    to 1e-12 at a small deviation (order 4, |d| = 1e-3: truncation ~1e-15 times O(1) coefficients)."""
    pb = make_problem(state=["x", "v"], dynamics={"x": "v", "v": "-sin(x)"}, initial_state={"x": 0.5, "v": 0.0},
                      event={"time": 2.0}, variables=["x", "v"], order=4)
    ett = expand(pb)
    assert ett.kind == "time" and ett.outputs == ["x", "v"]
    d = np.array([[1e-3, -1e-3]])
    out, hit = ettcli.simulate(pb, d)
    assert hit.all() and np.max(np.abs(out[0] - ett.evaluate(d)[0])) < 1e-12


def test_load_problem_is_the_case_problem():
    """load_problem gives the problem build_system attaches: same variables, order, event text,
    integrator options from the case's settings and the provenance of the case file."""
    pb = ettcli.load_problem(ROOT / "cases" / "kepler_sphere" / "case.yaml")
    case = load_case(ROOT / "cases" / "kepler_sphere" / "case.yaml")
    assert pb.variables == list(case.model.expansion.variables) and pb.order == case.model.expansion.order
    assert pb.event.text == case.model.event.expression
    assert pb.system.options.tolerance == case.settings.integrator.tolerance
    assert pb.provenance == {"case_name": case.name, "case_sha256": case.sha256}


def test_an_order_0_map_is_refused_with_what_to_do():
    """An order-0 map has no ETTs: `truncated(0)` and a hand-built order-0 EttMap used to give an
    empty Jacobian and a numpy broadcast error in the moments; both now say what is wrong, as
    does a coefficient array of the wrong shape."""
    pb = make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0}, event={"time": 1.0},
                      variables=["x"], order=2)
    m = expand(pb)
    assert m.truncated(1).jacobian().shape == (1, 1)
    with pytest.raises(ettcli.InputError, match="order 0.*order 1 or more"):
        m.truncated(0)
    with pytest.raises(ValueError, match="integer >= 1, got 0"):
        ettcli.EttMap("time", 0, ["x"], ["x"], np.zeros(1), np.zeros(1), np.zeros((1, 1)))
    with pytest.raises(ValueError, match=r"shape \(1, 2\).*needs \(1, 3\)"):
        ettcli.EttMap("time", 2, ["x"], ["x"], np.zeros(1), np.zeros(1), np.zeros((1, 2)))
