"""The Bebop quadcopter model of cases/drone_racing: hover, pure pitch, pure yaw, and the
heyoka equations of the case file against an independent numpy implementation.

Reference: ``tests/drone_reference.py`` (written from the published equations, with its own
rotation matrices, ``np.cross`` and a linear solve for the Euler rates).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import drone_reference as ref

CASE = Path(__file__).resolve().parents[1] / "cases" / "drone_racing" / "case.yaml"


@pytest.fixture(scope="module")
def model():
    """The case's heyoka system and a compiled function of its right-hand side."""
    import heyoka as hy

    from ettcli.io.case import load_case
    from ettcli.io.case_system import build_system

    system = build_system(load_case(CASE))
    cf = hy.cfunc(system.rhs, vars=system.state_vars)
    return system, cf


def pars_with(system, u=None, **over):
    """The case's runtime parameters with commands ``u`` and other values replaced."""
    p = system.par_values.copy()
    if u is not None:
        for i, ui in enumerate(u):
            p[system.par_names.index(f"u{i + 1}")] = ui
    for k, v in over.items():
        p[system.par_names.index(k)] = v
    return p


def test_state_order_and_coefficients(model):
    """The case's states and coefficients are the issue's (a typo in the YAML fails here)."""
    system, _ = model
    assert system.state_names == ref.STATE
    for k, v in ref.COEF.items():
        assert system.par_values[system.par_names.index(k)] == v, k


def test_rhs_matches_numpy_at_random_states(model):
    """200 random states and commands: the case's heyoka right-hand side equals the numpy
    reference. Tolerance: 1e-12 of each component's scale. Both are double-precision
    evaluations of the same equations in different operation orders (a few dozen operations,
    terms up to k_w W^2 ~ 6 m/s^2 and W/tau ~ 2e5 rpm/s), and the reference's linear solves
    for the Euler rates have condition numbers below 1/cos(1.2) ~ 3, so the rounding
    differences are ~1e-14 relative; a wrong sign or coefficient is O(1) relative."""
    system, cf = model
    rng = np.random.default_rng(14)
    n = 200
    X = np.empty((n, 16))
    X[:, 0:3] = rng.uniform(-5, 5, (n, 3))
    X[:, 3:6] = rng.uniform(-6, 6, (n, 3))
    X[:, 6] = rng.uniform(-1.2, 1.2, n)
    X[:, 7] = rng.uniform(-1.2, 1.2, n)
    X[:, 8] = rng.uniform(-np.pi, np.pi, n)
    X[:, 9:12] = rng.uniform(-8, 8, (n, 3))
    X[:, 12:16] = rng.uniform(3000, 12000, (n, 4))
    U = rng.uniform(-1, 1, (n, 4))
    got = np.array([cf(X[i], pars=pars_with(system, U[i])) for i in range(n)])
    want = np.array([ref.rhs(X[i], U[i]) for i in range(n)])
    scale = np.max(np.abs(want), axis=0) + 1e-300
    err = np.max(np.abs(got - want), axis=0) / scale
    assert np.all(err < 1e-12), dict(zip(ref.STATE, err))
    # and the comparison is not vacuous: every component varies across the samples
    assert np.all(np.std(want, axis=0) > 1e-3 * scale)


def test_hover_equilibrium_by_hand(model):
    """Hover, derived by hand: level and at rest, the body velocity is 0, so T = -4 k_w W^2 and
    v_z' = g + T = 0 needs W = sqrt(g / (4 k_w)) = 7497.41 rpm; the rotors hold it when the
    command maps to it, u = 2 (W - 3000) / 9000 - 1 = -5.7515e-4. Moments vanish (equal
    rotors, zero rates and speeds). Every derivative must be 0 to rounding (1e-13 of g)."""
    system, cf = model
    w_h = np.sqrt(9.81 / (4 * 4.36301076e-8))
    assert w_h == pytest.approx(7497.41181, abs=1e-5)
    u_h = 2 * (w_h - 3000.0) / 9000.0 - 1
    assert u_h == pytest.approx(-5.751532e-4, abs=1e-9)
    x = np.zeros(16)
    x[12:] = w_h
    f = cf(x, pars=pars_with(system, [u_h] * 4))
    assert np.max(np.abs(f[:12])) < 1e-13 * 9.81
    assert np.max(np.abs(f[12:])) < 1e-13 * w_h / 0.06
    # the case file's rounded hover values (9 digits) hold hover to their rounding:
    # |dT/dW| dW = 8 k_w W 5e-6 rpm ~ 1.3e-8 m/s^2, and (wc - w)/tau <= (4500 * 5e-10 + 5e-6) / 0.06 rpm/s
    f = cf(system.x0 * np.r_[np.zeros(12), np.ones(4)], pars=system.par_values)
    assert abs(f[5]) < 2e-8
    assert np.max(np.abs(f[12:])) < 1.2e-4
    # a command 1% off hover does not hold it (the test can fail): rotors spin up at 45/0.06 rpm/s
    f = cf(x, pars=pars_with(system, [u_h + 0.01] * 4))
    assert f[12:] == pytest.approx(np.full(4, 0.01 * 4500 / 0.06), rel=1e-9)


def _integrate(system, x0, pars, t_end):
    import heyoka as hy

    ta = hy.taylor_adaptive(system.ode, x0, pars=pars, tol=1e-15)
    ta.propagate_until(t_end)
    return ta.state.copy()


