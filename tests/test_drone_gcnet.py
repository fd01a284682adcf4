"""The drone-racing G&CNET (cases/drone_racing/weights/gcnet.h5) and the ETTs of its gate crossing.

* the network (cloned, DAgger, then refined in closed loop) passes the gate from held-out initial states (fast: 40 flights of the
  full closed loop, heyoka, from starts in the ETT box drawn with a seed no training used);
* its command error on held-out energy-optimal trajectories (fast: 4 solved by collocation);
* the ETT map of the 16-state closed loop against direct integration of displaced initial
  states: the error shrinks like s^(k+1) (order 2 fast; order 4 slow);
* the gate probability from the map against an independent Monte Carlo (slow).
"""

import sys

import heyoka as hy
import numpy as np
import pytest

from conftest import CASES
from ettcli import build_system, expand, load_case

DRONE = CASES / "drone_racing"
sys.path.insert(0, str(DRONE))

from closed_loop import fly, held_out_starts, summary, validation_error  # noqa: E402


@pytest.fixture(scope="module")
def gate():
    case = load_case(DRONE / "gate.yaml")
    return case, build_system(case)


def test_the_gcnet_passes_the_gate_from_held_out_starts(gate):
    case, system = gate
    res = fly(system, held_out_starts(system.x0, 40, 8), float(case.model.event.t_max), tol=1e-10)
    s = summary(res)
    # the README's figures (500 flights, seed 8, by `make drone`): all 500 cross the plane, all
    # within 10 cm, median 3.4 mm, 90% within 6.6 mm, max 1.4 cm; these 40 (the first 40 of
    # those 500) measured median 3.6 mm, 90% 6.9 mm, max 1.3 cm: the bounds leave a 40-flight
    # sample of that distribution room (~1.5x) and fail for the DAgger network before the
    # closed-loop refinement (weights/gcnet_dagger.h5: median 9.6 cm on these 40)
    assert s["missed_plane"] == 0, s
    assert s["within_10cm"] == 1.0, s
    assert s["median_distance_m"] < 0.006, s
    assert s["q90_distance_m"] < 0.010, s
    assert s["max_distance_m"] < 0.025, s
    # the crossing velocity the optimal trajectories were solved for, (2, 0, 0) m/s: median
    # error 0.033 m/s over the 500 (0.45 m/s before the refinement)
    assert s["median_velocity_error"] < 0.06, s


def test_the_gcnet_commands_match_held_out_optimal_trajectories(gate, tmp_path):
    from ettcli.generators.collocation import generate

    case, system = gate
    ocp = load_case(DRONE / "case.yaml")
    generate(ocp, tmp_path / "heldout.h5", trajectories=4, seed=99)  # a seed no training data used
    e = validation_error(case, system, tmp_path / "heldout.h5")
    assert e["validation_trajectories"] == 4
    # the README's held-out rms is 0.0077 (100 trajectories, seed 99) against a command std of
    # 0.043; 4 trajectories scatter about it
    assert e["validation_rms"] < 0.012, e


def direct(system, case, deviations):
    """(y, z, vx, vy, vz, t) at the gate crossing of each displaced start, by heyoka directly."""
    ix = system.state_names.index("x")
    ta = hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values, tol=1e-15, compact_mode=True,
                            t_events=[hy.t_event(system.state_vars[ix], direction=hy.event_direction.positive)])
    names = list(case.model.expansion.variables)
    out = []
    for d in deviations:
        x0 = system.x0.copy()
        for j, n in enumerate(names):
            x0[system.state_names.index(n)] += d[j]
        ta.state[:] = x0
        ta.time = 0.0
        ta.reset_cooldowns()
        assert int(ta.propagate_until(case.model.event.t_max)[0]) == -1
        out.append([ta.time if o == "t" else ta.state[system.state_names.index(o)] for o in case.model.outputs])
    return np.array(out)


def _slope(order, scales):
    case = load_case(DRONE / "gate.yaml")
    case.model.expansion.order = order
    system = build_system(case)
    m = expand(system)
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(4, 6)) * np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])  # shaped like the ETT box
    errors = [np.abs(m.evaluate(dirs * s) - direct(system, case, dirs * s)).max() for s in scales]
    return np.polyfit(np.log(scales), np.log(errors), 1)[0], errors


def test_the_gate_map_error_shrinks_like_s_cubed_at_order_2():
    p, errors = _slope(2, np.array([4e-3, 2e-3, 1e-3, 5e-4]))
    # the leading neglected term is O(s^3); the next bends the fit by a few tenths
    assert 3 - 0.35 <= p <= 3 + 0.6, (p, errors)


@pytest.mark.slow
def test_the_gate_map_error_shrinks_like_s_to_the_5_at_order_4():
    p, errors = _slope(4, np.array([2e-2, 1e-2, 5e-3, 2.5e-3]))
    assert 5 - 0.35 <= p <= 5 + 0.6, (p, errors)


