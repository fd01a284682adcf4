"""The extrapolation integrator of the directional jets (:mod:`ettcli.engine.extrapolation`).

References independent of the integrator: closed-form flows of linear systems (matrix
exponentials written out here), time reversal, and, in the engine, the multivariate engine
and heyoka's Taylor batches (``settings.engine.jet_integrator: taylor``) on cases with
unbalanced scales and mixed units.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from conftest import harmonic
from ettcli import NumericalError, build_system, load_case
from ettcli.engine.cache import IntegratorCache, clear_memory
from ettcli.engine.expansion import expand
from ettcli.engine.extrapolation import TOLERANCE_FLOOR, extrapolate
from ettcli.errors import InputError


def _damped_rotation(scales: np.ndarray, omega: float = 2.0, decay: float = 0.3):
    """``y' = A y`` with ``A = S R S^-1``, ``R`` 2x2 rotation-decay blocks: rows of unbalanced
    scales ``S`` (the jets' rows span many orders of magnitude); its exact flow."""
    n = len(scales)
    R = np.zeros((n, n))
    for i in range(0, n - 1, 2):
        R[i:i + 2, i:i + 2] = [[-decay, omega], [-omega, -decay]]
    if n % 2:
        R[-1, -1] = -decay
    S = np.diag(scales)
    A = S @ R @ np.diag(1.0 / scales)

    def exact(t, y0):
        E = np.zeros((n, n))
        c, s = np.cos(omega * t), np.sin(omega * t)
        for i in range(0, n - 1, 2):
            E[i:i + 2, i:i + 2] = np.exp(-decay * t) * np.array([[c, s], [-s, c]])
        if n % 2:
            E[-1, -1] = np.exp(-decay * t)
        return S @ E @ np.diag(1.0 / scales) @ y0

    return A, exact


def _row_error(y, ref):
    return float((np.abs(y - ref).max(axis=1) / np.abs(ref).max(axis=1)).max())


SCALES = np.array([1e-8, 1.0, 1e6, 3e-3, 1e2])


def test_linear_flow_with_unbalanced_rows_matches_the_closed_form():
    A, exact = _damped_rotation(SCALES)
    rng = np.random.default_rng(3)
    y0 = SCALES[:, None] * rng.normal(size=(len(SCALES), 40))
    y, h, seen, stats = extrapolate(lambda t, Y: A @ Y, 0.0, 7.5, y0, 1e-13)
    # row-wise: each row to ~1e-13 of its own largest value (tolerance 1e-13 per step; a
    # decaying flow over 7.5 time units accumulates a few steps' worth); the rows span 14
    # orders of magnitude, so a norm over all rows would leave the 1e-8 row unresolved
    assert _row_error(y, exact(7.5, y0)) < 2e-12
    assert stats.steps > 0 and stats.evaluations == 73 * (stats.steps + stats.rejected)
    assert np.all(seen >= np.abs(y0).max(axis=1))


def test_backwards_integration_returns_to_the_start():
    A, exact = _damped_rotation(SCALES[:4])
    y0 = SCALES[:4, None] * np.linspace(1.0, 2.0, 12)[None, :]
    y1, *_ = extrapolate(lambda t, Y: A @ Y, 1.0, 4.0, y0, 1e-13)
    y2, *_ = extrapolate(lambda t, Y: A @ Y, 4.0, 1.0, y1, 1e-13)
    assert _row_error(y1, exact(3.0, y0)) < 1e-12
    assert _row_error(y2, y0) < 1e-12  # e^{0.9} of growth back: still ~1e-13 per row


@pytest.mark.parametrize("tol", [1e-6, 1e-8, 1e-10])
def test_the_error_follows_the_tolerance(tol):
    """Row-wise error control: the achieved error stays within a small multiple of the tolerance
    (a local bound, summed over the steps of a contracting flow), and shrinks with it."""
    A, exact = _damped_rotation(SCALES)
    y0 = SCALES[:, None] * np.ones((len(SCALES), 3))
    y, *_ = extrapolate(lambda t, Y: A @ Y, 0.0, 5.0, y0, tol)
    err = _row_error(y, exact(5.0, y0))
    assert err < 20 * tol


def test_a_time_dependent_nonlinear_equation_against_its_closed_form():
    """``y' = -2 t y^2`` has ``y = 1 / (t^2 + 1/y0)``: a right-hand side depending on time."""
    y0 = np.array([[0.5, 1.0, 2.0, 5.0]])
    y, *_ = extrapolate(lambda t, Y: -2.0 * t * Y * Y, 0.0, 3.0, y0, 1e-13)
    assert _row_error(y, 1.0 / (9.0 + 1.0 / y0)) < 1e-12


def test_zero_rows_stay_zero_and_a_row_through_zero_does_not_stall():
    """x = cos t ends at its zero (t = pi/2, where the harmonic oscillator's event v = 0 sits);
    a row relative to its own current size would ask for accuracy below rounding there."""
    f = lambda t, Y: np.stack([Y[1], -Y[0], np.zeros_like(Y[0])])  # noqa: E731
    y0 = np.array([[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    y, h, seen, _ = extrapolate(f, 0.0, np.pi / 2, y0, 1e-13)
    assert np.all(y[2] == 0.0)
    assert np.abs(y[0]).max() < 1e-13 and _row_error(y[1:2], -y0[:1]) < 1e-13
    # continuing a few ulps past the zero, with the row's size carried over, is one short step
    y2, _, _, st = extrapolate(f, np.pi / 2, np.pi / 2 + 1e-12, y, 1e-13, h=h, scale=seen)
    assert st.rejected == 0 and np.abs(y2[0]).max() < 1e-11


def test_non_finite_values_raise_naming_the_system():
    f = lambda t, Y: np.where(t > 0.5, np.nan, -Y)  # noqa: E731
    with pytest.raises(NumericalError, match="the test system.*rounding size.*non-finite"):
        extrapolate(f, 0.0, 1.0, np.ones((2, 3)), 1e-10, where="the test system")


def test_the_tolerance_floor():
    """A tolerance below the floor is raised to it: 1e-16 integrates (at 1e-13) instead of stalling."""
    A, exact = _damped_rotation(SCALES[:2])
    y0 = np.ones((2, 2))
    y, _, _, st = extrapolate(lambda t, Y: A @ Y, 0.0, 2.0, y0, 1e-16)
    assert TOLERANCE_FLOOR == 1e-13 and _row_error(y, exact(2.0, y0)) < 1e-12 and st.steps < 100


def test_a_last_step_cut_to_land_on_t1_does_not_shrink_the_next_step():
    """y' = 1 (no error: every step grows the size 4x): a first step of 1 - 1e-6 is accepted, the
    last one is cut to 1e-6 to land on t1 = 1. The size handed on is the controller's (>= the
    uncut 4 (1 - 1e-6)), not 4e-6 (the cut's), and the counts record the first accepted step.
    Without it a continuation, or the directional lattice that starts from the pilot's step,
    began 1e-6 of its useful size (the engine measured 28 steps where 16 do)."""
    h0 = 1.0 - 1e-6
    y, h, _, st = extrapolate(lambda t, Y: np.ones_like(Y), 0.0, 1.0, np.zeros((1, 2)), 1e-10, h=h0)
    np.testing.assert_allclose(y, 1.0, rtol=1e-15)
    assert st.steps == 2 and st.rejected == 0
    assert h >= 4 * h0 * (1 - 1e-12), h
    assert st.first_step == h0


# --------------------------------------------------------------------------- in the engine
ROCKET = {
    "name": "rocket",
    "description": "Thrusting spacecraft, mixed units (km, km/s, kg, N); event at r = 7050 km.",
    "state": ["x", "y", "vx", "vy", "m"],
    "parameters": {"mu": 398600.4418, "T": 500.0, "Isp": 300.0, "g0": 9.80665},
    "definitions": {"r": "sqrt(x**2 + y**2)", "v": "sqrt(vx**2 + vy**2)"},
    "dynamics": {"x": "vx", "y": "vy", "vx": "-mu*x/r**3 + 0.001*T/m*vx/v", "vy": "-mu*y/r**3 + 0.001*T/m*vy/v",
                 "m": "-T/(Isp*g0)"},
    "initial_state": {"x": 7000.0, "y": 0.0, "vx": 0.5, "vy": 7.546, "m": 1000.0},
    "event": {"expression": "r - 7050.0", "direction": "increasing", "t_max": 2000.0},
    "expansion": {"variables": ["x", "vx", "m", "T"], "order": 4},
    "outputs": ["x", "y", "vx", "vy", "m", "t"],
    # one variable with a tiny std, the others without one: the case that broke the old engine
    "uncertainty": {"vx": {"distribution": "normal", "std": 1e-7}},
}


def _map(write_case, data, method="directional", jet_integrator=None, name="c.yaml"):
    data = copy.deepcopy(data)
    if jet_integrator:
        data.setdefault("settings", {}).setdefault("engine", {})["jet_integrator"] = jet_integrator
    clear_memory()
    return expand(build_system(load_case(write_case(data, name))), IntegratorCache(enabled=False), method=method)


@pytest.mark.parametrize("label,data", [
    ("rocket-mixed-units-order4", ROCKET),
    ("harmonic-x-v-k-order6", harmonic(expansion={"variables": ["x", "v", "k"], "order": 6}, outputs=["x", "t"])),
])
def test_both_jet_integrators_agree_with_the_multivariate_engine(write_case, label, data):
    ref = _map(write_case, data, "multivariate", name="mv.yaml").coefficients
    ex = _map(write_case, data, jet_integrator="extrapolation", name="ex.yaml")
    ta = _map(write_case, data, jet_integrator="taylor", name="ta.yaml")
    assert ex.attrs["jet_integrator"] == "extrapolation" and ta.attrs["jet_integrator"] == "taylor"
    assert ex.attrs["extrapolation_steps"] > 0 and "extrapolation_steps" not in ta.attrs
    for m in (ex, ta):
        rel = np.abs(m.coefficients - ref).max(axis=1) / np.abs(ref).max(axis=1)
        # 1e-10 of each output's largest coefficient: ett's promise for every coefficient
        assert rel.max() < 1e-10, (label, m.attrs["jet_integrator"], rel)


def test_the_default_is_extrapolation_and_a_bad_name_is_refused(write_case):
    m = _map(write_case, harmonic())
    assert m.attrs["jet_integrator"] == "extrapolation"
    bad = harmonic(settings={"engine": {"jet_integrator": "rk4"}})
    with pytest.raises(InputError, match="settings.engine.jet_integrator"):
        load_case(write_case(bad, "bad.yaml"))
