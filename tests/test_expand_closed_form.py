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
from ettcli.engine.rescaled import expand_rescaled
from ettcli.algebra.polynomial import basis

# Tolerances, relative to the largest coefficient of the same output and degree:
# * multivariate: every coefficient is integrated with tolerance eps and rounding accumulates
#   through ~10^2 operations (steps, compositions): 1e-12 is tight but safe;
# * directional: the degree-j recovery has condition number up to ~1e2 (j = 4), and the
#   event inversion cancels terms ~50x larger than the result: 2e-11 at degree 4.
RTOL = {"multivariate": 1e-12, "directional": 2e-11}
METHODS = ["directional", "multivariate"]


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


def assert_coeffs_close(got, ref, rtol, order=4, nvars=None):
    assert got.shape == ref.shape
    b = basis(nvars if nvars is not None else _nvars(ref.shape[1], order), order)
    worst = 0.0
    for sl in b.degree_slices:
        # a block that vanishes identically (v at a maximum of x) is all rounding noise:
        # scale it by the map's largest coefficient instead of its own
        scale = np.maximum(np.abs(ref[:, sl]).max(axis=1, keepdims=True), 1e-3 * np.abs(ref).max())
        worst = max(worst, (np.abs(got[:, sl] - ref[:, sl]) / scale).max())
    assert worst <= rtol, f"max error {worst:.3e} relative to the largest coefficient of its output and degree"


def _nvars(n_terms, order):
    n = 1
    while basis(n, order).n_terms < n_terms:
        n += 1
    assert basis(n, order).n_terms == n_terms
    return n


@pytest.mark.parametrize("method", METHODS)
def test_harmonic_event_map_matches_closed_form(write_case, method):
    case = load_case(write_case(harmonic()))
    m = expand(build_system(case), method=method)
    x, v, k = hy.make_vars("x", "v", "k")
    xf = hy.sqrt(x * x + v * v / k)
    tstar = hy.atan2(v / hy.sqrt(k), x) / hy.sqrt(k)
    ref = taylor_of([xf, hy.expression(0.0), tstar], [x, v, k], [0.3, 1.1, 2.5], 4)
    assert m.outputs == ["x", "v", "t"]
    assert_coeffs_close(m.coefficients[[0, 2]], ref[[0, 2]], RTOL[method])
    # v at the event is zero identically in d: every coefficient vanishes to rounding
    assert np.abs(m.coefficients[1]).max() < 1e-12


@pytest.mark.parametrize("method", METHODS)
def test_harmonic_fixed_time_stts_match_closed_form(write_case, method):
    case = load_case(write_case(harmonic(event={"time": 1.7}, t0=0.2)))
    m = expand(build_system(case), method=method)
    assert m.kind == "time"
    x, v, k = hy.make_vars("x", "v", "k")
    w, tt = hy.sqrt(k), 1.5
    xs = x * hy.cos(w * tt) + v / w * hy.sin(w * tt)
    vs = -x * w * hy.sin(w * tt) + v * hy.cos(w * tt)
    ref = taylor_of([xs, vs], [x, v, k], [0.3, 1.1, 2.5], 4)
    assert_coeffs_close(m.coefficients, ref, RTOL[method])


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


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("make", [harmonic, forced])
def test_formulations_agree(write_case, make, method):
    system = build_system(load_case(write_case(make())))
    a = expand(system, method=method)
    b = expand_rescaled(system)
    assert a.attrs["formulation"] != b.attrs["formulation"]
    assert_coeffs_close(a.coefficients, b.coefficients, RTOL[method])


@pytest.mark.parametrize("method", METHODS)
def test_kepler_formulations_agree(method):
    from conftest import CASES

    system = build_system(load_case(CASES / "kepler_sphere" / "case.yaml"))
    a, b = expand(system, method=method), expand_rescaled(system)
    assert_coeffs_close(a.coefficients, b.coefficients, RTOL[method])
    # heyoka.py's map-inversion tutorial: nominal impact at t = 5.494381002478122
    assert abs(a.nominal_outputs[-1] - 5.494381002478122) < 1e-12