@pytest.mark.slow
def test_the_gate_probability_from_the_map_agrees_with_an_independent_monte_carlo():
    """On the box where the single order-4 map holds (box_10pct.yaml: 10% of the issue's box;
    over the full box the single map diverges and the piecewise map gives the probabilities):
    P(distance to the gate centre < 2.34 mm, about the median) from the polynomial against
    3,000 closed-loop flights of the full system, independent samples (their own seed and draw)."""
    import yaml

    from ettcli import probabilities

    case = load_case(DRONE / "gate.yaml")
    system = build_system(case)
    m = expand(system)
    box = yaml.safe_load((DRONE / "box_10pct.yaml").read_text())
    cond = "sqrt(y**2 + z**2) < 0.00234"
    p_map = probabilities(m, [cond], box, samples=400_000, seed=1)[0]
    hw = np.array([box[v]["half_width"] for v in ("x", "y", "z", "vx", "vy", "vz")])
    rng = np.random.default_rng(2024)
    n = 3000
    X0 = np.tile(system.x0, (n, 1))
    X0[:, :6] += rng.uniform(-1.0, 1.0, (n, 6)) * hw
    res = fly(system, X0, float(case.model.event.t_max), tol=1e-12)
    assert np.all(np.isfinite(res[:, 0]))  # every flight of the small box crosses the plane
    hits = np.hypot(res[:, 1], res[:, 2]) < 0.00234
    p_mc = hits.mean()
    se = np.sqrt(p_mc * (1 - p_mc) / n + p_map["p"] * (1 - p_map["p"]) / p_map["samples"])
    # both are estimates of one number (the map's truncation error on y, z is ~1e-6 m by its
    # trust figure, against a 0.9 mm spread of the distance: far below the MC's se ~ 0.009)
    assert abs(p_map["p"] - p_mc) < 3 * se, (p_map, p_mc, se)
    assert 0.2 < p_mc < 0.8  # a probability that tests something


def test_the_refinements_torch_closed_loop_is_the_case_model(gate):
    """finetune.py trains on a torch closed loop written from the equations: its right-hand side
    equals the independent numpy model (tests/drone_reference.py, with the network's commands)
    at random states, and its RK4 flights (dt 0.02 s, the crossing interpolated inside the step)
    cross the gate where heyoka's do, to within 1e-4 m and 1e-4 s (measured 2.8e-5 m, 3.0e-5 s:
    the crossing's linear interpolation, O(dt^2); 8.9e-6 m at dt 0.01)."""
    import torch

    import drone_reference as R
    from finetune import make_rhs, rollout

    from ettcli.model.networks import load_weights
    from ettcli.training.torchnet import TorchNetwork

    case, system = gate
    spec = case.model.networks["N"]
    net = TorchNetwork(spec, load_weights(spec, DRONE / "weights" / "gcnet.h5", "weights"))
    rhs = make_rhs(dict(zip(system.par_names, map(float, system.par_values))), net)
    rng = np.random.default_rng(0)
    S = np.tile(system.x0, (20, 1))
    S[:, :6] += rng.uniform(-1, 1, (20, 6))
    S[:, 6:12] += rng.uniform(-0.3, 0.3, (20, 6))
    S[:, 12:] += rng.uniform(-400, 400, (20, 4))
    with torch.no_grad():
        d, u = rhs(torch.tensor(S))
    ref = np.array([R.rhs(s, c) for s, c in zip(S, u.numpy())])
    assert np.max(np.abs(d.numpy() - ref) / np.abs(ref).max(axis=0)) < 1e-12
    X0 = held_out_starts(system.x0, 8, 123)
    direct = fly(system, X0, float(case.model.event.t_max), tol=1e-13)
    with torch.no_grad():
        cs, ct, _, _, crossed, _ = rollout(rhs, torch.tensor(X0), 0.02, float(case.model.event.t_max))
    assert bool(crossed.all())
    assert np.abs(cs.numpy()[:, 1:3] - direct[:, 1:3]).max() < 1e-4
    assert np.abs(ct.numpy() - direct[:, 16]).max() < 1e-4


def test_the_refinement_script_runs_and_writes_weights_ett_reads(tmp_path, monkeypatch):
    """finetune.py end to end, one step of 4 flights (DRONE_FINETUNE=1 make drone runs 250 of
    128): it refuses an existing output without --force, writes a weights file that carries the
    normalisation attributes ett checks on load, and its step-0 monitor figures are the DAgger
    network's (the network it starts from)."""
    import json

    import finetune

    from ettcli.model.networks import load_weights

    out, log = tmp_path / "w.h5", tmp_path / "log.json"
    out.write_bytes(b"")
    args = ["finetune.py", "--init-weights", str(DRONE / "weights" / "gcnet_dagger.h5"), "--out", str(out),
            "--log", str(log), "--steps", "1", "--batch", "4", "--check", "1"]
    monkeypatch.setattr(sys, "argv", args)
    with pytest.raises(BaseException) as e:  # the refusal comes before any work
        finetune.main()
    assert "exists" in str(e.value) and "force" in str(e.value)
    monkeypatch.setattr(sys, "argv", [*args, "--force"])
    finetune.main()
    case = load_case(DRONE / "gate.yaml")
    layers = load_weights(case.model.networks["N"], out, "weights")  # attributes checked on load
    assert len(layers) == 4
    # provenance without this machine's paths (the committed weights' too)
    import h5py

    for f in (out, DRONE / "weights" / "gcnet.h5"):
        with h5py.File(f, "r") as h:
            recorded = json.loads(h.attrs["args"])
        assert recorded["case"] == "cases/drone_racing/gate.yaml", recorded
        assert recorded["init_weights"] == "cases/drone_racing/weights/gcnet_dagger.h5", recorded
        assert "out" not in recorded and "log" not in recorded
    rows = json.loads(log.read_text())
    assert rows[0]["step"] == 0 and rows[1]["step"] == 1 and np.isfinite(rows[1]["loss"])
    # the DAgger network's figures on the monitor flights (seed 7; README: 64% within 10 cm)
    assert abs(rows[0]["monitor"]["within_10cm"] - 0.64) < 1e-12
