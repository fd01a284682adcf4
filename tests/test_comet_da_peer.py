"""The comet case's differential-algebra peer (bench/comet_expand.py, issue 13 item 7) solves
ett's problem: its hand-written right-hand side and event function equal the ones ett builds
from cases/comet_67p/landing.yaml, and (slow) its order-2 map converges to ett's as its
integrator's tolerance tightens."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("comet_expand", ROOT / "bench" / "comet_expand.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def peer_and_ett():
    """The peer of the case itself (2,973 mascons) and ett's compiled right-hand side and event
    function of the same case (heyoka cfunc of build_system(case).rhs; ~5 s to compile)."""
    import heyoka as hy

    from ettcli import build_system, load_case

    bench = _bench()
    case = load_case(bench.CASE)
    system = build_system(case)
    cf = hy.cfunc(list(system.rhs) + [system.event], vars=system.state_vars, compact_mode=True)
    return bench.CometPeer(case), system, lambda x: cf(np.asarray(x, float), pars=system.par_values[:cf.nparams])


def test_da_right_hand_side_and_event_are_etts(peer_and_ett):
    """At the nominal state and 3 seeded states around it (+-25 m, +-5 cm/s, +-0.1 kg), the
    constant part of the peer's DA right-hand side (DA of order 1 in the bench's 5 variables:
    x, y, z, m and dT) and of its event function h[0], and the peer's float path, equal ett's
    compiled functions to 1e-12 relative per component. Measured: <= 4e-15; what differs is the
    order of the 2,973-term mascon sums and of the networks' dot products (rounding only)."""
    from daceypy import DA, array

    peer, system, ett = peer_and_ett
    assert peer.state == system.state_names
    rng = np.random.default_rng(13)
    scale = np.array([25.0, 25.0, 25.0, 0.05, 0.05, 0.05, 0.1])
    states = [system.x0] + [system.x0 + rng.uniform(-1.0, 1.0, 7) * scale for _ in range(3)]
    DA.init(1, 5)
    da_var = {0: 1, 1: 2, 2: 3, 6: 4}  # the expansion variables x, y, z, m
    for x in states:
        ref = ett(x)
        s = array([DA(float(x[i])) + (DA(da_var[i]) if i in da_var else 0.0) for i in range(7)])
        out = peer.rhs(s) + [peer.event(s)]
        da = np.array([v.cons() if isinstance(v, DA) else float(v) for v in out])
        fl = np.array(peer.rhs([float(v) for v in x]) + [peer.event([float(v) for v in x])])
        assert np.all(ref[3:] != 0.0)  # every compared value is a real check, not 0 == 0
        np.testing.assert_allclose(da, ref, rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(fl, ref, rtol=1e-12, atol=0.0)
    # the DA right-hand side depends on the DA variables: the expansion enters the dynamics
    s = array([DA(float(system.x0[i])) + (DA(da_var[i]) if i in da_var else 0.0) for i in range(7)])
    r = peer.rhs(s)
    assert r[3].deriv(1).cons() != 0.0 and r[6].deriv(4).cons() != 0.0


@pytest.mark.slow
def test_order2_da_map_converges_to_etts(tmp_path):
    """Order 2 in the 262-mascon field (bench --smoke's configuration): ett's directional map
    equals the multivariate engine's to 1e-12 of each output's largest coefficient (measured
    3.5e-14), and the DA map converges to it as DA's tolerance tightens: 3e-8 at the bench's
    1e-13 (measured 5.9e-9), 5e-10 at 1e-15 (measured 1.1e-10; 1e-14 gave 1.5e-9 with the
    network of commit fcb4c2d's data, 9.0e-11 with the one before): the difference is the DA
    integrator's error - its RK78 step control sees only the constant parts - not ett's.
    ~2 min."""
    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.engine.expansion import expand
    from ettcli.io.ettfile import read_ett

    bench = _bench()
    case_path = bench.case_variant(str(tmp_path), 2, bench.SMOKE_MASCONS)
    ref = expand(build_system(load_case(case_path)), IntegratorCache(enabled=False)).coefficients
    mv = expand(build_system(load_case(case_path)), IntegratorCache(enabled=False), method="multivariate").coefficients
    assert bench.rel_diff(mv, ref) < 1e-12
    diffs = {}
    for tol in (1e-13, 1e-15):
        out = tmp_path / f"dace_{tol:g}.h5"
        res = bench.run_dace(case_path, str(out), tol)
        assert abs(res["g_nominal"]) < 1e-10  # the DA flight's nominal ends on h's zero (km)
        diffs[tol] = bench.rel_diff(read_ett(out).coefficients, ref)
    assert diffs[1e-15] < 5e-10, diffs
    assert diffs[1e-13] < 3e-8, diffs
    assert diffs[1e-15] < diffs[1e-13] / 10, diffs