def growth(order: int = 4, **settings) -> dict:
    """A time-dependent right-hand side with an event, in closed form: x' = a t x, y' = b t from
    t0 = 0.7 to x = h give T = sqrt(t0^2 + 2 ln(h / x0) / a) and y(T) = y0 + b ln(h / x0) / a."""
    case = {
        "name": "growth", "state": ["x", "y"], "parameters": {"a": 0.8, "b": -0.6, "h": 2.0},
        "dynamics": {"x": "a*t*x", "y": "b*t"}, "initial_state": {"x": 0.5, "y": 0.3}, "t0": 0.7,
        "event": {"expression": "x - h", "direction": "increasing", "t_max": 10.0},
        "expansion": {"variables": ["x", "y", "a", "b"], "order": order}, "outputs": ["y", "t"],
    }
    if settings:
        case["settings"] = settings
    return case


def growth_reference(order: int) -> np.ndarray:
    x, y, a, b = hy.make_vars("x", "y", "a", "b")
    lg = hy.log(2.0 / x)
    return taylor_of([y + b * lg / a, hy.sqrt(0.49 + 2.0 * lg / a)], [x, y, a, b], [0.5, 0.3, 0.8, -0.6], order)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("order", [2, 4, 7])
def test_time_dependent_event_map_matches_closed_form(write_case, method, order):
    """The time Taylor coefficients at the event of a right-hand side that depends on t must be
    taken at the event time: the default engine once took them at the integration's start (its
    time coefficients there came from a zero-length Taylor step that started from the columns'
    old time), and its t and y were off by O(1) relative from order 2 on (order 1 was right:
    nothing of degree 2 in (d, dt) enters). Orders 2, 4 and 7 both ways."""
    m = expand(build_system(load_case(write_case(growth(order)))), method=method)
    assert_coeffs_close(m.coefficients, growth_reference(order), RTOL[method], order=order)


def test_time_dependent_event_map_taylor_jets(write_case):
    """The same with the directional jets integrated by heyoka's Taylor method."""
    m = expand(build_system(load_case(write_case(growth(4, engine={"jet_integrator": "taylor"})))))
    assert_coeffs_close(m.coefficients, growth_reference(4), RTOL["directional"])


@pytest.mark.parametrize("method", METHODS)
def test_event_only_parameter_expansion(write_case, method):
    """A parameter used only by the event (the landing altitude) can be expanded too:
    for free fall x = x0 + v0 t - g t^2/2 to altitude h the impact time is closed form."""
    c = {
        "name": "drop", "state": ["x", "v"], "parameters": {"g": 9.81, "h": 1.0},
        "dynamics": {"x": "v", "v": "-g"}, "initial_state": {"x": 10.0, "v": 2.0},
        "event": {"expression": "x - h", "direction": "decreasing", "t_max": 10.0},
        "expansion": {"variables": ["x", "v", "h", "g"], "order": 4}, "outputs": ["v", "t"],
    }
    m = expand(build_system(load_case(write_case(c))), method=method)
    x, v, h, g = hy.make_vars("x", "v", "h", "g")
    tstar = (v + hy.sqrt(v * v + 2 * g * (x - h))) / g
    ref = taylor_of([v - g * tstar, tstar], [x, v, h, g], [10.0, 2.0, 1.0, 9.81], 4)
    assert_coeffs_close(m.coefficients, ref, RTOL[method])


def test_directional_and_multivariate_agree_on_the_neural_case():
    from conftest import CASES

    system = build_system(load_case(CASES / "siren_lander" / "case.yaml"))
    a = expand(system, method="directional")
    b = expand(system, method="multivariate")
    assert a.attrs["jets"] == "directional" and b.attrs["jets"] == "multivariate"
    assert_coeffs_close(a.coefficients, b.coefficients, RTOL["directional"])