def _equal_thrust_pair(delta):
    """Rotor speeds a > W_h > b with a^2 + b^2 = 2 W_h^2: the total thrust stays at hover."""
    w_h = ref.hover_speed()
    a = w_h + delta
    b = np.sqrt(2 * w_h**2 - a**2)
    return a, b


def test_pure_pitch_manoeuvre(model):
    """Front rotors (1, 2) faster than rear ones (3, 4), the same total thrust, commands that
    hold those speeds. By hand: M_y = k_q (2a^2 - 2b^2) > 0, M_x = M_z = 0, so q' = M_y / I_y > 0:
    nose up (NED, y right). After 0.2 s theta > 0 and the thrust, tilted backwards, drives
    v_x < 0; roll, yaw and the lateral motion stay exactly zero (by symmetry)."""
    system, cf = model
    a, b = _equal_thrust_pair(200.0)
    w = np.array([a, a, b, b])
    u = ref.command_for_speed(w)
    x0 = np.zeros(16)
    x0[12:] = w
    pars = pars_with(system, u)
    f = cf(x0, pars=pars)
    qdot = 1.21601884e-9 * (2 * a**2 - 2 * b**2) / 1.242e-3
    assert qdot > 0
    assert f[10] == pytest.approx(qdot, rel=1e-12)
    assert f[9] == 0 and f[11] == 0
    xe = _integrate(system, x0, pars, 0.2)
    assert xe[7] > 0.05  # theta: nose up
    assert xe[3] < 0  # v_x: backwards
    assert xe[2] > 0  # z (down): the tilted thrust no longer holds the altitude
    # lateral/roll/yaw states: exactly zero up to rounding
    assert np.max(np.abs(xe[[1, 4, 6, 8, 9, 11]])) < 1e-12
    assert np.allclose(xe[12:], w, rtol=1e-12)  # commands hold the rotor speeds


def test_pure_yaw_manoeuvre(model):
    """A yaw step from hover: commands raise rotors 2, 4 and lower 1, 3 with the same total
    thrust. At t = 0 the rotors are still at hover speed, so only the rotor-acceleration term acts:
    r'(0) = k_r2 (-w1' + w2' - w3' + w4') / I_z > 0 (by hand). Later the speed term
    k_r1 (-w1 + w2 - w3 + w4) > 0 adds. psi increases (nose right, clockwise seen from above in
    NED). With w1 = w3 and w2 = w4 at every time, M_x = M_y = 0 exactly: roll, pitch and the
    horizontal position stay zero to rounding. While the rotors move, sum(W^2) is convex in the
    transition fraction s and equal to 4 W_h^2 at s = 0 and 1, so it is below hover thrust: the
    drone sinks a little (z > 0, down) -- a hand-checked sign of the thrust model too."""
    system, cf = model
    a, b = _equal_thrust_pair(300.0)
    w_h = ref.hover_speed()
    target = np.array([b, a, b, a])
    u = ref.command_for_speed(target)
    x0 = np.zeros(16)
    x0[12:] = w_h
    pars = pars_with(system, u)
    f = cf(x0, pars=pars)
    wdot = (target - w_h) / 0.06
    rdot = 4.10923364e-7 * (-wdot[0] + wdot[1] - wdot[2] + wdot[3]) / 2.054e-3
    assert rdot > 0
    assert f[11] == pytest.approx(rdot, rel=1e-12)
    assert abs(f[9]) < 1e-12 * abs(rdot) and abs(f[10]) < 1e-12 * abs(rdot)
    xe = _integrate(system, x0, pars, 0.5)
    assert xe[11] > 0 and xe[8] > 0.01  # r > 0, psi > 0
    # steady state: r' = 0 where k_r1 (2a - 2b) = k_rr r
    r_ss = 2.57035545e-6 * (2 * a - 2 * b) / 8.12932607e-4
    assert 0 < xe[11] < r_ss
    assert np.max(np.abs(xe[[0, 1, 3, 4, 6, 7, 9, 10]])) < 1e-12  # x, y, vx, vy, phi, theta, p, q
    assert 0 < xe[2] < 1e-3 and xe[5] > 0  # sinks slightly during the rotor transient


def test_closed_loop_case_has_the_same_model():
    """gate.yaml (closed by the G&CNET) repeats case.yaml's model: the same parameters (less
    the commands u1..u4), dynamics and definitions, except that the commanded rotor speeds take
    the network's outputs N[0..3] where case.yaml has u1..u4. A model edit in one file only
    fails here."""
    import yaml

    a = yaml.safe_load(CASE.read_text())
    b = yaml.safe_load((CASE.parent / "gate.yaml").read_text())
    assert b["state"] == a["state"]
    assert b["dynamics"] == a["dynamics"]
    assert b["parameters"] == {k: v for k, v in a["parameters"].items() if k not in ("u1", "u2", "u3", "u4")}
    want = dict(a["definitions"])
    for i in range(1, 5):
        want[f"wc{i}"] = want[f"wc{i}"].replace(f"u{i}", f"N[{i - 1}]")
    assert b["definitions"] == want
    net = b["networks"]["N"]
    assert net["inputs"] == a["state"] and net["hidden"] == [32, 32, 32] and net["outputs"] == 4
    n_params = sum(o * (i + 1) for i, o in zip([16, 32, 32, 32], [32, 32, 32, 4]))
    assert n_params == 2788  # the paper's G&CNET size
