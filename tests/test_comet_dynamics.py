"""The comet case's dynamics (cases/comet_67p/descent.yaml): the ``gravity:`` block's mascon
expressions against numpy, the Jacobi integral in the rotating frame, and the thrust and
mass terms."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ettcli.io.case import load_case
from ettcli.model.polyhedron import mascon_field
from ettcli.io.case_system import build_system

CASE = Path(__file__).resolve().parents[1] / "cases" / "comet_67p" / "descent.yaml"


@pytest.fixture(scope="module")
def system():
    return build_system(load_case(CASE))


@pytest.fixture(scope="module")
def integrator(system):
    import heyoka as hy

    return hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values, compact_mode=True)


NAMES = ["gx", "gy", "gz", "U", "jacobi"]


@pytest.fixture(scope="module")
def evaluate(system):
    """One compiled function (compiled once: 2,973 mascons take seconds): (states (N, 7),
    parameters) -> (right-hand side (N, 7), gx, gy, gz, U, jacobi (N, 5))."""
    import heyoka as hy

    cf = hy.cfunc(list(system.rhs) + [system.resolver(n) for n in NAMES], vars=system.state_vars, compact_mode=True)

    def f(X, P=None):
        X = np.atleast_2d(X)
        P = system.par_values if P is None else P
        out = cf(np.ascontiguousarray(X.T), pars=np.repeat(P[:cf.nparams, None], len(X), 1)).T
        return out[:, :7], out[:, 7:]

    return f


def test_gravity_block_is_the_mascon_sum(evaluate):
    """The case's gx, gy, gz, U (ettcli.model.gravity's regrouped sums of the shipped mascons)
    against the numpy sum at points 2-6 km from the centre: the same 2,973 terms in double
    precision, the regrouping's rounding ~|r'|/|d| ulps (< 10 here), so 1e-13 relative."""
    rng = np.random.default_rng(5)
    d = rng.normal(size=(20, 3))
    p = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(2500, 6000, (20, 1))
    got = evaluate(np.column_stack([p, np.zeros((20, 3)), np.full(20, 100.0)]))[1]
    data = np.loadtxt(CASE.parent / "shape" / "mascons.csv", delimiter=",", skiprows=1)
    U, g = mascon_field(data[:, :3], data[:, 3], p)
    np.testing.assert_allclose(got[:, :3], g, rtol=0, atol=1e-13 * np.abs(g).max())
    np.testing.assert_allclose(got[:, 3], U, rtol=1e-13)


def test_jacobi_integral_conserved_without_thrust(system, integrator, evaluate):
    """Zero throttle: C = |v|^2/2 - w^2 (x^2 + y^2)/2 - U is constant along two hours of the
    nominal descent (measured drift: 1 ulp); 1e-13 relative allows the integrator's error at
    tolerance eps over ~100 steps. The case's C equals heyoka's independent
    model.mascon_energy with the rotation vector (0, 0, w) (1e-14 relative)."""
    import heyoka as hy

    ta = integrator
    ta.time = 0.0
    ta.state[:] = system.x0
    ta.pars[:] = system.par_values
    assert ta.pars[system.par_names.index("u")] == 0.0
    out = ta.propagate_grid(np.linspace(0.0, 7200.0, 13))
    assert out[0] == hy.taylor_outcome.time_limit
    states = out[-1]
    C = evaluate(states)[1][:, 4]
    assert np.ptp(states[:, 0]) > 100.0  # the lander really moves (hundreds of metres)
    np.testing.assert_allclose(C, C[0], rtol=1e-13)
    data = np.loadtxt(CASE.parent / "shape" / "mascons.csv", delimiter=",", skiprows=1)
    w = system.par_values[system.par_names.index("w")]
    en = hy.cfunc([hy.model.mascon_energy(Gconst=1.0, masses=data[:, 3], positions=data[:, :3], omega=[0, 0, w])],
                  vars=hy.make_vars("x", "y", "z", "vx", "vy", "vz"), compact_mode=True)
    np.testing.assert_allclose(en(np.ascontiguousarray(states[:, :6].T))[0], C, rtol=1e-14)


def test_thrust_does_the_work_and_burns_the_mass(system, integrator, evaluate):
    """With throttle u and direction i: dC/dt = grad C . f = (Tmax u / m) i . v (the Coriolis
    term does no work, the centrifugal one is in C), with grad C = (-w^2 x - gx, -w^2 y - gy,
    -gz, v, 0) (grad U = g, tested above) and f the case's compiled right-hand side at random
    states, to 1e-12 relative (cancellation of terms ~|g||v| against the result); and
    m(t) = m0 - Tmax u t / (Isp g0) exactly (linear, integrated to rounding: 1e-13)."""
    P = system.par_values.copy()
    ix = np.array([0.3, -0.5, 0.81])
    ix /= np.linalg.norm(ix)
    for n, v in zip(("u", "ix", "iy", "iz"), (0.7, *ix)):
        P[system.par_names.index(n)] = v
    rng = np.random.default_rng(2)
    X = np.column_stack([rng.uniform(-4000, 4000, (16, 3)) + np.array([0, 0, 5000.0]), rng.normal(0, 0.5, (16, 3)),
                         rng.uniform(60, 100, 16)])
    f, named = evaluate(X, P)
    g = named[:, :3]
    w = P[system.par_names.index("w")]
    grad_r = -g - w * w * np.column_stack([X[:, 0], X[:, 1], 0 * X[:, 2]])
    got = np.sum(grad_r * f[:, :3], axis=1) + np.sum(X[:, 3:6] * f[:, 3:6], axis=1)
    Tmax = P[system.par_names.index("Tmax")]
    want = Tmax * 0.7 * (X[:, 3:6] @ ix) / X[:, 6]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    ta = integrator
    ta.time = 0.0
    ta.state[:] = system.x0
    ta.pars[:] = P
    ta.propagate_until(600.0)
    Isp, g0 = P[system.par_names.index("Isp")], P[system.par_names.index("g0")]
    assert ta.state[6] == pytest.approx(100.0 - Tmax * 0.7 * 600.0 / (Isp * g0), rel=1e-13)
    ta.pars[:] = system.par_values
