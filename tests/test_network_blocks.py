"""The jets' right-hand side with the networks as matrix products (``ettcli.engine.network_blocks``).

The blocked right-hand side evaluates each network layer by layer (numpy's matmul, the
activations' series recurrences compiled alone) and compiles only the rest of the dynamics. Its
references here are independent of that code:

* heyoka's compiled function of the whole series right-hand side (``series_jets.taylor_jet_ode``:
  the network through its expressions, no matmul, no folding of the inputs' scaling), on random
  inputs, for every activation it takes, two networks, inputs that are a reordered subset of the
  states, with and without ``input_bounds``, and an expanded parameter;
* the multivariate engine (the variational equations in all variables at once: no jets, no
  blocks) and direct integration of displaced initial conditions (slope k + 1);
* the right-hand side compiled whole (``network_blocks=False``), through a whole expansion;
* on a mixed-units case (tests/test_jets_scales.py's rocket, km to km^3/s^2, its thrust set by a
  network; coefficients spanning ~5e21): the multivariate engine to 1e-10 under unbalanced
  uncertainty scales (measured 4.5e-15), and direct integration, slope k + 1 (measured 4.07).

And the rest of its contract: new weights in the parameters are read (the same build serves
another network of the same shapes), pickling keeps the bits, the threads do not change them,
a warm run from the disk cache writes the cold run's coefficients (and ``ett expand`` the cold
run's file), and a system it cannot take
(a neural Hamiltonian, an input that is not a state, an activation without a recurrence, a
time-dependent right-hand side) gets the compiled right-hand side, with the same map.
"""

from __future__ import annotations

import copy
import functools
import pickle
from pathlib import Path

import numpy as np
import pytest
import yaml

import ettcli
import ettcli.engine.expansion as expansion
import ettcli.engine.jets as jets
import ettcli.engine.series_jets as series_jets
from ettcli.engine.cache import IntegratorCache, clear_memory
from ettcli.engine.integrators import integrator_kwargs
from ettcli.io.ettfile import read_ett
from ettcli.engine.network_blocks import BlockedJetRhs, blocked_jet_ode, blocked_system, compile_blocked
from ettcli.model.networks import save_weights

from cli_harness import run
from conftest import CASES
from test_expand_convergence import direct, fitted_order
from test_expand_speed import assert_same_file_but_the_run
from test_jets_scales import ROCKET, mixed_units_slope

CASE = """\
name: blocks
state: [x, z, vx, vz, m]
parameters: {{g: 1.0, kp: 0.8, kd: 1.6, c: 0.05}}
networks:
  u:
    inputs: [vz, x, {u_third}]
    hidden: [6, 5]
    outputs: 2
    activation: {act}
{omega}    input_bounds: [[-1, 0.5], [-1, 1], [0, 2]]
  w:
    inputs: [m, vx]
    hidden: [4]
    outputs: 1
    activation: tanh
dynamics:
  x: vx
  z: vz
  vx: -kp*x - kd*vx + 0.2*tanh(u[0])/m + 0.1*w[0]
  vz: -0.1*g - kd*(vz + 0.3) + 0.2*sin(u[1]){time}
  m: -c*(1 + 0.5*tanh(u[1]))
initial_state: {{x: 0.4, z: 1.0, vx: 0.1, vz: -0.5, m: 1.0}}
event: {{expression: z - 0.5, direction: decreasing, t_max: 10.0}}
expansion: {{variables: [x, vz, kp], order: {order}}}
"""


def _weights(spec_shapes, seed: int, scale: float = 0.7):
    rng = np.random.default_rng(seed)
    return [(scale * rng.normal(size=(o, i)) / np.sqrt(i), 0.3 * rng.normal(size=o)) for o, i in spec_shapes]


def _case(tmp_path: Path, act: str = "sin", order: int = 4, u_third: str = "z", time: str = ""):
    omega = "    omega0: 2.0\n" if act == "sin" else ""
    path = tmp_path / f"case_{act}_{order}_{abs(hash((u_third, time)))}.yaml"
    path.write_text(CASE.format(act=act, omega=omega, order=order, u_third=u_third, time=time))
    return ettcli.load_case(path)


def _system(tmp_path, act="sin", order=4, seed=3, **kw):
    case = _case(tmp_path, act, order, **kw)
    weights = {"u": _weights([(6, 3), (5, 6), (2, 5)], seed), "w": _weights([(4, 2), (1, 4)], seed + 1)}
    return ettcli.build_system(case, weights=weights)