@pytest.mark.parametrize("order", [1, 3])
def test_a_nearly_tangent_crossing_of_a_one_state_event_is_refused_at_every_order(order):
    """x = sin(theta) crosses x = a at speed 5e-8 (its amplitude exceeds a by 1.25e-15), started
    1e-3 before the crossing. The all-state cosine (5e-8, below GRAZING_COSINE) refuses it; a
    cosine over the event's own state alone is 1 there, and the double-root test, whose time
    scale is the step's (1e-3 here), let it through at order 3 with a map wrong by 1.6 s at a
    deviation of 1e-9 (a review of a change that restricted the cosine to the event's states:
    reverted; this test keeps the refusal)."""
    import math

    from ettcli import GrazingEvent, make_problem

    th1 = math.pi / 2 - 5e-8
    th0 = th1 - 1e-3
    pb = make_problem(state=["x", "v"], dynamics={"x": "v", "v": "-x"},
                      initial_state={"x": math.sin(th0), "v": math.cos(th0)},
                      event={"expression": f"x - {math.sin(th1)!r}", "direction": "any", "t_max": 3.0},
                      variables=["x", "v"], order=order)
    with pytest.raises(GrazingEvent, match="grazes"):
        expand(pb)


def _oscillator_crossing(speed: float, order: int, fast_state: bool = False):
    """x = sin(theta) (x' = v, v' = -x) crossing x = sin(pi/2 - speed) at speed ~``speed``,
    started 1e-3 before: a crossing whose speed against the oscillator's own (1) is ``speed``.
    ``fast_state`` adds w' = 1e4 (a rotor speed in rpm, say), which makes the all-state cosine
    ``speed``-independent tiny without changing the crossing."""
    import math

    from ettcli import make_problem

    th1 = math.pi / 2 - speed
    th0 = th1 - 1e-3
    state, dynamics, x0 = ["x", "v"], {"x": "v", "v": "-x"}, {"x": math.sin(th0), "v": math.cos(th0)}
    if fast_state:
        state, dynamics, x0 = state + ["w"], {**dynamics, "w": "1e4"}, {**x0, "w": 0.0}
    return make_problem(state=state, dynamics=dynamics, initial_state=x0,
                        event={"expression": f"x - {math.sin(th1)!r}", "direction": "any", "t_max": 3.0},
                        variables=["x", "v"], order=order)


@pytest.mark.parametrize("order", [1, 3])
def test_a_nearly_tangent_crossing_is_warned_at_every_order(order, caplog):
    """Crossing speed 5e-4 of the oscillator's (cosine 5e-4): warned at every order."""
    with caplog.at_level("WARNING", logger="ett"):
        m = expand(_oscillator_crossing(5e-4, order))
    assert m.attrs["grazing_cosine"] == pytest.approx(5e-4, rel=1e-6)
    assert any("nearly tangent" in msg for msg in caplog.messages), caplog.messages


def test_the_near_tangency_warning_names_its_units_and_points_to_the_trust_estimate(caplog):
    """The same oscillator crossing at speed 0.05 (cosine 0.05: no warning) with a state
    changing at 1e4 per unit time beside it: the all-state cosine drops to 5e-6 and warns, as
    the engine cannot tell units from tangency (it knows no deviation scales); the warning says
    the cosine is in the states' units and points to the trust estimate, and the map is the
    clean crossing's (w changes nothing). A measure that tried to tell them apart from the
    trajectory alone (the event's other root in time) missed real tangencies in review: a
    grazing straight-line crossing is linear in time."""
    with caplog.at_level("WARNING", logger="ett"):
        ref = expand(_oscillator_crossing(5e-2, 3))
    assert not any("nearly tangent" in msg for msg in caplog.messages), caplog.messages
    with caplog.at_level("WARNING", logger="ett"):
        m = expand(_oscillator_crossing(5e-2, 3, fast_state=True))
    assert m.attrs["grazing_cosine"] < 1e-5
    warned = [msg for msg in caplog.messages if "nearly tangent" in msg]
    assert len(warned) == 1 and "states' units" in warned[0] and "trust" in warned[0], caplog.messages
    rows = [list(m.outputs).index(o) for o in ref.outputs]
    scale = np.abs(ref.coefficients).max(axis=1, keepdims=True)  # w changes nothing but rounding
    assert np.all(np.abs(m.coefficients[rows] - ref.coefficients) <= 1e-12 * scale)
