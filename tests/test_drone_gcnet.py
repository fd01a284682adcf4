"""The drone-racing G&CNET (cases/drone_racing/weights/gcnet.h5) and the ETTs of its gate crossing.

* the network (cloned, DAgger, then trained in closed loop by ett train) passes the gate from held-out initial states (fast: 40 flights of the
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
    # within 10 cm, median 12.3 mm, 90% within 24.1 mm, max 7.4 cm; these 40 (the first 40 of
    # those 500) measured median 11.3 mm, 90% 26.0 mm, max 7.4 cm: the bounds leave a 40-flight
    # sample of that distribution room (~1.5x on the median and 90%; the max is the 500's own)
    # and fail for the DAgger network before the closed-loop training (weights/gcnet_dagger.h5:
    # 70% of these 40 within 10 cm)
    assert s["missed_plane"] == 0, s
    assert s["within_10cm"] == 1.0, s
    assert s["median_distance_m"] < 0.017, s
    assert s["q90_distance_m"] < 0.040, s
    assert s["max_distance_m"] < 0.1, s
    # the crossing velocity the optimal trajectories were solved for, (2, 0, 0) m/s: median
    # error 0.108 m/s over the 500 and 0.128 m/s over these 40 (the DAgger network: 0.44 m/s over these 40, 0.42 over the 500)
    assert s["median_velocity_error"] < 0.19, s


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    """4 energy-optimal trajectories of case.yaml from a seed no training data used."""
    from ettcli.generators.collocation import generate

    path = tmp_path_factory.mktemp("heldout") / "heldout.h5"
    generate(load_case(DRONE / "case.yaml"), path, trajectories=4, seed=99)
    return path


def test_the_gcnet_commands_match_held_out_optimal_trajectories(gate, heldout):
    case, system = gate
    e = validation_error(case, system, heldout)
    assert e["validation_trajectories"] == 4
    # the README's held-out rms is 0.0091 (100 trajectories, seed 99, the chain's labels) against
    # a command std of 0.042; 4 trajectories scatter about it
    assert e["validation_rms"] < 0.012, e


def test_yaw_branches_counts_the_final_yaw_of_every_trajectory(heldout):
    """cases/drone_racing/yaw_branches.py (the README's yaw branches) against the file's flat
    arrays (the last node of each trajectory index), not its per-trajectory groups."""
    import importlib.util
    import json

    import h5py

    spec = importlib.util.spec_from_file_location("yaw_branches", DRONE / "yaw_branches.py")
    yb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(yb)
    with h5py.File(heldout) as f:
        X, traj, names = f["inputs"][()], f["trajectory"][()], json.loads(f.attrs["states"])
    last = np.r_[np.nonzero(np.diff(traj))[0], len(traj) - 1]
    first = np.r_[0, last[:-1] + 1]
    psi = np.degrees(X[last, names.index("psi")])
    for side in (0.0, 60.0):
        b = yb.final_yaw_branches(heldout, side_deg=side)
        assert b["trajectories"] == 4 == len(last)
        assert (b["below"], b["between"], b["above"]) == (int(np.sum(psi < -side)), int(np.sum(np.abs(psi) <= side)),
                                                          int(np.sum(psi > side))), (b, psi)
        for key, sel in (("below", psi < -side), ("above", psi > side)):
            if sel.any():
                np.testing.assert_allclose(b[f"mean_start_{key}"], X[first][sel, :6].mean(axis=0), rtol=1e-14)
            else:
                assert b[f"mean_start_{key}"] is None
    assert b["above"] + b["below"] > 0  # these 4 (seed 99) all end yawed +83..+88 deg: the means are checked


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


def test_a_sub_box_map_expanded_off_centre_converges_with_slope_3_at_order_2():
    """cases/drone_racing/sub_box_errors.py (the README's sub-box measurements) expands at a
    sub-box's centre, away from the case's nominal start, and compares with direct integration
    from the case's own nominal: its errors must be the map's truncation (order 2: corner
    error ~ h^3), not an offset between the two frames (which would not shrink)."""
    import importlib.util

    import ettcli

    spec = importlib.util.spec_from_file_location("sub_box_errors", DRONE / "sub_box_errors.py")
    sbe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sbe)
    problem = ettcli.load_problem(DRONE / "gate.yaml")
    cache = ettcli.IntegratorCache(enabled=False)
    big, small = (sbe.sub_box_errors(problem, 0.3, h, 2, cache) for h in (0.02, 0.01))
    ratio = big["corner_max_m"] / small["corner_max_m"]
    # 2^3 = 8 for the leading neglected term; the next order moves it by ~10% at these sizes
    assert 6.0 < ratio < 10.5, (big, small)
    assert small["corner_max_m"] < 1e-5, small  # 1% of the box: microns (an offset would be cm)
    # its attitude column against heyoka's own dense grid (every 1 ms, not closed_loop.py's
    # loop of propagate_until calls) over the same 64 corner flights: the largest |roll| and
    # |pitch| agree to the 0.01 s sampling's resolution (the angles move < 1 deg per 0.01 s)
    import itertools

    system = problem.system
    names = system.state_names
    gate_plane = hy.t_event(system.state_vars[names.index("x")] - hy.par[system.par_names.index("gx")],
                            direction=hy.event_direction.positive)
    ta = hy.taylor_adaptive(system.ode, problem.x0, pars=system.par_values, tol=1e-10, t_events=[gate_plane])
    c, h = 0.3 * sbe.BOX, 0.01 * sbe.BOX
    roll = pitch = 0.0
    for sgn in itertools.product((-1.0, 1.0), repeat=6):
        ta.state[:] = problem.x0
        for j, name in enumerate(problem.variables):
            ta.state[names.index(name)] += c[j] + sgn[j] * h[j]
        ta.time = 0.0
        ta.reset_cooldowns()
        res = ta.propagate_until(float(problem.event.t_max), c_output=True)
        assert int(res[0]) == -1  # crossed the gate plane
        states = res[4](np.arange(0.0, ta.time, 1e-3))
        roll = max(roll, float(np.degrees(np.abs(states[:, names.index("phi")]).max())))
        pitch = max(pitch, float(np.degrees(np.abs(states[:, names.index("theta")]).max())))
    assert abs(small["max_roll_deg"] - roll) < 1.0 and abs(small["max_pitch_deg"] - pitch) < 1.0, (small, roll, pitch)
    assert 1.0 < pitch < 80.0, pitch  # the flights pitch to accelerate, and none tumbles
    # its --scan line (centre + s h signs) against ettcli.simulate's flights of the same starts
    signs = np.array([1, -1, 1, 1, -1, -1])
    line = sbe.scan(problem, 0.3, 0.01, signs, n=3)
    truth, hit = ettcli.simulate(problem, np.array([c + q["s"] * h * signs for q in line]), cache=cache)
    assert hit.all()
    iy, iz, it = (problem.outputs.index(o) for o in ("y", "z", "t"))
    got = np.array([[q["y"], q["z"], q["t"]] for q in line])
    np.testing.assert_allclose(got, truth[:, [iy, iz, it]], rtol=0, atol=1e-8)  # heyoka at 1e-14 both
    assert max(q["tolerance_difference"] for q in line) < 1e-8


@pytest.mark.slow
def test_the_gate_map_error_shrinks_like_s_to_the_5_at_order_4():
    p, errors = _slope(4, np.array([2e-2, 1e-2, 5e-3, 2.5e-3]))
    assert 5 - 0.35 <= p <= 5 + 0.6, (p, errors)


@pytest.mark.slow
def test_the_gate_probability_from_the_map_agrees_with_an_independent_monte_carlo():
    """On the box where the single order-4 map holds (box_10pct.yaml: 10% of the issue's box;
    over the full box the single map diverges and the Monte Carlo gives the probabilities):
    P(distance to the gate centre < 14.4 mm, about the median) from the polynomial against
    3,000 closed-loop flights of the full system, independent samples (their own seed and draw)."""
    import yaml

    from ettcli import probabilities

    case = load_case(DRONE / "gate.yaml")
    system = build_system(case)
    m = expand(system)
    box = yaml.safe_load((DRONE / "box_10pct.yaml").read_text())
    cond = "sqrt(y**2 + z**2) < 0.0144"
    p_map = probabilities(m, [cond], box, samples=400_000, seed=1)[0]
    hw = np.array([box[v]["half_width"] for v in ("x", "y", "z", "vx", "vy", "vz")])
    rng = np.random.default_rng(2024)
    n = 3000
    X0 = np.tile(system.x0, (n, 1))
    X0[:, :6] += rng.uniform(-1.0, 1.0, (n, 6)) * hw
    res = fly(system, X0, float(case.model.event.t_max), tol=1e-12)
    assert np.all(np.isfinite(res[:, 0]))  # every flight of the small box crosses the plane
    hits = np.hypot(res[:, 1], res[:, 2]) < 0.0144
    p_mc = hits.mean()
    se = np.sqrt(p_mc * (1 - p_mc) / n + p_map["p"] * (1 - p_map["p"]) / p_map["samples"])
    # both are estimates of one number: the map's error on y, z over this box is a few um (rms
    # 3.7e-6 and 2.2e-6 m against `make drone`'s 10,000 flights; the trust estimate 9.6e-6 and
    # 1.1e-6 m) against a 2.4 mm spread (10-90%) of the distance, which moves P by ~1e-3 at most,
    # far below the MC's se ~ 0.009
    assert abs(p_map["p"] - p_mc) < 3 * se, (p_map, p_mc, se)
    assert 0.2 < p_mc < 0.8  # a probability that tests something


def test_ett_train_refines_the_dagger_network_in_closed_loop(tmp_path):
    """gate.yaml's training block (closed_loop, from weights/gcnet_dagger.h5) end to end, one
    step of 4 flights (`ett train gate.yaml` runs 250 of 128): it writes a weights file ett
    reads, with its provenance, and its step-0 monitor figures are the DAgger network's on the
    monitor's starts, flown here by closed_loop.py's own heyoka integration."""
    import json

    import h5py
    import yaml

    from cli_harness import run
    from ettcli.model.networks import file_sha256, load_weights
    from ettcli.uncertainty.distributions import input_model

    data = yaml.safe_load((DRONE / "gate.yaml").read_text())
    data["training"]["batch_size"] = 4
    data["training"]["closed_loop"]["monitor"].update(flights=12, every=1)
    data["training"]["closed_loop"]["init_weights"] = str(DRONE / "weights" / "gcnet_dagger.h5")
    data["networks"]["N"]["weights"] = str(tmp_path / "w.h5")
    p = tmp_path / "gate.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    r = run("train", p, "--epochs", "1", "-q", "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["rhs_agreement"] < 1e-13  # torch against heyoka at the states flown (measured 9.2e-15 in the committed network's training)
    assert res["init_weights_sha256"] == file_sha256(DRONE / "weights" / "gcnet_dagger.h5")
    case = load_case(p)
    assert len(load_weights(case.model.networks["N"], tmp_path / "w.h5", "weights")) == 4
    with h5py.File(tmp_path / "w.h5") as f:
        assert f.attrs["trained_by"] == "ett train (closed_loop)" and int(f.attrs["epochs"]) == 1
    # the monitor's starts, flown by closed_loop.py (heyoka's t_event, tolerance 1e-12)
    d = input_model(case.model.uncertainty, list(case.model.expansion.variables), "u").sample(
        np.random.default_rng(7), 12)[1]
    dag = load_case(DRONE / "gate.yaml")
    dag.model.networks["N"].weights = str(DRONE / "weights" / "gcnet_dagger.h5")
    system = build_system(dag)
    X0 = np.tile(system.x0, (12, 1))
    X0[:, :6] += d
    s = summary(fly(system, X0, float(case.model.event.t_max)))
    m0 = res["monitor"][0]
    assert m0["step"] == 0 and m0["missed"] == s["missed_plane"]
    assert abs(m0["success"] - s["within_10cm"]) < 1e-12, (m0, s)