def _par_series(system):
    """The expanded parameter kp's direction component, numbered as the engine numbers it."""
    return {system.par_names.index("kp"): len(system.par_values) + 1}


def _blocked(system, order):
    bs = blocked_system(system)
    assert bs is not None
    kw = integrator_kwargs(system)
    ode = blocked_jet_ode(system, bs, order, _par_series(system), kw)
    return compile_blocked(system, bs, ode, order, jets.RHS_BATCH, len(system.par_values) + 2)


def _compiled(system, order):
    import heyoka as hy

    dec = series_jets.decomposition(system, integrator_kwargs(system))
    ode = series_jets.taylor_jet_ode(system, dec, order, _par_series(system))
    return hy.cfunc([f for _, f in ode], [x for x, _ in ode], compact_mode=True, batch_size=jets.RHS_BATCH)


def _inputs(system, order, columns, seed=0):
    rng = np.random.default_rng(seed)
    n = system.n_states
    Y = np.empty((n * (order + 1), columns))
    Y[:n] = system.x0[:, None] + 0.2 * rng.uniform(-1, 1, size=(n, columns))
    Y[n:] = 0.3 * rng.uniform(-1, 1, size=(n * order, columns))
    P = np.empty((len(system.par_values) + 2, columns))
    P[: len(system.par_values)] = system.par_values[:, None]
    P[-2] = 0.0  # s
    P[-1] = rng.uniform(-1, 1, size=columns)  # kp's direction component
    return Y, P


def _close(a, b):
    """Each row's largest deviation over its largest value. The two evaluations do the same
    products and sums in other orders (and the blocks fold the inputs' scaling into the first
    layer): measured 4e-16..9e-16 here (layers of 2-6 inputs), 2e-15..2e-14 on siren_lander3d
    (32-input layers, order 8)."""
    scale = np.maximum(np.abs(b).max(axis=1, keepdims=True), 1e-300)
    return float((np.abs(a - b) / scale).max())


@pytest.mark.parametrize("act", ["sin", "tanh", "sigmoid", "linear"])
@pytest.mark.parametrize("order", [1, 4])
def test_blocked_rhs_equals_the_compiled_rhs_to_rounding(tmp_path, act, order):
    system = _system(tmp_path, act, order)
    rhs, ref = _blocked(system, order), _compiled(system, order)
    assert (rhs.nvars, rhs.nouts) == (ref.nvars, ref.nouts)
    for columns in (1, 5, 8, 37):
        Y, P = _inputs(system, order, columns, seed=columns)
        a = rhs(Y, pars=P[: rhs.nparams])
        b = ref(Y, pars=P[: ref.nparams])
        assert _close(a, b) < 1e-14, (columns, _close(a, b))
        # threaded columns: the same bits
        assert np.array_equal(rhs(Y, pars=P[: rhs.nparams], batch_parallel=True), a)


def test_new_weights_in_the_parameters_are_read(tmp_path):
    """One build, three networks of the same shapes in turn (the warm path's sweep): each call
    evaluates the weights it is given, not the last ones it saw."""
    a_sys, b_sys = _system(tmp_path, seed=3), _system(tmp_path, seed=9)
    rhs = _blocked(a_sys, 3)
    ref = _compiled(a_sys, 3)  # the weights are runtime parameters: one compiled function for both
    Y, _ = _inputs(a_sys, 3, 9)
    for system in (a_sys, b_sys, a_sys):
        _, P = _inputs(system, 3, 9)
        assert _close(rhs(Y, pars=P[: rhs.nparams]), ref(Y, pars=P[: ref.nparams])) < 1e-14


def test_blocked_rhs_pickles_and_checks_its_arguments(tmp_path):
    system = _system(tmp_path)
    rhs = _blocked(system, 4)
    Y, P = _inputs(system, 4, 7)
    back = pickle.loads(pickle.dumps(rhs))
    assert isinstance(back, BlockedJetRhs)
    assert np.array_equal(back(Y, pars=P), rhs(Y, pars=P))
    with pytest.raises(ValueError, match=r"inputs must have shape \(25, columns\)"):
        rhs(Y[:-1], pars=P)
    with pytest.raises(ValueError, match="pars must have shape"):
        rhs(Y, pars=P[:, :3])


