"""Dynamics from a Hamiltonian: the rotating-frame CR3BP against its hand-written equations."""

import heyoka as hy
import numpy as np

from ettcli import build_system, load_case

CR3BP = {
    "name": "cr3bp",
    "state": ["x", "y", "z", "px", "py", "pz"],
    "parameters": {"mu": 0.0079629},
    "definitions": {"r1": "sqrt((x + mu)**2 + y**2 + z**2)", "r2": "sqrt((x - 1 + mu)**2 + y**2 + z**2)"},
    "hamiltonian": {"coordinates": ["x", "y", "z"], "momenta": ["px", "py", "pz"],
                    "expression": "0.5*(px**2 + py**2 + pz**2) + y*px - x*py - (1 - mu)/r1 - mu/r2"},
    "initial_state": {"x": 0.8, "y": 0.1, "z": 0.05, "px": 0.0, "py": 0.8, "pz": 0.0},
    "event": {"time": 1.0},
    "expansion": {"variables": ["x", "y"], "order": 2},
}


def test_cr3bp_hamiltonian_gives_the_hand_written_equations(write_case):
    system = build_system(load_case(write_case(CR3BP)))
    x, y, z, px, py, pz = system.state_vars
    mu = 0.0079629
    r1 = hy.sqrt((x + mu) ** 2 + y**2 + z**2)
    r2 = hy.sqrt((x - 1 + mu) ** 2 + y**2 + z**2)
    # the classical rotating-frame equations in momentum form (Szebehely 1967):
    #   x' = px + y, y' = py - x, z' = pz,
    #   px' = py - (1-mu)(x+mu)/r1^3 - mu(x-1+mu)/r2^3, py' = -px - (1-mu) y/r1^3 - mu y/r2^3, ...
    hand = [px + y, py - x, pz,
            py - (1 - mu) * (x + mu) / r1**3 - mu * (x - 1 + mu) / r2**3,
            -px - (1 - mu) * y / r1**3 - mu * y / r2**3,
            -(1 - mu) * z / r1**3 - mu * z / r2**3]
    a = hy.cfunc(system.rhs, vars=system.state_vars)
    b = hy.cfunc(hand, vars=system.state_vars)
    pts = np.random.default_rng(0).uniform([-0.5, -0.8, -0.3, -1, -1, -1], [1.5, 0.8, 0.3, 1, 1, 1], size=(200, 6))
    np.testing.assert_allclose(a(np.ascontiguousarray(pts.T), pars=np.full((1, 200), mu)),
                               b(np.ascontiguousarray(pts.T)), rtol=1e-12, atol=1e-12)


def test_the_jacobi_constant_is_conserved(write_case):
    system = build_system(load_case(write_case(CR3BP)))
    ta = hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values)
    H = hy.cfunc([system.hamiltonian], vars=system.state_vars)
    h0 = H(ta.state, pars=system.par_values)[0]
    ta.propagate_until(5.0)
    # Taylor integration at eps tolerance: the energy drifts by a few ulp per step
    assert abs(H(ta.state, pars=system.par_values)[0] - h0) < 1e-13 * abs(h0)
