"""Convergence order and event-manifold residual against direct integration.

The error of an order-k map at displacement size s must shrink like s^(k+1). Each
reference is a direct heyoka integration of the *displaced* initial condition to the event,
built here from the case's ODE, independent of the variational machinery.
"""

import heyoka as hy
import numpy as np
import pytest

from conftest import CASES
from ettcli import build_system, expand, load_case


def direct(system, deviations):
    """Outputs at the event for each displaced initial condition (state deviations only)."""
    c = system.case.model
    ta = hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values,
                            t_events=[hy.t_event(system.event, direction={
                                "increasing": hy.event_direction.positive,
                                "decreasing": hy.event_direction.negative,
                                "any": hy.event_direction.any}[c.event.direction])])
    names = list(c.expansion.variables)
    outs = []
    for d in deviations:
        x0 = system.x0.copy()
        for j, n in enumerate(names):
            x0[system.state_names.index(n)] += d[j]
        ta.state[:] = x0
        ta.time = system.t0
        ta.reset_cooldowns()
        oc = ta.propagate_until(c.event.t_max)[0]
        assert int(oc) == -1
        outs.append([ta.time if o == "t" else ta.state[system.state_names.index(o)] for o in system.case.outputs])
    return np.array(outs)


def fitted_order(scales, errors):
    return np.polyfit(np.log(scales), np.log(errors), 1)[0]


@pytest.mark.parametrize("case,order", [("siren_lander", 4), ("siren_lander", 2), ("kepler_sphere", 4)])
def test_error_shrinks_like_s_to_the_k_plus_1(case, order):
    loaded = load_case(CASES / case / "case.yaml")
    loaded.model.expansion.order = order
    system = build_system(loaded)
    m = expand(system)
    rng = np.random.default_rng(11)
    dirs = rng.normal(size=(6, len(m.variables)))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    # chosen so that the smallest error stays well above the ~1e-15 integration noise floor
    scales = np.array([4e-2, 2e-2, 1e-2, 5e-3]) if order == 4 else np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    errors = [np.abs(m.evaluate(dirs * s) - direct(system, dirs * s)).max() for s in scales]
    p = fitted_order(scales, errors)
    # the leading neglected term is O(s^(k+1)); the next one bends the fit by a few tenths
    assert order + 1 - 0.35 <= p <= order + 1 + 0.6, (p, errors)


def test_event_function_vanishes_to_order_k_plus_1_on_the_predicted_state():
    """g(F(d)) = 0 holds up to the truncation: |g| ~ s^(k+1)."""
    system = build_system(load_case(CASES / "kepler_sphere" / "case.yaml"))
    m = expand(system)
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(20, 4))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([8e-2, 4e-2, 2e-2, 1e-2])
    res = []
    for s in scales:
        out = m.evaluate(dirs * s)
        x, y = out[:, 0], out[:, 1]
        res.append(np.abs(x**2 + y**2 - 1.0).max())
    p = fitted_order(scales, res)
    assert 4.65 <= p <= 5.6, (p, res)
    # and at d = 0 the nominal event state is on the manifold to rounding
    x, y = m.nominal_outputs[:2]
    assert abs(x * x + y * y - 1) < 1e-14