def _expand(system, blocks=True, method="directional", cache=None, threads=None):
    orig = jets.directional_integrator
    pb = system.problem
    pb.threads = threads
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(expansion, "directional_integrator", functools.partial(orig, network_blocks=blocks))
        return ettcli.engine.expansion.expand(system, cache if cache is not None else IntegratorCache(enabled=False),
                                              method=method,
                                              problem=pb)


def _rel(a, b):
    """max |a - b| over each output's largest coefficient of b."""
    ca, cb = np.asarray(a.coefficients), np.asarray(b.coefficients)
    return float((np.abs(ca - cb).max(axis=1) / np.abs(cb).max(axis=1)).max())


@pytest.mark.parametrize("order", [2, 4])
def test_blocked_expansion_agrees_with_the_multivariate_engine(tmp_path, order):
    system = _system(tmp_path, "sin", order)
    blocked = _expand(system)
    assert blocked.attrs["jet_network_blocks"] == 2
    mv = _expand(system, method="multivariate")
    # the directional engine's bound against the multivariate one (tests/test_jets_scales.py)
    assert _rel(blocked, mv) < 1e-10, _rel(blocked, mv)
    whole = _expand(system, blocks=False)
    assert whole.attrs["jet_network_blocks"] == 0
    # the same operations in other orders: rounding, through the recovery and the inversion
    # (measured 9e-16 at order 2, 1.6e-15 at order 4)
    assert _rel(blocked, whole) < 1e-13, _rel(blocked, whole)


def test_blocked_map_converges_like_s_to_the_k_plus_1(tmp_path):
    order = 3
    system = _system(tmp_path, "tanh", order)
    # state variables only (direct() displaces states)
    system.case.model.expansion.variables = ["x", "vz"]
    pb = ettcli.io.case_system.case_problem(system.case, system)
    system.problem = pb
    m = _expand(system)
    assert m.attrs["jet_network_blocks"] == 2
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(6, 2))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([8e-2, 4e-2, 2e-2, 1e-2])  # errors 1e-6..1e-10: above the integration's noise
    errors = [np.abs(m.evaluate(dirs * s) - direct(system, dirs * s)).max() for s in scales]
    p = fitted_order(scales, errors)
    # the leading neglected term is O(s^(k+1)); the next one bends the fit by a few tenths
    assert order + 1 - 0.35 <= p <= order + 1 + 0.6, (p, errors)


def test_blocked_coefficients_do_not_depend_on_the_threads_or_the_cache(tmp_path):
    system = _system(tmp_path, "sin", 4)
    one = _expand(system, threads=1)
    two = _expand(system, threads=2)
    assert np.array_equal(np.asarray(one.coefficients), np.asarray(two.coefficients))
    clear_memory()
    cold = _expand(system, cache=IntegratorCache(tmp_path / "cache"))
    assert cold.attrs["integrator_source"] == "built"
    clear_memory()  # the warm run loads the build from disk
    warm = _expand(system, cache=IntegratorCache(tmp_path / "cache"))
    assert warm.attrs["integrator_source"] == "disk"
    assert np.array_equal(np.asarray(cold.coefficients), np.asarray(warm.coefficients))
    assert np.array_equal(np.asarray(cold.coefficients), np.asarray(two.coefficients))


def test_warm_cli_expand_of_a_blocked_case_writes_the_cold_file(tmp_path):
    """``ett expand`` of a network case (through the blocks) from an empty cache, then from the
    disk cache it filled: the same coefficients bit for bit, the same attributes but the run's."""
    case = CASES / "siren_lander" / "case.yaml"
    files = {}
    for run_name in ("cold", "warm"):
        clear_memory()  # a new process: nothing in memory
        out = tmp_path / f"{run_name}.h5"
        r = run("expand", case, "-o", out, "--cache-dir", tmp_path / "cache")
        assert r.exit_code == 0, r.output
        files[run_name] = read_ett(out)
    cold, warm = files["cold"], files["warm"]
    assert cold.attrs["jet_network_blocks"] == 1
    assert cold.attrs["integrator_source"] == "built" and warm.attrs["integrator_source"] == "disk"
    assert_same_file_but_the_run(cold, warm)


