"""Closed-loop training (``ett train``, ``mode: closed_loop``) and the torch form of a case.

* the ``"torch"`` backend of the expressions equals the numpy one, operator by operator, and
  its derivatives are the closed forms';
* a case's dynamics in torch (:class:`TorchSystem`) equal heyoka's compiled right-hand side of
  the same case, on cases with networks, definitions, parameters and time;
* the RK4 flight's event crossing against closed forms (a ballistic fall: the crossing time's
  error falls as dt^2, the linear interpolation's order) and the fixed-time end point;
* autograd through the flight against central differences of the flight in the weights;
* training: the loss and the monitor flights improve on a small controlled case, the kept
  network is the best monitored one, an interrupted run resumes to the same weights;
* bad inputs: one line naming the key, before any work.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_bad_input
from conftest import CASES, interrupt_adam
from ettcli import build_system, load_case
from ettcli.model.expressions import FUNCTIONS, parse

torch = pytest.importorskip("torch")

from ettcli.training.closed_loop import rollout  # noqa: E402
from ettcli.training.torch_system import TorchSystem, check_against_heyoka  # noqa: E402
from ettcli.training.torchnet import TorchNetwork  # noqa: E402


# --------------------------------------------------------------------------- the torch backend
@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_every_function_in_torch_equals_numpy_and_has_the_closed_form_derivative(name):
    x = np.linspace(0.15, 0.85, 9)
    y = np.linspace(-1.7, 2.3, 9)
    arg = "1 + x" if name == "acosh" else "x"
    text = f"{name}({arg}, y)" if name in ("atan2", "min", "max") else f"{name}({arg})"
    e = parse(text, "test")
    ref = e.evaluate({"x": x, "y": y}.__getitem__, backend="numpy")
    tx = torch.tensor(x, requires_grad=True)
    got = e.evaluate({"x": tx, "y": torch.tensor(y)}.__getitem__, backend="torch")
    # the same libm functions or torch's vectorised ones: a few ulps (measured <= 2.2e-16)
    np.testing.assert_allclose(got.detach().numpy(), ref, rtol=4e-16, atol=4e-16)
    got.sum().backward()
    h = 1e-6  # central differences of the numpy function: error O(h^2) ~ 1e-12, rounding ~ 1e-10
    fd = (e.evaluate({"x": x + h, "y": y}.__getitem__, backend="numpy")
          - e.evaluate({"x": x - h, "y": y}.__getitem__, backend="numpy")) / (2 * h)
    np.testing.assert_allclose(tx.grad.numpy(), fd, rtol=1e-7, atol=1e-8)


def test_operators_and_conditions_in_torch_equal_numpy():
    x = np.linspace(-0.9, 0.9, 11)
    y = np.linspace(0.1, 2.0, 11)
    env = {"x": x, "y": y}
    tenv = {k: torch.tensor(v) for k, v in env.items()}
    for text, logic in [("x**2 + 2**y - x/y*3 - -x", False), ("x**3 + y**0.5 + y**-1.5", False),
                        ("0 < x < 0.5", True), ("(x < 0.5) & (y > 1) | (x > 0.8)", True),
                        ("x > 0.3 and y < 1.5 or not x > -0.5", True), ("abs(x) > 0.5", True)]:
        e = parse(text, "test", logic=logic)
        ref = e.evaluate(env.__getitem__, backend="numpy")
        got = e.evaluate(tenv.__getitem__, backend="torch")
        assert isinstance(got, torch.Tensor), text
        np.testing.assert_allclose(got.numpy().astype(float), np.asarray(ref, dtype=float), rtol=1e-15,
                                   atol=1e-15, err_msg=text)


# --------------------------------------------------------------------------- a case in torch
def _torch_networks(case, system):
    from ettcli.model.networks import layers_from_heyoka

    out = {}
    for name, spec in case.model.networks.items():
        i0 = system.par_names.index(f"{name}.0")
        out[name] = TorchNetwork(spec, layers_from_heyoka(spec, system.par_values[i0:i0 + spec.n_parameters]))
    return out


@pytest.mark.parametrize("path, spread", [("drone_racing/gate.yaml", None), ("siren_lander/case.yaml", 0.3),
                                          ("kepler_sphere/case.yaml", 0.2)])
def test_a_case_in_torch_equals_heyokas_right_hand_side(path, spread):
    """A 16-state SIREN closed loop with 50 definitions, a SIREN lander and a network-free case,
    at random states about the nominal one."""
    case = load_case(CASES / path)
    system = build_system(case)
    tsys = TorchSystem(case, _torch_networks(case, system))
    rng = np.random.default_rng(3)
    S = np.tile(system.x0, (64, 1))
    if spread is None:  # the drone: the ETT box, attitudes, rates and rotors off their nominal values
        S[:, :6] += rng.uniform(-1, 1, (64, 6))
        S[:, 6:12] += rng.uniform(-0.3, 0.3, (64, 6))
        S[:, 12:] += rng.uniform(-400, 400, (64, 4))
    else:
        S *= 1 + spread * rng.uniform(-1, 1, S.shape)
    rel = check_against_heyoka(tsys, system, S, 0.3)
    # the same expressions in double precision, in other orders of operations (measured 8e-15
    # on the drone; the training refuses more than RHS_AGREEMENT = 1e-10)
    assert rel < 1e-13, rel


def test_the_drone_in_torch_equals_the_independent_numpy_model_and_flies_where_heyoka_does():
    """The drone's closed loop in torch against tests/drone_reference.py (composed rotations,
    np.cross, Euler rates by a linear solve) and its RK4 flights (dt 0.02 s, the crossing
    interpolated inside the step) against heyoka's crossings of the gate: within 1e-4 m and
    1e-4 s (measured 2.8e-5 m, 3.0e-5 s with the scripts' twin: the interpolation's O(dt^2))."""
    import sys

    sys.path.insert(0, str(CASES / "drone_racing"))
    import drone_reference as R
    from closed_loop import fly, held_out_starts

    case = load_case(CASES / "drone_racing" / "gate.yaml")
    system = build_system(case)
    nets = _torch_networks(case, system)
    tsys = TorchSystem(case, nets)
    rng = np.random.default_rng(0)
    S = np.tile(system.x0, (20, 1))
    S[:, :6] += rng.uniform(-1, 1, (20, 6))
    S[:, 6:12] += rng.uniform(-0.3, 0.3, (20, 6))
    S[:, 12:] += rng.uniform(-400, 400, (20, 4))
    with torch.no_grad():
        St = torch.tensor(S)
        d = tsys.rhs(tsys.at(St, 0.0)).numpy()
        u = nets["N"](St).numpy()
    ref = np.array([R.rhs(s, c) for s, c in zip(S, u)])
    assert np.max(np.abs(d - ref) / np.abs(ref).max(axis=0)) < 1e-12
    X0 = held_out_starts(system.x0, 8, 123)
    t_max = float(case.model.event.t_max)
    direct = fly(system, X0, t_max, tol=1e-13)
    with torch.no_grad():
        r = rollout(tsys, torch.tensor(X0), {}, t0=0.0, dt=0.02, t_end=t_max, fixed_time=False)
    assert bool(r["reached"].all())
    assert np.abs(r["state"].numpy()[:, 1:3] - direct[:, 1:3]).max() < 1e-4
    assert np.abs(r["time"].numpy() - direct[:, 16]).max() < 1e-4


def _fall_case(**over) -> dict:
    """A ball thrown up, falling through x = 0: x = x0 + v0 t - g t^2 / 2 (RK4 is exact on it)."""
    case = {"name": "fall", "state": ["x", "v"], "parameters": {"g": 9.81},
            "dynamics": {"x": "v", "v": "-g"}, "initial_state": {"x": 1.0, "v": 2.0},
            "event": {"expression": "x", "direction": "decreasing", "t_max": 5.0},
            "expansion": {"variables": ["x", "v"], "order": 1}}
    case.update(over)
    return case


def test_the_crossing_time_is_the_chord_root_within_its_closed_form_bound(write_case):
    """RK4 is exact on the fall, so the crossing time's error is the linear interpolation's: the
    chord of x(tau) = x_a + v_a tau - g tau^2 / 2 over a step is off x by (g/2) tau (dt - tau) <=
    g dt^2 / 8, so its root is off the true one by at most g dt^2 / (8 |v|) (|v| the slowest
    speed over the step): O(dt^2); a step's end (no interpolation) would be off by up to dt."""
    tsys = TorchSystem(load_case(write_case(_fall_case())), {})
    x0, v0, g = 1.0, 2.0, 9.81
    v_cross = math.sqrt(v0**2 + 2 * g * x0)
    t_true = (v0 + v_cross) / g
    for dt in [0.04, 0.02, 0.01, 0.005, 0.0025]:
        r = rollout(tsys, torch.tensor([[x0, v0]], dtype=torch.float64), {}, t0=0.0, dt=dt, t_end=5.0,
                    fixed_time=False)
        assert bool(r["reached"][0])
        err = abs(float(r["time"][0]) - t_true)
        bound = dt**2 * g / (8 * (v_cross - g * dt))
        # measured 0.13-0.92 of the bound (the crossing's place in the step changes with dt)
        assert err <= bound * (1 + 1e-9) + 1e-15, (dt, err, bound)
        np.testing.assert_allclose(float(r["state"][0, 1]), v0 - g * float(r["time"][0]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("direction, t_cross", [("increasing", None), ("decreasing", None), ("any", None)])
def test_the_event_direction_picks_the_crossing(write_case, direction, t_cross):
    """x - 1.1 on the fall from x = 1 at 2 m/s: crossed upwards at t_up and downwards at t_down
    (closed forms); 'any' takes the first. A direction the flight never crosses in (x - 3
    increasing: the top is at 1.204 m) reaches nothing."""
    x0, v0, g = 1.0, 2.0, 9.81
    disc = math.sqrt(v0**2 - 2 * g * (1.1 - x0))
    t_up, t_down = (v0 - disc) / g, (v0 + disc) / g
    want = {"increasing": t_up, "decreasing": t_down, "any": t_up}[direction]
    tsys = TorchSystem(load_case(write_case(_fall_case(event={"expression": "x - 1.1", "direction": direction,
                                                              "t_max": 5.0}))), {})
    r = rollout(tsys, torch.tensor([[x0, v0]], dtype=torch.float64), {}, t0=0.0, dt=0.01, t_end=5.0,
                fixed_time=False)
    assert bool(r["reached"][0])
    assert abs(float(r["time"][0]) - want) < 0.01**2 * g / (8 * (disc - g * 0.01)), (direction, float(r["time"][0]))
    never = TorchSystem(load_case(write_case(_fall_case(event={"expression": "x - 3", "direction": "increasing",
                                                               "t_max": 2.0}), "never.yaml")), {})
    r = rollout(never, torch.tensor([[x0, v0]], dtype=torch.float64), {}, t0=0.0, dt=0.01, t_end=2.0,
                fixed_time=False)
    assert not bool(r["reached"][0]) and not bool(r["stopped"][0])
    assert abs(float(r["last_time"][0]) - 2.0) < 1e-12


def test_the_last_step_ends_at_t_max_so_a_later_crossing_is_missed(write_case):
    """The fall crosses x = 0 at 0.69929 s: with t_max 0.69 (not a multiple of the step) the
    flight ends at 0.69 and has not reached it, as heyoka's monitor flights would count it."""
    tsys = TorchSystem(load_case(write_case(_fall_case(event={"expression": "x", "direction": "decreasing",
                                                              "t_max": 0.69}))), {})
    r = rollout(tsys, torch.tensor([[1.0, 2.0]], dtype=torch.float64), {}, t0=0.0, dt=0.02, t_end=0.69,
                fixed_time=False)
    assert not bool(r["reached"][0]) and abs(float(r["last_time"][0]) - 0.69) < 1e-12


def test_the_running_integral_ends_at_the_event_and_carries_its_time(write_case):
    """running = 1 integrates to the event time itself, and its gradient in the weights is the
    event time's (the crossing step counted to the crossing, not whole)."""
    from ettcli.model.networks import siren_init

    case = load_case(write_case(_controlled_case()))
    spec = case.model.networks["u"]
    layers = siren_init(spec, np.random.default_rng(0))
    layers[-1] = (0.1 * layers[-1][0], 0.1 * layers[-1][1])
    net = TorchNetwork(spec, layers)
    tsys = TorchSystem(case, {"u": net})
    s0 = torch.tensor([[0.05, 0.9], [-0.08, 1.15]], dtype=torch.float64)
    r = rollout(tsys, s0, {}, t0=0.0, dt=0.05, t_end=10.0, fixed_time=False, running=parse("1 + 0*x", "r"))
    np.testing.assert_allclose(r["running"].detach().numpy(), r["time"].detach().numpy(), rtol=0, atol=1e-14)
    g_run = torch.autograd.grad(r["running"].sum(), net.linears[0].weight, retain_graph=True)[0]
    g_t = torch.autograd.grad(r["time"].sum(), net.linears[0].weight)[0]
    assert float(g_t.norm()) > 1e-3  # measured 9e-3: the weights move the event (a cut gradient gives 0)
    np.testing.assert_allclose(g_run.numpy(), g_t.numpy(), rtol=1e-12, atol=1e-15)


def test_the_anchor_of_a_flight_does_not_depend_on_its_batch(write_case):
    """The anchor is a mean over the flight's own steps: a slow flight beside it changes nothing."""
    from ettcli.model.networks import siren_init

    case = load_case(write_case(_controlled_case()))
    spec = case.model.networks["u"]
    start = siren_init(spec, np.random.default_rng(0))
    start[-1] = (0.1 * start[-1][0], 0.1 * start[-1][1])
    moved = [(W + 0.01, b) for W, b in start]
    tsys = TorchSystem(case, {"u": TorchNetwork(spec, moved)})
    anchor = TorchNetwork(spec, start)
    fast, slow = [0.05, 1.2], [0.0, 0.2]
    kw = dict(t0=0.0, dt=0.05, t_end=10.0, fixed_time=False, trained="u", anchor=anchor)
    alone = rollout(tsys, torch.tensor([fast], dtype=torch.float64), {}, **kw)
    both = rollout(tsys, torch.tensor([fast, slow], dtype=torch.float64), {}, **kw)
    assert both["steps"] > 2 * alone["steps"]
    a_alone, a_both = float(alone["anchor"].detach()[0]), float(both["anchor"].detach()[0])
    assert a_alone > 0
    np.testing.assert_allclose(a_both, a_alone, rtol=1e-14)


def test_nothing_past_a_flights_event_enters_its_loss_or_gradient(write_case):
    """Dynamics undefined past the event (sqrt(1.5 - x), the event x = 1): a flight that has
    crossed is frozen at its event, so its batch's loss and gradient stay finite."""
    from ettcli.model.networks import siren_init

    data = _controlled_case()
    data["dynamics"]["v"] = "u[0] - 0.1*sqrt(1.5 - x)"
    case = load_case(write_case(data))
    spec = case.model.networks["u"]
    layers = siren_init(spec, np.random.default_rng(0))
    layers[-1] = (0.1 * layers[-1][0], 0.1 * layers[-1][1])
    net = TorchNetwork(spec, layers)
    tsys = TorchSystem(case, {"u": net})
    s0 = torch.tensor([[0.1, 1.2], [-0.1, 0.8]], dtype=torch.float64)  # the fast one waits for the slow one
    r = rollout(tsys, s0, {}, t0=0.0, dt=0.05, t_end=10.0, fixed_time=False, running=parse("u[0]**2", "r"))
    assert bool(r["reached"].all())
    loss = (r["state"][:, 1] ** 2 + r["running"]).sum()
    loss.backward()
    assert bool(torch.isfinite(loss)) and all(bool(torch.isfinite(p.grad).all()) for p in net.parameters())


def test_a_fixed_time_flight_ends_exactly_at_the_time(write_case):
    """Fixed-time event at T = 1.234 s (not a multiple of dt): the last step is shortened; RK4 is
    exact on the fall, so the end state is the closed form to rounding."""
    tsys = TorchSystem(load_case(write_case(_fall_case(event={"time": 1.234}))), {})
    r = rollout(tsys, torch.tensor([[1.0, 2.0], [0.5, -1.0]], dtype=torch.float64), {}, t0=0.0, dt=0.1,
                t_end=1.234, fixed_time=True)
    T = 1.234
    for row, (x0, v0) in zip(r["state"].numpy(), [(1.0, 2.0), (0.5, -1.0)]):
        np.testing.assert_allclose(row, [x0 + v0 * T - 9.81 * T**2 / 2, v0 - 9.81 * T], rtol=0, atol=1e-13)
    np.testing.assert_allclose(r["time"].numpy(), T, rtol=0, atol=1e-15)
    assert bool(r["reached"].all())


def _controlled_case(**training) -> dict:
    """A cart pushed by a small tanh network to arrive at x = 1 with speed 0.5."""
    block = {"mode": "closed_loop", "epochs": 30, "batch_size": 16, "learning_rate": 0.02, "seed": 5,
             "checkpoint_every": 10, "init_scale": 0.1,
             "closed_loop": {"step": 0.05, "terminal": "(v - 0.5)**2/0.1**2",
                             "running": "0.01*u[0]**2",
                             "monitor": {"flights": 16, "seed": 9, "every": 10, "success": "abs(v - 0.5) < 0.1"}}}
    for k, v in training.items():
        if k == "closed_loop":
            block["closed_loop"].update(v)
        else:
            block[k] = v
    if "init_weights" in block["closed_loop"] and "init_scale" not in training:
        del block["init_scale"]  # a start from a file: no random start to scale
    return {"name": "cart", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [8], "outputs": 1, "activation": "tanh",
                               "input_bounds": [[-0.5, 1.5], [0, 2]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.0, "v": 1.0},
            "event": {"expression": "x - 1", "direction": "increasing", "t_max": 10.0},
            "expansion": {"variables": ["x", "v"], "order": 1},
            "uncertainty": {"x": {"distribution": "uniform", "half_width": 0.1},
                            "v": {"distribution": "uniform", "half_width": 0.2}},
            "training": block}


def test_the_gradient_through_the_flight_equals_central_differences(write_case):
    """d(terminal + running)/d(weights) by autograd through RK4 and the interpolated crossing,
    against central differences of the same flight (float64) in three weights."""
    from ettcli.model.networks import siren_init

    case = load_case(write_case(_controlled_case()))
    spec = case.model.networks["u"]
    layers = siren_init(spec, np.random.default_rng(0))
    layers[-1] = (0.1 * layers[-1][0], 0.1 * layers[-1][1])  # a push of ~0.1: every flight reaches x = 1
    net = TorchNetwork(spec, layers)
    tsys = TorchSystem(case, {"u": net})
    s0 = torch.tensor([[0.05, 0.9], [-0.08, 1.15], [0.0, 1.0]], dtype=torch.float64)
    running = parse("0.01*u[0]**2", "running")

    def loss():
        r = rollout(tsys, s0, {}, t0=0.0, dt=0.05, t_end=10.0, fixed_time=False, running=running)
        assert bool(r["reached"].all())
        return torch.sum((r["state"][:, 1] - 0.5) ** 2 / 0.01 + r["running"])

    L = loss()
    L.backward()
    W = net.linears[0].weight
    for (i, j) in [(0, 0), (3, 1), (7, 0)]:
        g = float(W.grad[i, j])
        h = 1e-4
        with torch.no_grad():
            W[i, j] += h
            up = float(loss())
            W[i, j] -= 2 * h
            dn = float(loss())
            W[i, j] += h
        fd = (up - dn) / (2 * h)
        # central differences at h = 1e-4: truncation O(h^2), rounding ~1e-16 x the loss (~75) / h;
        # measured 4e-9..6e-9 relative; a missing term of the chain rule is O(1) off
        assert abs(g - fd) <= 1e-7 * max(abs(fd), 1e-3), (i, j, g, fd)


def test_closed_loop_training_improves_the_outcome_and_keeps_the_best_monitored_network(write_case, tmp_path):
    from ettcli.training.train import train

    p = write_case(_controlled_case())
    res = train(load_case(p), force=True)
    mon = res["monitor"]
    assert [m["step"] for m in mon] == [0, 10, 20, 30]
    # a random start (last layer x 0.1) arrives at about its initial speed 1 +- 0.2: terminal
    # loss ~ 25 and no flight within 0.1 of 0.5; 30 steps bring the monitor flights there
    assert mon[0]["success"] < 0.2 and mon[0]["terminal_loss"] > 10, mon[0]
    assert mon[-1]["success"] > 0.8 and mon[-1]["terminal_loss"] < 1.0, mon
    best = max(mon, key=lambda m: (m["success"] - m["missed"] / m["flights"], -m["terminal_loss"]))
    assert res["kept_step"] == best["step"] and res["kept_monitor"] == best
    # the file holds the kept network, with its provenance; the log has every step
    with h5py.File(tmp_path / "u.h5") as f:
        assert f.attrs["trained_by"] == "ett train (closed_loop)"
        assert int(f.attrs["kept_step"]) == res["kept_step"] and f.attrs["init_weights_sha256"] == "siren-init"
    log = np.genfromtxt(tmp_path / "u.h5.log.csv", delimiter=",", names=True)
    assert len(log) == 30 and log["loss"][-1] < 0.2 * log["loss"][0]
    assert (tmp_path / "u.h5.fit.png").stat().st_size > 0
    # the weights fly as the monitor measured them: heyoka's full system with the kept network
    from ettcli.montecarlo.simulate import simulate
    from ettcli.uncertainty.distributions import input_model

    case = load_case(p)
    system = build_system(case)
    d = input_model(case.model.uncertainty, ["x", "v"], "u").sample(np.random.default_rng(9), 16)[1]
    vals, hit = simulate(system, system.problem, d)
    v = vals[:, system.problem.outputs.index("v")]
    assert hit.all() and np.mean(np.abs(v - 0.5) < 0.1) == res["kept_monitor"]["success"]


def test_an_interrupted_closed_loop_run_resumes_to_the_same_weights(write_case, tmp_path, monkeypatch):
    from ettcli.training.train import train

    p = write_case(_controlled_case(epochs=6, checkpoint_every=2, closed_loop={"monitor": {
        "flights": 4, "seed": 9, "every": 3, "success": "abs(v - 0.5) < 0.1"}}))
    ref = train(load_case(p), force=True)
    with h5py.File(tmp_path / "u.h5") as f:
        ref_w = [f[k][()] for k in sorted(f)]
    restore = interrupt_adam(monkeypatch, 5)  # during step 5, after the step-4 checkpoint
    with pytest.raises(KeyboardInterrupt):
        train(load_case(p), force=True)
    restore()
    res = train(load_case(p), force=True, resume=True)
    with h5py.File(tmp_path / "u.h5") as f:
        for a, b in zip(ref_w, [f[k][()] for k in sorted(f)]):
            np.testing.assert_array_equal(a, b)  # bit for bit
    assert res["monitor"] == ref["monitor"] and res["kept_step"] == ref["kept_step"]
    assert not (tmp_path / "u.h5.ckpt.pt").exists()


# --------------------------------------------------------------------------- bad inputs
def _bad(write_case, tmp_path, case, words):
    p = write_case(case)
    assert_bad_input(["train", p, "-q"], 2, words, outputs=[tmp_path / "u.h5"])


@pytest.mark.parametrize("change, words", [
    ({"closed_loop": {"terminal": "(w - 0.5)**2"}}, ["training.closed_loop.terminal", "'w'", "output"]),
    ({"closed_loop": {"monitor": {"flights": 4, "seed": 1, "every": 2, "success": "x < q"}}},
     ["training.closed_loop.monitor.success", "'q'"]),
    ({"closed_loop": {"anchor": {"weight": 1.0, "scale": 0.1}}}, ["training.closed_loop.anchor", "init_weights"]),
    ({"closed_loop": {"stpe": 0.1}}, ["training.closed_loop", "stpe", "step"]),
    ({"closed_loop": {"step": -0.1}}, ["training.closed_loop.step", "-0.1"]),
    ({"closed_loop": {"init_weights": "missing.h5"}}, ["training.closed_loop.init_weights", "missing.h5"]),
    ({"closed_loop": {"running": "u[0]**2 + nope"}}, ["training.closed_loop.running", "nope"]),
    ({"validation_fraction": 0.2}, ["training.validation_fraction", "closed_loop", "monitor"]),
    ({"gradient": "adjoint"}, ["training.gradient", "trajectory-mode"]),
    ({"data": {"file": "d.h5"}}, ["training", "remove 'data'"]),
    ({"closed_loop": {"monitor": {"flights": 4, "seed": 1, "every": 2, "success": "v - 0.5"}}},
     ["training.closed_loop.monitor.success", "not a condition"]),
    ({"closed_loop": {"stop": "v - 3"}}, ["training.closed_loop.stop", "not a condition"]),
    ({"closed_loop": {"running": "u[1]**2"}}, ["networks.u", "u[1]", "out of range"]),
    ({"closed_loop": {"step": 20.0}}, ["training.closed_loop.step", "20", "not shorter"]),
    ({"closed_loop": {"terminal": "sqrt(v - 1.5)"}}, ["training.closed_loop.terminal", "NaN or inf"]),
    ({"closed_loop": {"curvature": {"weight": 1.0, "offset": 0.5, "outputs": {"w": 0.1}}}},
     ["training.closed_loop.curvature.outputs.w", "'w'", "not an output"]),
    ({"closed_loop": {"curvature": {"weight": 0.0, "offset": 0.5, "outputs": {"v": 0.1}}}},
     ["training.closed_loop.curvature.weight", "0"]),
    ({"closed_loop": {"curvature": {"weight": 1.0, "offset": 0.5, "outputs": {"v": -0.1}}}},
     ["training.closed_loop.curvature.outputs.v", "-0.1"]),
    ({"closed_loop": {"curvature": {"weight": 1.0, "offset": 0.5, "outputs": {}}}},
     ["training.closed_loop.curvature.outputs"]),
    ({"closed_loop": {"curvature": {"weight": 1.0, "offset": 0.5}}}, ["training.closed_loop.curvature", "outputs"]),
])
def test_bad_closed_loop_blocks_are_one_line_errors(write_case, tmp_path, change, words):
    _bad(write_case, tmp_path, _controlled_case(**change), words)


def test_a_cloning_block_with_closed_loop_keys_and_cases_without_a_torch_form_are_refused(write_case, tmp_path):
    case = _controlled_case()
    case["training"] = {"mode": "cloning", "data": {"file": "d.h5"}, "closed_loop": {"step": 0.1, "terminal": "v"}}
    _bad(write_case, tmp_path, case, ["training", "'closed_loop'", "mode: closed_loop"])
    case = _controlled_case()
    del case["uncertainty"]
    _bad(write_case, tmp_path, case, ["uncertainty", "starts"])
    case = _controlled_case()
    case["event"] = {"time": -1.0}
    _bad(write_case, tmp_path, case, ["event.time", "-1", "not after t0"])
    case = _controlled_case()
    case["event"] = {"time": 2.0}
    case["training"]["closed_loop"]["lost"] = {"penalty": 10.0, "scale": 0.5}
    _bad(write_case, tmp_path, case, ["training.closed_loop.lost.scale", "fixed time"])
    case = _controlled_case(init_scale=0.5)
    case["training"]["closed_loop"]["init_weights"] = "start.h5"
    _bad(write_case, tmp_path, case, ["training.init_scale", "init_weights"])
    case = _controlled_case()
    case["dynamics"]["v"] = "-x"  # the network is in no equation: its weights cannot change the outcome
    _bad(write_case, tmp_path, case, ["training.network", "not in the dynamics"])


def test_init_weights_from_the_command_line(write_case, tmp_path):
    """``--init-weights`` replaces closed_loop.init_weights (the network trained from, with its
    SHA-256 in the outputs); refused in another mode and for a missing file, before any work."""
    import json

    from cli_harness import run
    from ettcli.model.networks import file_sha256, save_weights, siren_init

    data = _controlled_case(epochs=2, closed_loop={"monitor": {"flights": 4, "seed": 9, "every": 2,
                                                               "success": "abs(v - 0.5) < 0.1"}})
    del data["training"]["init_scale"]  # the start comes from the command line
    p = write_case(data)
    spec = load_case(p).model.networks["u"]
    start = tmp_path / "start.h5"
    save_weights(start, siren_init(spec, np.random.default_rng(4)))
    assert_bad_input(["train", p, "-q", "--init-weights", tmp_path / "nope.h5"], 2, ["--init-weights", "nope.h5"],
                     outputs=[tmp_path / "u.h5"])
    (tmp_path / "notes.h5").write_text("not HDF5")
    assert_bad_input(["train", p, "-q", "--init-weights", tmp_path / "notes.h5"], 2, ["--init-weights", "notes.h5"],
                     outputs=[tmp_path / "u.h5"])
    r = run("train", p, "-q", "--json", "--init-weights", start)
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["init_weights_sha256"] == file_sha256(start) and res["monitor"][0]["step"] == 0
    cloning = _controlled_case()
    cloning["training"] = {"mode": "cloning", "data": {"file": "d.h5"}}
    assert_bad_input(["train", write_case(cloning, "clone.yaml"), "-q", "--init-weights", start], 2,
                     ["--init-weights", "cloning mode"])


def test_monitor_stop_events_stop_the_monitor_flights(write_case):
    """closed_loop.monitor.stop_events: a monitor flight stops where one crosses zero and is lost
    (every cart passes x = 0.5 before the event at x = 1: all 16 stopped); a name that is not a
    state or parameter is refused before any work."""
    import json

    from cli_harness import run

    p = write_case(_controlled_case(epochs=1, closed_loop={"monitor": {"flights": 16, "seed": 9, "every": 1,
                                                                       "success": "abs(v - 0.5) < 0.1",
                                                                       "stop_events": ["x - 0.5"]}}))
    r = run("train", p, "-q", "--json")
    assert r.exit_code == 0, r.output
    assert [m["missed"] for m in json.loads(r.stdout)["monitor"]] == [16, 16]
    data = _controlled_case(closed_loop={"monitor": {"flights": 4, "seed": 9, "every": 1,
                                                     "success": "abs(v - 0.5) < 0.1", "stop_events": ["w"]}})
    assert_bad_input(["train", write_case(data, "bad.yaml"), "-q", "--force"], 2,
                     ["training.closed_loop.monitor.stop_events[0]", "'w'", "not a state or parameter"])


# --------------------------------------------------------------------------- the curvature penalty
def test_displaced_triplets_are_symmetric_offset_steps_that_leave_fixed_variables_alone():
    from ettcli.training.closed_loop import displaced_triplets

    rng = np.random.default_rng(0)
    d = rng.uniform(-1, 1, (500, 3))
    sigma = np.array([0.2, 0.0, 3.0])
    t = displaced_triplets(np.random.default_rng(1), d, sigma, 0.7)
    c, p, m = t[:500], t[500:1000], t[1000:]
    np.testing.assert_array_equal(c, d)
    np.testing.assert_allclose(p + m, 2 * d, rtol=0, atol=1e-15)
    step = (p - d)[:, [0, 2]] / sigma[[0, 2]]
    np.testing.assert_allclose(np.linalg.norm(step, axis=1), 0.7, rtol=1e-14)  # offset standard deviations
    np.testing.assert_array_equal(p[:, 1], d[:, 1])  # sigma 0: not displaced
    # directions uniform on the circle of the free variables: the mean of u is 0 and of u u^T is I/2
    # (500 draws: standard errors 0.03 and 0.016)
    u = step / 0.7
    assert np.all(np.abs(u.mean(0)) < 0.15) and abs(np.mean(u[:, 0] ** 2) - 0.5) < 0.08


def test_the_curvature_penalty_is_the_second_difference_of_a_quadratic_in_closed_form():
    """f(d) = a d0^2 + b d0 d2 + linear: its second difference along a step s is exactly
    2 (a s0^2 + b s0 s2), whatever d; linear terms and constants drop out."""
    from ettcli.training.closed_loop import curvature_penalty, displaced_triplets

    a, b, scale = 0.3, -1.2, 0.05
    d = np.random.default_rng(2).normal(size=(64, 3))
    t = displaced_triplets(np.random.default_rng(3), d, np.array([1.0, 0.5, 2.0]), 0.4)
    f = a * t[:, 0] ** 2 + b * t[:, 0] * t[:, 2] + 3 * t[:, 1] - 7.0
    s = t[64:128] - d
    expected = (2 * (a * s[:, 0] ** 2 + b * s[:, 0] * s[:, 2]) / scale) ** 2
    reached = torch.ones(192, dtype=torch.bool)
    pen, k = curvature_penalty({"f": torch.tensor(f)}, {"f": scale}, reached, 64)
    assert k == 64
    np.testing.assert_allclose(float(pen), expected.mean(), rtol=1e-9)  # rounding of differences of O(1) values
    # a triplet with a flight short of the event counts 0 (its flights are lost flights), and NaN there stays out
    reached[64 + 5] = False
    f2 = f.copy()
    f2[64 + 5] = np.nan
    pen, k = curvature_penalty({"f": torch.tensor(f2)}, {"f": scale}, reached, 64)
    assert k == 63
    np.testing.assert_allclose(float(pen), np.delete(expected, 5).sum() / 64, rtol=1e-9)


def test_the_curvature_penalty_makes_the_closed_loops_outcome_straighter(write_case, tmp_path):
    """The cart trained 40 steps with and without a strong curvature penalty on its arrival
    speed, same seed: the second differences of that speed along random steps of one standard
    deviation, flown by heyoka from 200 independent starts, are several times smaller with it
    (measured 4.9x: 0.0070 against 0.0014), and it costs accuracy (rms speed error 0.07 -> 0.19)."""
    from ettcli.montecarlo.simulate import simulate
    from ettcli.training.closed_loop import displaced_triplets
    from ettcli.training.train import train
    from ettcli.uncertainty.distributions import input_model

    def trained(name, **cl):
        case = _controlled_case(epochs=40, closed_loop=cl)
        del case["training"]["closed_loop"]["monitor"]
        case["networks"]["u"]["weights"] = f"{name}.h5"
        p = write_case(case, f"{name}.yaml")
        res = train(load_case(p), force=True)
        c = load_case(p)
        system = build_system(c)
        m = input_model(c.model.uncertainty, ["x", "v"], "u")
        t = displaced_triplets(np.random.default_rng(4), m.sample(np.random.default_rng(3), 200)[1], m.scales(), 1.0)
        vals, hit = simulate(system, system.problem, t)
        assert hit.all()
        v = vals[:, system.problem.outputs.index("v")]
        return res, np.sqrt(np.mean((v[200:400] + v[400:] - 2 * v[:200]) ** 2))

    plain_res, plain = trained("plain")
    res, curved = trained("curved", curvature={"weight": 100.0, "offset": 1.0, "outputs": {"v": 0.01}})
    assert "final_curvature_penalty" not in plain_res and res["flights_per_step"] == 3 * 16
    assert curved < plain / 3, (curved, plain)
    assert np.isfinite(res["final_curvature_penalty"]) and res["final_curvature_penalty"] > 0
