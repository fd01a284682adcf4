"""`ett expand` through the CLI: outputs, pipes, overwrite protection, and bad input."""

import io

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CASES, harmonic
from ettcli.io.ettfile import read_ett
from ettcli.cli.app import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_one_line_error(r, code, *fragments):
    assert r.exit_code == code, (r.exit_code, r.output)
    lines = [l for l in r.stderr.splitlines() if l.startswith("ett: error") or "Traceback" in l]
    assert len(lines) == 1 and lines[0].startswith("ett: error: "), r.stderr
    assert "Traceback" not in r.output
    for f in fragments:
        assert f in lines[0], (f, lines[0])


def test_help_lists_the_four_commands():
    r = run("--help")
    assert r.exit_code == 0
    for cmd in ("train", "expand", "propagate", "validate"):
        assert cmd in r.stdout


def test_expand_writes_a_file_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "k.h5"
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", out)
    assert r.exit_code == 0, r.output
    m = read_ett(out)
    assert m.outputs == ["x", "y", "vx", "vy", "t"] and m.order == 4
    before = out.read_bytes()
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", out)
    assert_one_line_error(r, 2, "exists", "--force")
    assert out.read_bytes() == before
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", out, "--force", "--order", "2")
    assert r.exit_code == 0 and read_ett(out).order == 2


def test_expand_to_stdout_is_a_valid_ett_file():
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", "-", "-q")
    assert r.exit_code == 0, r.stderr
    with h5py.File(io.BytesIO(r.stdout_bytes), "r") as f:
        assert f.attrs["format"] == "ett"
        assert np.isfinite(f["coefficients"][()]).all()


def test_rescaled_formulation_from_the_cli_agrees(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", a, "-q").exit_code == 0
    assert run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", b, "-q", "--formulation", "rescaled").exit_code == 0
    fa, fb = read_ett(a), read_ett(b)
    ca, cb = fa.coefficients, fb.coefficients
    # Order by order, relative to that order's largest coefficient. The default directional-jet
    # engine recovers order-k coefficients from jets along lattice directions, which amplifies
    # rounding with k: measured 2e-16, 6e-16, 3e-15, 6e-14, 1.0e-12 for orders 0..4 on an AVX-512
    # machine (below 1e-12 on the AVX2 machine this test was written on). 5e-12 leaves 5x room at
    # the top order; a wrong formula in either formulation shows at >= 1e-8.
    deg = fa.exponents.sum(axis=1)
    for k in range(fa.order + 1):
        m = deg == k
        assert np.abs(ca[:, m] - cb[:, m]).max() <= 5e-12 * np.abs(ca[:, m]).max(), k


@pytest.mark.parametrize("over,code,fragments", [
    ({"event": {"expression": "x - 2", "t_max": 5.0}}, 3, ["event.expression", "does not cross zero", "event.t_max"]),
    # x' = 1 along y = 1 - 4 eps: crosses the unit circle at an angle of ~4e-8 rad
    ({"state": ["x", "y"], "parameters": {}, "dynamics": {"x": "1", "y": "0"},
      "initial_state": {"x": -2.0, "y": 1 - 4 * 2.220446049250313e-16},
      "event": {"expression": "x**2 + y**2 - 1", "direction": "decreasing", "t_max": 5.0},
      "expansion": {"variables": ["x", "y"], "order": 3}}, 3, ["grazes the event manifold"]),
    ({"state": ["x", "v"], "parameters": {}, "dynamics": {"x": "-1", "v": "1/x"},
      "initial_state": {"x": 1.0, "v": 0.0}, "event": {"expression": "v - 100", "t_max": 5.0},
      "expansion": {"variables": ["x"], "order": 2}}, 3, ["non-finite"]),
    ({"networks": {"u": {"inputs": ["x"], "hidden": [4], "outputs": 1, "weights": "nope.h5"}},
      "dynamics": {"x": "v", "v": "-k*x + u[0]"}}, 2, ["networks.u.weights", "not found"]),
    ({"dynamics": {"x": "v", "v": "-k*x + u[1]"}}, 2, ["dynamics.v", "unknown name 'u'"]),
    ({"dynamics": {"x": "v", "v": "-q*x"}}, 2, ["dynamics.v", "unknown name 'q' in '-q*x'", "known names: k, pi, t, v, x"]),
    ({"definitions": {"a": "b", "b": "a"}, "dynamics": {"x": "v", "v": "-a*x"}}, 2, ["circular definitions"]),
    ({"event": {"expression": "k", "t_max": 5.0}}, 2, ["event.expression", "depends on no state"]),
])
def test_bad_input_is_one_line_and_writes_nothing(write_case, tmp_path, over, code, fragments):
    out = tmp_path / "out.h5"
    r = run("expand", write_case(harmonic(**over)), "-o", out)
    assert_one_line_error(r, code, *fragments)
    assert not out.exists()
    assert not list(tmp_path.glob(".out.h5.*"))  # no temporary left behind


def test_missing_case_and_bad_flags(tmp_path):
    assert_one_line_error(run("expand", tmp_path / "none.yaml", "-o", tmp_path / "o.h5"), 2, "file not found")
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", tmp_path / "o.h5", "--formulation", "dace")
    assert_one_line_error(r, 2, "--formulation", "'dace'")
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", tmp_path / "o.h5", "--order", "0")
    assert r.exit_code == 2 and "--order" in r.output


@pytest.mark.parametrize("formulation", ["taylor", "rescaled"])
def test_order_one_writes_its_file_and_is_the_jacobian(tmp_path, formulation):
    """Order 1 is a linear map (the state transition at the event): it writes its file (it once
    failed as an internal error on the double-root check's absent attribute), and its
    coefficients are the order-4 map's linear terms (the same Taylor coefficients, truncated:
    equal to rounding, 1e-12 of the largest)."""
    case = CASES / "kepler_sphere" / "case.yaml"
    r = run("expand", case, "-o", tmp_path / "k1.h5", "--order", "1", "--formulation", formulation)
    assert r.exit_code == 0, r.output
    m1 = read_ett(tmp_path / "k1.h5")
    assert m1.order == 1 and "root_separation" not in m1.attrs
    assert run("expand", case, "-o", tmp_path / "k4.h5", "--formulation", formulation).exit_code == 0
    m4 = read_ett(tmp_path / "k4.h5")
    rows = [i for i, e in enumerate(m4.exponents) if e.sum() <= 1]
    c4 = np.asarray(m4.coefficients)[:, rows]
    np.testing.assert_allclose(np.asarray(m1.coefficients), c4, rtol=0, atol=1e-12 * np.abs(c4).max())
