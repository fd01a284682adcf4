"""Switched trajectories, boundary conditions and composed event maps (the control layer)."""


import heyoka as hy
import numpy as np
import pytest

from conftest import CASES
from ettcli import build_system, expand, load_case
from ettcli.algebra.polynomial import basis
from ettcli.engine.segments import Resolver


@pytest.fixture(scope="module")
def lv():
    case = load_case(CASES / "lv_classical" / "case.yaml")
    system = build_system(case)
    return case, system, expand(system)


def test_reproduces_the_heyoka_tutorial(lv):
    _, _, m = lv
    lx0, ly0, tf = m.attrs["unknowns_nominal"]
    # the tutorial: t_f = 29.107, first switches at t = 3.546 and 9.121, lx0 = -0.4791
    assert abs(tf - 29.107) < 1e-3
    assert abs(m.attrs["switch_times"][0] - 3.546) < 1e-3 and abs(m.attrs["switch_times"][1] - 9.121) < 1e-3
    assert abs(lx0 - (-0.4791)) < 1e-4
    assert m.attrs["shooting_residual"] < 1e-12
    assert abs(m.nominal_outputs[m.outputs.index("t")] - m.attrs["switch_times"][0]) < 1e-12


def test_hamiltonian_gives_the_hand_written_costate_equations(lv):
    """Hamilton's equations of H = lx fx + ly fy - 1 against the tutorial's hand-written ones."""
    _, system, _ = lv
    x, y, lx, ly = system.state_vars
    p = [hy.par[system.par_names.index(f"p{i}")] for i in range(6)]
    u = hy.par[system.par_names.index("u")]
    hand = [p[0] * x - p[1] * x * y - p[4] * x * u,
            p[2] * x * y - p[3] * y - p[5] * y * u,
            (-p[0] + p[1] * y + u * p[4]) * lx - p[2] * ly * y,
            p[1] * x * lx + (-p[2] * x + p[3] + u * p[5]) * ly]
    cf_a = hy.cfunc(system.rhs, vars=system.state_vars)
    cf_b = hy.cfunc(hand, vars=system.state_vars)
    rng = np.random.default_rng(0)
    pars = system.par_values.copy()
    for _ in range(5):
        pars[system.par_names.index("u")] = rng.uniform()
        pt = rng.normal(size=4)
        np.testing.assert_allclose(cf_a(pt, pars=pars), cf_b(pt, pars=pars), rtol=1e-14, atol=1e-15)


def switched_reference(system, x0, pars, t_max, n_switches):
    """The tutorial's way: one integrator, a non-terminal switching event whose callback flips u,
    stopped at the n-th switch. Independent of ett's segment composition."""
    iu = system.par_names.index("u")
    sw = system.controls["u"].switching
    count = [0]

    def cb(ta, d_sgn):
        ta.pars[iu] = 0.0 if ta.pars[iu] == 1.0 else 1.0
        count[0] += 1
        return count[0] < n_switches

    ta = hy.taylor_adaptive(system.ode, x0, pars=pars, t_events=[hy.t_event(sw, callback=cb)])
    cf = hy.cfunc([sw], system.state_vars)
    S0 = cf(x0, pars=pars[: cf.nparams])[0]
    ta.pars[iu] = 1.0 if S0 > 0 else 0.0
    ta.propagate_until(t_max)
    assert count[0] == n_switches
    return np.r_[ta.state, ta.time]


def test_composed_map_across_three_switches_converges_like_order_5(lv, tmp_path):
    import yaml

    case, system, m = lv
    data = yaml.safe_load((CASES / "lv_classical" / "case.yaml").read_text())
    lx0, ly0, _ = m.attrs["unknowns_nominal"]
    data.pop("boundary_conditions")
    data.pop("uncertainty")
    data["initial_state"].update(lx=lx0, ly=ly0)
    data["event"] = {"switch": "u", "occurrence": 3, "t_max": 20.0}
    data["expansion"]["variables"] = ["x", "y", "lx", "ly"]
    p = tmp_path / "free.yaml"
    p.write_text(yaml.safe_dump(data))
    s2 = build_system(load_case(p))
    m3 = expand(s2)
    assert m3.attrs["segments"] == 3  # two switches inside, the third ends the map
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(4, 4))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([0.02, 0.01, 0.005, 0.0025])
    errs = []
    for sc in scales:
        e = 0.0
        for dv in dirs * sc:
            ref = switched_reference(s2, s2.x0 + dv, s2.par_values, 20.0, 3)
            e = max(e, np.abs(m3.evaluate(dv[None])[0] - ref).max())
        errs.append(e)
    slope = np.polyfit(np.log(scales), np.log(errs), 1)[0]
    assert 4.6 < slope < 5.6, (slope, errs)


def test_costate_sensitivities_match_finite_differences_of_resolved_tpbvps(lv):
    _, system, m = lv
    res = Resolver(system)
    Y = np.asarray(m.attrs["boundary_solution"]["coefficients"])
    h = 1e-4
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (res.solve(e) - res.solve(-e)) / (2 * h)
        # central differences err by ~h^2 |d^3 y| ~ 1e-8 of the derivative's size
        np.testing.assert_allclose(Y[:, 1 + j], fd, rtol=1e-6, atol=1e-9)


def test_ett_of_the_optimal_switch_converges_against_resolved_tpbvps(lv):
    _, system, m = lv
    res = Resolver(system)
    b = basis(2, 4)
    Y = np.asarray(m.attrs["boundary_solution"]["coefficients"])
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(4, 2))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([0.4, 0.2, 0.1, 0.05])
    e_map, e_sol = [], []
    for sc in scales:
        a = b_ = 0.0
        for dv in dirs * sc:
            y = res.solve(dv)
            a = max(a, np.abs(m.evaluate(dv[None])[0] - res.outputs(dv, y)).max())
            b_ = max(b_, np.abs(b.evaluate(Y, dv[None])[0] - y).max())
        e_map.append(a)
        e_sol.append(b_)
    for errs in (e_map, e_sol):
        slope = np.polyfit(np.log(scales), np.log(errs), 1)[0]
        assert 4.6 < slope < 5.8, (slope, errs)


def test_bad_guess_fails_cleanly(tmp_path):
    import yaml

    from ettcli.errors import EttError

    data = yaml.safe_load((CASES / "lv_classical" / "case.yaml").read_text())
    data["initial_state"].update(lx=50.0, ly=50.0)
    data["boundary_conditions"]["max_iterations"] = 3
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(EttError) as ei:
        expand(build_system(load_case(p)))
    assert "boundary" in str(ei.value) or "switch" in str(ei.value)