@pytest.mark.parametrize("why", ["input expression", "time", "softplus"])
def test_systems_without_blocks_get_the_compiled_rhs_and_the_same_map(tmp_path, why):
    kw = {"input expression": {"u_third": "z - 1"}, "time": {"time": " + 0.01*t"}, "softplus": {}}[why]
    system = _system(tmp_path, "softplus" if why == "softplus" else "sin", 2, **kw)
    if why != "time":
        assert blocked_system(system) is None
    m = _expand(system)
    assert m.attrs["jet_network_blocks"] == 0
    assert _rel(m, _expand(system, method="multivariate")) < 1e-10


def test_a_neural_hamiltonian_is_not_blocked():
    """Its right-hand side is the network's gradient: the weights appear outside its outputs."""
    system = ettcli.build_system(ettcli.load_case(CASES / "binary_asteroid" / "land.yaml"))
    assert system.networks
    assert blocked_system(system) is None


def test_the_siren_cases_are_blocked():
    """The cases whose maps the convergence and scales tests check go through the blocks."""
    for case in ("siren_lander", "siren_lander3d"):
        system = ettcli.build_system(ettcli.load_case(CASES / case / "case.yaml"))
        bs = blocked_system(system)
        assert bs is not None and len(bs.blocks) == 1, case


def _neural_rocket(tmp_path, variables, order, uncertainty=None):
    """tests/test_jets_scales.py's mixed-units rocket (km, km/s, kg, N, km^3/s^2) with its thrust
    modulated by a tanh network of the states, whose inputs are normalised over km-sized bounds:
    the blocks' inputs, weights and outputs live at scales ~1e4 apart."""
    data = copy.deepcopy(ROCKET)
    save_weights(tmp_path / "u.h5", _weights([(5, 5), (1, 5)], 21, scale=1.5))
    data["networks"] = {"u": {"inputs": ["x", "y", "vx", "vy", "m"], "hidden": [5], "outputs": 1,
                              "activation": "tanh", "weights": str(tmp_path / "u.h5"),
                              "input_bounds": [[6900, 7100], [-1000, 1000], [-1, 1], [7, 8], [900, 1100]]}}
    for s in ("vx", "vy"):
        data["dynamics"][s] = f"-mu*{s[1]}/r**3 + 0.001*T*(1 + 0.2*tanh(u[0]))/m*{s}/v"
    data["expansion"] = {"variables": variables, "order": order}
    if uncertainty:
        data["uncertainty"] = uncertainty
    path = tmp_path / f"rocket_{len(list(tmp_path.glob('rocket_*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return ettcli.build_system(ettcli.load_case(path))


def test_blocked_mixed_units_map_equals_the_multivariate_one_whatever_the_uncertainty(tmp_path):
    """The scales issue's check on the blocked path: unbalanced uncertainty scales (none, one
    variable at 1e-5, all log-uniform over 1e-8..1e2) give the same bits, and the multivariate
    engine's coefficients to 1e-10 of each output's largest."""
    variables = ["x", "vx", "m", "T"]
    variants = [None, {"x": {"distribution": "normal", "std": 1e-5}},
                {v: {"distribution": "normal", "std": s} for v, s in zip(variables, [1e-8, 3e-2, 1e2, 4e-5])}]
    maps = [_expand(_neural_rocket(tmp_path, variables, 4, u)) for u in variants]
    assert all(m.attrs["jet_network_blocks"] == 1 for m in maps)
    for m in maps[1:]:
        assert np.array_equal(np.asarray(m.coefficients), np.asarray(maps[0].coefficients))
    mv = _expand(_neural_rocket(tmp_path, variables, 4), method="multivariate")
    # what ett promises of every coefficient (tests/test_jets_scales.py)
    assert _rel(maps[0], mv) < 1e-10, _rel(maps[0], mv)


def test_blocked_mixed_units_map_error_shrinks_like_h_to_the_k_plus_1(tmp_path):
    variables, order = ["x", "vx", "m"], 3
    system = _neural_rocket(tmp_path, variables, order, {"x": {"distribution": "normal", "std": 1e-8}})
    m = _expand(system)
    assert m.attrs["jet_network_blocks"] == 1
    hs = [4.0, 2.0, 1.0, 0.5]  # h = 8 is past the asymptotic range here (the network bends the flow)
    slope, errors = mixed_units_slope(m, lambda d: direct(system, d), variables, hs)
    # the leading neglected term is O(h^(k+1)); the next one bends a 4-point fit by a few tenths
    assert order + 1 - 0.35 <= slope <= order + 1 + 0.6, (slope, errors)
