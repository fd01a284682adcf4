"""The directional engine's Taylor-arithmetic formulation (``ettcli.engine.series_jets``).

Its jets come from truncated power-series recurrences instead of heyoka's ``var_ode_sys``;
on a system that uses every operation it supports (sums, products, quotients, integer and
fractional powers, sin, cos, tanh, exp, log, sigmoid, time, an expanded parameter) its map must

* be the one ``auto`` picks, and agree with the multivariate engine (no directions, no
  recovery) and with the variational formulation to 1e-10 of the largest coefficient;
* converge to direct integrations of displaced initial conditions and parameters (heyoka's
  plain integrator, independent of every expansion) with slope k + 1;

and a right-hand side with an operation it does not support (``atan``) falls back to the
variational formulation with the same map.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import ettcli
import ettcli.engine.expansion as expansion
import ettcli.engine.jets as jets
from ettcli.engine.cache import IntegratorCache, clear_memory
from ettcli.algebra.polynomial import basis

ORDER = 4
T = 1.2
X0 = {"x": 0.3, "y": -0.4, "z": 0.7}
PARS = {"a": 0.8, "b": 1.3}
VARIABLES = ["x", "z", "a"]  # two initial states and a parameter of the dynamics
DYNAMICS = {
    "x": "a*sin(y) + cos(x*y) - tanh(z)/(1 + x**2) + 0.1*t",
    "y": "exp(-0.3*x)*sigmoid(y - z) + log(2 + z**2) - a*y",
    "z": "sqrt(1.5 + x*x) - 0.2*(1 + y**2)**-1.5 + 0.05*x**3 - b*z/(2 + a)",
}


def _problem(dynamics=DYNAMICS, method="directional"):
    return ettcli.make_problem(state=list(X0), dynamics=dynamics, parameters=PARS, initial_state=X0,
                               event={"time": T}, variables=VARIABLES, order=ORDER, method=method)


def _expand(problem, method, formulation="auto", monkeypatch=None):
    clear_memory()
    if formulation != "auto":
        monkeypatch.setattr(expansion, "directional_integrator",
                            functools.partial(jets.directional_integrator, formulation=formulation))
    return ettcli.expand(problem, cache=IntegratorCache(enabled=False), method=method)


def _rel(a, ref) -> float:
    return float(np.abs(a - ref).max() / np.abs(ref).max())


def test_taylor_formulation_is_chosen_and_agrees_with_multivariate_and_variational(monkeypatch):
    pb = _problem()
    taylor = _expand(pb, "directional")
    assert taylor.attrs["jet_formulation"] == "series"
    mv = _expand(pb, "multivariate")
    var = _expand(pb, "directional", "variational", monkeypatch)
    assert var.attrs["jet_formulation"] == "variational"
    # the engine's promise is 1e-10 of the largest coefficient; measured ~1e-15 here (the
    # same recovery on jets that agree to rounding)
    assert _rel(taylor.coefficients, mv.coefficients) < 1e-10
    assert _rel(taylor.coefficients, var.coefficients) < 1e-10
    assert taylor.attrs["recovery_check"] < 1e-12


def test_unsupported_operation_falls_back_to_the_variational_formulation():
    dyn = {**DYNAMICS, "y": DYNAMICS["y"] + " + 0.1*atan(x)"}  # atan: no recurrence here
    pb = _problem(dyn)
    m = _expand(pb, "directional")
    assert m.attrs["jet_formulation"] == "variational"
    mv = _expand(pb, "multivariate")
    assert _rel(m.coefficients, mv.coefficients) < 1e-10


def _direct(d: np.ndarray) -> np.ndarray:
    """The states at T from displaced (x, z, a), by heyoka's plain integrator."""
    import heyoka as hy

    pb = _problem()
    sysm = pb.system
    ta = hy.taylor_adaptive(sysm.ode, np.zeros(sysm.n_states), tol=1e-16)
    out = []
    for row in d:
        x0 = np.array([X0["x"] + row[0], X0["y"], X0["z"] + row[1]])
        pars = np.array(sysm.par_values, dtype=float)
        pars[sysm.par_names.index("a")] += row[2]
        ta.state[:] = x0
        ta.pars[:] = pars[: len(ta.pars)]
        ta.time = 0.0
        ta.propagate_until(T)
        out.append(ta.state.copy())
    return np.array(out)


def test_taylor_map_error_shrinks_like_h_to_the_k_plus_1():
    m = _expand(_problem(), "directional")
    assert m.attrs["jet_formulation"] == "series"
    b = basis(len(VARIABLES), ORDER)
    rng = np.random.default_rng(11)
    dirs = rng.normal(size=(12, len(VARIABLES)))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    hs = np.array([0.1, 0.05, 0.025])  # h^5 >= 1e-8: far above the integrations' rounding (1e-15)
    errors = []
    for h in hs:
        d = h * dirs
        approx = (m.coefficients @ np.prod(d[:, None, :] ** b.exponents[None], axis=2).T).T
        errors.append(np.abs(approx - _direct(d)).max())
    slope = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    # the leading error is the order-5 term, h^5; higher terms bend the fit at the largest h
    assert ORDER + 1 - 0.35 <= slope <= ORDER + 1 + 0.6, (slope, errors)


@pytest.mark.parametrize("text", ["x**2.5", "1/(x - 3)", "log(x + 2)*exp(-x)"])
def test_single_operation_jets_agree_with_variational(text, monkeypatch):
    """Each recurrence alone (a power, a quotient, log times exp) on a one-state system."""
    pb = ettcli.make_problem(state=["x"], dynamics={"x": text}, initial_state={"x": 0.6}, event={"time": 0.5},
                             variables=["x"], order=6)
    taylor = _expand(pb, "directional")
    assert taylor.attrs["jet_formulation"] == "series"
    var = _expand(pb, "directional", "variational", monkeypatch)
    assert _rel(taylor.coefficients, var.coefficients) < 1e-10  # measured ~1e-15
