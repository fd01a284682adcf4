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
    # within 10 cm, median 14.1 mm, 90% within 17.0 mm, max 23.8 mm; these 40 (the first 40 of
    # those 500) measured median 14.4 mm, 90% 16.7 mm, max 17.3 mm: the bounds leave a 40-flight
    # sample of that distribution room (~1.2x on the median, 1.3x on the 90%, 2x the 500's max)
    # and fail for the DAgger network (weights/gcnet_dagger.h5: 70% of these 40 within 10 cm)
    # and for the closed-loop stage's before its smoothing (weights/gcnet_gate.h5: 90% 26.0 mm,
    # max 7.4 cm, crossing-velocity error 0.128 m/s on these 40)
    assert s["missed_plane"] == 0, s
    assert s["within_10cm"] == 1.0, s
    assert s["median_distance_m"] < 0.017, s
    assert s["q90_distance_m"] < 0.022, s
    assert s["max_distance_m"] < 0.05, s
    # the crossing velocity the optimal trajectories were solved for, (2, 0, 0) m/s: median
    # error 0.0257 m/s over the 500 and 0.0269 m/s over these 40
    assert s["median_velocity_error"] < 0.05, s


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
    # the README's held-out rms is 0.0194 (100 trajectories, seed 99, the chain's labels) against
    # a command std of 0.042; on these 4 (the same every run: seeded) 0.0220 against their std
    # 0.037. The smoothing stage moved the network away from the optimal commands: the
    # closed-loop stage's network measured 0.0091 on the 100
    assert e["validation_rms"] < 0.026, e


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


@pytest.fixture(scope="module")
def gate_map(gate):
    """gate.yaml's order-4 map, expanded once for the probability tests below."""
    return expand(gate[1])


def _map_and_flights(gate, m, box_file, level, n=3000, seed=2024):
    """P(distance to the gate centre < level) from the order-4 map ``m`` (400,000 samples) over
    the uniform box of ``box_file`` (None: the case's, the issue's full box), and the distances
    of ``n`` closed-loop flights of the full system from independent starts (their own seed)."""
    import yaml

    from ettcli import probabilities

    case, system = gate
    box = yaml.safe_load((DRONE / (box_file or "gate.yaml")).read_text())
    box = box["uncertainty"] if box_file is None else box
    p_map = probabilities(m, [f"sqrt(y**2 + z**2) < {level}"], box, samples=400_000, seed=1)[0]
    hw = np.array([box[v]["half_width"] for v in ("x", "y", "z", "vx", "vy", "vz")])
    X0 = np.tile(system.x0, (n, 1))
    X0[:, :6] += np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 6)) * hw
    res = fly(system, X0, float(case.model.event.t_max), tol=1e-12)
    assert np.all(np.isfinite(res[:, 0]))  # every flight crosses the plane
    return p_map, np.hypot(res[:, 1], res[:, 2])


@pytest.mark.slow
@pytest.mark.parametrize("box_file, level", [("box_10pct.yaml", 0.01324), (None, 0.014)])
def test_the_gate_probability_from_the_map_agrees_with_an_independent_monte_carlo(gate, gate_map, box_file, level):
    """P(distance to the gate centre < level, about the median) from the polynomial against
    3,000 closed-loop flights of the full system on independent samples: on 10% of the issue's
    box (box_10pct.yaml), where the map's trust is 1e-5..1.4e-4 of a std, and over the full box,
    where it is 0.12-0.27 for y, z and t (and `make drone`'s 10,000 flights put the map's 0.513
    at 1.9 standard errors from their 0.522: this test's 3 combined standard errors, ~0.027,
    allow that offset; a map as wrong as the closed-loop stage's, 0.04 against 0.11 at 5 mm,
    fails it)."""
    p_map, dist = _map_and_flights(gate, gate_map, box_file, level)
    n = len(dist)
    p_mc = float(np.mean(dist < level))
    se = np.sqrt(p_mc * (1 - p_mc) / n + p_map["p"] * (1 - p_map["p"]) / p_map["samples"])
    assert abs(p_map["p"] - p_mc) < 3 * se, (p_map, p_mc, se)
    assert 0.2 < p_mc < 0.8  # a probability that tests something


@pytest.mark.slow
def test_the_full_box_gate_probability_at_10_cm_is_confirmed(gate, gate_map):
    """The issue's probability, P(distance < 10 cm) over the full box: the map's and 3,000
    independent closed-loop flights' (make drone: 10,000 of 10,000 within 10 cm, the farthest at
    2.8 cm)."""
    p_map, dist = _map_and_flights(gate, gate_map, None, 0.1, seed=2025)
    assert np.all(dist < 0.1) and dist.max() < 0.05, dist.max()
    assert p_map["p"] > 1 - 1e-4, p_map  # the map's own 400,000 samples: none beyond 10 cm expected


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


def test_ett_train_smooths_the_closed_loop_network_with_the_curvature_penalty(tmp_path):
    """smooth.yaml's training block (closed_loop with curvature, from weights/gcnet_gate.h5) end
    to end through `ett train gate.yaml --training smooth.yaml`, one of its 300 steps (43 starts
    and their two displaced copies each, 129 flights):
    it writes a weights file ett reads, its summary has the step's curvature penalty, and a
    second run gives the same weights bit for bit (the stage is seeded)."""
    import json

    import h5py

    from cli_harness import run
    from ettcli.model.networks import file_sha256, load_weights

    outs = []
    for i in range(2):
        w = tmp_path / f"w{i}.h5"
        r = run("train", DRONE / "gate.yaml", "--training", DRONE / "smooth.yaml", "--epochs", "1", "-o", w, "-q",
                "--json")
        assert r.exit_code == 0, r.output
        outs.append((json.loads(r.stdout), w))
    res = outs[0][0]
    assert res["flights_per_step"] == 3 * 43 and res["kept_step"] == 1 and res["monitor"] == []
    assert res["init_weights_sha256"] == file_sha256(DRONE / "weights" / "gcnet_gate.h5")
    assert np.isfinite(res["final_curvature_penalty"]) and res["final_curvature_penalty"] > 0
    case = load_case(DRONE / "gate.yaml")
    assert len(load_weights(case.model.networks["N"], outs[0][1], "weights")) == 4
    with h5py.File(outs[0][1]) as a, h5py.File(outs[1][1]) as b:
        assert a.attrs["trained_by"] == "ett train (closed_loop)"
        for k in a:
            np.testing.assert_array_equal(a[k][()], b[k][()])
