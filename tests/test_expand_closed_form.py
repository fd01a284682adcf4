"""ETTs and STTs against closed forms, coefficient by coefficient.

The reference Taylor coefficients come from heyoka's symbolic differentiation of the closed
form (``diff_tensors`` of an explicit formula): an independent path from the variational
equations, the Taylor coefficients in time and the map inversion that ett uses.
"""

import heyoka as hy
import numpy as np
import pytest

from conftest import harmonic
from ettcli import build_system, expand, load_case
from ettcli._expansion_rescaled import expand_rescaled
from ettcli._polynomial import basis

# The maps are computed with tolerance eps; rounding accumulates through ~10^2 operations
# per coefficient (integration steps, composition), so 1e-12 relative to the largest
# coefficient of the same output is a tight but safe bound.
RTOL = 1e-12


def taylor_of(exprs, args, point, order):
    """Taylor coefficients of explicit expressions at ``point`` over basis(len(args), order)."""
    dt = hy.diff_tensors(exprs, diff_args=args, diff_order=order)
    b = basis(len(args), order)
    out = np.zeros((len(exprs), b.n_terms))
    for d in range(order + 1):
        for mi, e in dt.get_derivatives(d):
            val = hy.cfunc([e], args)(np.array(point, dtype=float))[0]
            t = b.index(mi[1:])
            out[mi[0], t] = val / b.factorials[t]
    return out


def assert_coeffs_close(got, ref):
    assert got.shape == ref.shape
    # an output that vanishes identically (v at a maximum of x) is all rounding noise: scale
    # it by the map's largest coefficient instead of its own
    scale = np.maximum(np.abs(ref).max(axis=1, keepdims=True), 1e-3 * np.abs(ref).max())
    err = np.abs(got - ref) / scale
    assert err.max() <= RTOL, f"max error {err.max():.3e} relative to each output's largest coefficient"


def test_harmonic_event_map_matches_closed_form(write_case):
    case = load_case(write_case(harmonic()))
    m = expand(build_system(case))
    x, v, k = hy.make_vars("x", "v", "k")
    xf = hy.sqrt(x * x + v * v / k)
    tstar = hy.atan2(v / hy.sqrt(k), x) / hy.sqrt(k)
    ref = taylor_of([xf, hy.expression(0.0), tstar], [x, v, k], [0.3, 1.1, 2.5], 4)
    assert m.outputs == ["x", "v", "t"]
    assert_coeffs_close(m.coefficients[[0, 2]], ref[[0, 2]])
    # v at the event is zero identically in d: every coefficient vanishes to rounding
    assert np.abs(m.coefficients[1]).max() < 1e-13


def test_harmonic_fixed_time_stts_match_closed_form(write_case):
    case = load_case(write_case(harmonic(event={"time": 1.7}, t0=0.2)))
    m = expand(build_system(case))
    assert m.kind == "time"
    x, v, k = hy.make_vars("x", "v", "k")
    w, tt = hy.sqrt(k), 1.5
    xs = x * hy.cos(w * tt) + v / w * hy.sin(w * tt)
    vs = -x * w * hy.sin(w * tt) + v * hy.cos(w * tt)
    ref = taylor_of([xs, vs], [x, v, k], [0.3, 1.1, 2.5], 4)
    assert_coeffs_close(m.coefficients, ref)


def forced(**over):
    """Non-autonomous dynamics, a time-dependent event and t0 != 0: no closed form, but
    both formulations must agree."""
    case = harmonic(
        t0=0.4,
        parameters={"k": 2.5, "a": 0.3},
        dynamics={"x": "v", "v": "-k*x + a*cos(1.3*t)"},
        event={"expression": "x - 0.2*sin(t)", "direction": "any", "t_max": 5.0},
        expansion={"variables": ["x", "v", "a"], "order": 4},
    )
    case.update(over)
    return case


@pytest.mark.parametrize("make", [harmonic, forced])
def test_formulations_agree(write_case, make):
    system = build_system(load_case(write_case(make())))
    a = expand(system)
    b = expand_rescaled(system)
    assert a.attrs["formulation"] != b.attrs["formulation"]
    assert_coeffs_close(a.coefficients, b.coefficients)


def test_kepler_formulations_agree():
    from conftest import CASES

    system = build_system(load_case(CASES / "kepler_sphere" / "case.yaml"))
    a, b = expand(system), expand_rescaled(system)
    assert_coeffs_close(a.coefficients, b.coefficients)
    # heyoka.py's map-inversion tutorial: nominal impact at t = 5.494381002478122
    assert abs(a.nominal_outputs[-1] - 5.494381002478122) < 1e-12


def test_event_only_parameter_expansion(write_case):
    """A parameter used only by the event (the landing altitude) can be expanded too:
    for free fall x = x0 + v0 t - g t^2/2 to altitude h the impact time is closed form."""
    c = {
        "name": "drop", "state": ["x", "v"], "parameters": {"g": 9.81, "h": 1.0},
        "dynamics": {"x": "v", "v": "-g"}, "initial_state": {"x": 10.0, "v": 2.0},
        "event": {"expression": "x - h", "direction": "decreasing", "t_max": 10.0},
        "expansion": {"variables": ["x", "v", "h", "g"], "order": 4}, "outputs": ["v", "t"],
    }
    m = expand(build_system(load_case(write_case(c))))
    x, v, h, g = hy.make_vars("x", "v", "h", "g")
    tstar = (v + hy.sqrt(v * v + 2 * g * (x - h))) / g
    ref = taylor_of([v - g * tstar, tstar], [x, v, h, g], [10.0, 2.0, 1.0, 9.81], 4)
    assert_coeffs_close(m.coefficients, ref)
