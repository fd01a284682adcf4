"""The differential-algebra peer of the drone gate case (bench/drone_expand.py's BebopPeer).

bench/drone_expand.py times ett's `expand` of cases/drone_racing/gate.yaml against a daceypy
model of the same closed loop written independently of ettcli's engine (case.yaml's Bebop
equations and the SIREN by hand). Its right-hand side must be the case's: the constant part of
the DA right-hand side equals ettcli's compiled one (heyoka cfunc of build_system(case).rhs) at
states spread over the flight envelope, for both ways the peer forms the layers' W z + b.
"""

import sys

import numpy as np
import pytest

pytest.importorskip("daceypy")  # the 'test' extra installs it; CI always runs these

import heyoka as hy  # noqa: E402
from daceypy import DA, array  # noqa: E402

from conftest import CASES, ROOT  # noqa: E402
from ettcli import build_system  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))

from drone_expand import STATE, load_peer  # noqa: E402

GATE = CASES / "drone_racing" / "gate.yaml"


@pytest.fixture(scope="module")
def both():
    case, peer = load_peer(GATE)
    system = build_system(case)
    return case, peer, system


def _states(x0: np.ndarray, n: int, seed: int) -> np.ndarray:
    """The nominal start and ``n`` states around it: positions and velocities over the case's
    input_bounds, attitudes to +-0.6 rad, rates to +-3 rad/s, rotors +-800 rpm about hover."""
    rng = np.random.default_rng(seed)
    spread = np.r_[[2.0, 2.0, 2.0, 2.0, 2.0, 2.0], [0.6] * 3, [3.0] * 3, [800.0] * 4]
    return np.vstack([x0, x0 + rng.uniform(-1.0, 1.0, (n, 16)) * spread])


def test_the_da_right_hand_side_is_the_cases(both):
    case, peer, system = both
    assert system.state_names == STATE
    cf = hy.cfunc(system.rhs, system.state_vars, compact_mode=True)
    X = _states(system.x0, 7, seed=3)
    ref = np.array([cf(x, pars=system.par_values[: cf.nparams]) for x in X])
    scale = np.abs(ref).max(axis=0)  # each component's size over these states
    assert np.all(scale > 0)
    DA.init(2, 7)  # the bench's DA: order k in the 6 expansion variables plus dT
    for matvec in ("weighted", "matmul"):
        peer.matvec = matvec
        got = np.array([[v.cons() for v in peer.rhs(array([DA(float(xi)) for xi in x]))] for x in X])
        # two float64 evaluations of the same formulas in other orders (the network's sums of 32
        # terms, the rotor lag (wc - w) / tau cancelling two ~7,500 rpm terms): rounding, measured
        # 3e-15 of a component's scale; 1e-12 would still catch any wrong coefficient or sign
        err = np.abs(got - ref) / scale
        assert err.max() < 1e-12, (matvec, err.max(axis=0))


def test_the_da_right_hand_side_carries_the_expansion_variables(both):
    """The DA evaluation is a polynomial in the variables, not a constant: its first-order part in
    x..vz equals the cfunc Jacobian by central differences (step 1e-4 of each variable; the
    O(h^2) error and rounding: measured 3e-9 of a component's scale; bound 1e-6)."""
    case, peer, system = both
    peer.matvec = "weighted"
    cf = hy.cfunc(system.rhs, system.state_vars, compact_mode=True)
    pars = system.par_values[: cf.nparams]
    x = _states(system.x0, 1, seed=4)[1]
    DA.init(2, 7)
    s = array([DA(float(xi)) + (DA(i + 1) if i < 6 else 0.0) for i, xi in enumerate(x)])
    lin = np.array([v.linear()[:6] for v in peer.rhs(s)])  # (16, 6)
    fd = np.empty((16, 6))
    for j in range(6):
        h = 1e-4
        e = np.zeros(16)
        e[j] = h
        fd[:, j] = (cf(x + e, pars=pars) - cf(x - e, pars=pars)) / (2 * h)
    scale = np.maximum(np.abs(fd).max(axis=1, keepdims=True), 1e-300)
    rows = np.abs(fd).max(axis=1) > 0  # components that depend on the variables at all
    assert rows.sum() >= 12
    assert (np.abs(lin - fd) / scale)[rows].max() < 1e-6
    assert np.all(np.abs(lin[~rows]) == 0.0)
