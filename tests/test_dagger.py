"""DAgger (``ett train``, ``mode: dagger``) and training blocks from a file (``--training``).

On a double integrator closed by a small SIREN (x' = v, v' = N(x, v)), labelled by the
energy-optimal problem to x = 0 at v = 1 (Hermite-Simpson + IPOPT):

* the states a round labels are states the closed loop visited: the test flies the round's
  starts itself (the torch twin of the network in float64 and RK4, not heyoka) and
  finds every labelled start on those flights; each label is the optimal control from it (a
  cold solve of the problem reproduces it) and satisfies ``label_if``;
* a run is reproduced bit for bit; the pairs file holds the base pairs unchanged, the new ones
  by round and trajectory, and its provenance; cloning mode trains on it;
* training on a round's pairs lowers the error on them; ``keep: best`` ends with the network
  of the best monitor score of its stage;
* bad inputs: one line naming the key (in the training file when it came from one), before
  any work.
"""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_bad_input, run

torch = pytest.importorskip("torch")
pytest.importorskip("casadi")

OCP = {
    "name": "di_ocp", "description": "double integrator, energy-optimal to x = 0 at v = 1",
    "state": ["x", "v"], "parameters": {"u": 0.0, "gx": 0.0}, "dynamics": {"x": "v", "v": "u"},
    "initial_state": {"x": -1.0, "v": 0.0},
    "event": {"expression": "x - gx", "direction": "increasing", "t_max": 5.0},
    "expansion": {"variables": ["x", "v"], "order": 2},
    "training": {"mode": "cloning", "data": {"file": "optimal.h5", "generator": {
        "kind": "collocation", "controls": ["u"], "control_bounds": {"u": [-3, 3]},
        "initial": {"x": [-1.3, -0.7], "v": [-0.3, 0.3]}, "final": {"x": 0.0, "v": 1.0},
        "final_time": {"guess": 1.5, "min": 0.3, "max": 5.0}, "time_weight": 0.05, "intervals": 12,
        "trajectories": 30, "seed": 5}}},
}
CLOSED = {
    "name": "di_closed_loop", "description": "double integrator closed by a small SIREN",
    "state": ["x", "v"], "parameters": {"gx": 0.0}, "dynamics": {"x": "v", "v": "N[0]"},
    "networks": {"N": {"inputs": ["x", "v"], "hidden": [8], "outputs": 1, "activation": "sin", "omega0": 1,
                       "input_bounds": [[-1.5, 0.2], [-0.6, 2.0]], "weights": "net.h5"}},
    "initial_state": {"x": -1.0, "v": 0.0},
    "event": {"expression": "x - gx", "direction": "increasing", "t_max": 5.0},
    "expansion": {"variables": ["x", "v"], "order": 2}, "outputs": ["v", "t"],
    "uncertainty": {"x": {"distribution": "uniform", "half_width": 0.3},
                    "v": {"distribution": "uniform", "half_width": 0.3}},
}


def dagger_block(**dagger) -> dict:
    block = {"labels_from": "ocp.yaml", "first_epochs": 200, "first_learning_rate": 1.0e-2, "first_lr_decay": 0.99,
             "flights": 12, "record_every": 0.3, "labels": 10, "label_if": "x < gx - 0.1",
             "stages": [{"rounds": 2}, {"rounds": 1, "seed": 12, "keep": "best"}],
             "monitor": {"flights": 40, "seed": 3, "success": "abs(v - 1) < 0.05"}}
    block.update(dagger)
    block = {k: v for k, v in block.items() if v is not None}  # None: the key left out
    return {"training": {"mode": "dagger", "data": {"file": "optimal.h5"}, "epochs": 30, "batch_size": 64,
                         "learning_rate": 3.0e-3, "lr_decay": 0.97, "seed": 11, "dagger": block}}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A directory with the two cases and the base pairs (30 optimal trajectories)."""
    d = tmp_path_factory.mktemp("dagger")
    (d / "ocp.yaml").write_text(yaml.safe_dump(OCP, sort_keys=False))
    (d / "cl.yaml").write_text(yaml.safe_dump(CLOSED, sort_keys=False))
    r = run("generate", d / "ocp.yaml", "-q")
    assert r.exit_code == 0, r.output
    return d


@pytest.fixture
def work(base, tmp_path):
    """A fresh copy of ``base`` for one test."""
    for p in base.iterdir():
        shutil.copy(p, tmp_path / p.name)
    return tmp_path


def _train(d, block: dict, *extra, name: str = "dagger.yaml"):
    (d / name).write_text(yaml.safe_dump(block, sort_keys=False))
    r = run("train", d / "cl.yaml", "--training", d / name, "-q", "--json", *extra)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def _fly_recorded(layers, starts, every, t_end, substeps: int = 300, stop_v=None):
    """The states recorded every ``every`` as dagger mode records them (until the interval in
    which x crosses 0 upwards, v crosses ``stop_v`` either way, or t_end), by classical RK4 of
    step every / substeps on the torch twin of the network in float64 (heyoka is not used): its
    error, ~(every / substeps)^4 per unit time, is ~1e-12 here."""
    from ettcli.training.torchnet import TorchNetwork

    net = TorchNetwork(load_case_spec(), layers, dtype=torch.float64)

    def f(s):
        with torch.no_grad():
            u = net(torch.tensor(s, dtype=torch.float64)).numpy()[:, 0]
        return np.stack([s[:, 1], u], axis=1)

    s = np.array(starts, dtype=float)
    live = np.ones(len(s), dtype=bool)
    seen = [[] for _ in s]
    t, h = 0.0, every / substeps
    while live.any() and t < t_end:
        for i in np.flatnonzero(live):
            seen[i].append(s[i].copy())
        crossed = np.zeros(len(s), dtype=bool)
        for _ in range(substeps):
            before = s.copy()
            k1 = f(s)
            k2 = f(s + 0.5 * h * k1)
            k3 = f(s + 0.5 * h * k2)
            k4 = f(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            crossed |= (before[:, 0] < 0) & (s[:, 0] >= 0)
            if stop_v is not None:
                crossed |= (before[:, 1] - stop_v) * (s[:, 1] - stop_v) <= 0
        t += every
        live &= ~crossed
    return np.concatenate([np.array(v) for v in seen])


def load_case_spec():
    from ettcli.io.config import NetworkSpec

    return NetworkSpec(**CLOSED["networks"]["N"])


def test_labels_are_optimal_controls_from_states_the_closed_loop_visited(work):
    """One round from a given network: every labelled start lies on the flights of that network
    from the round's starts (flown here by scipy), satisfies label_if, and its label is the
    optimal control from it (a cold solve of the problem gives the same cost and controls)."""
    from ettcli import load_case
    from ettcli.generators.collocation import HermiteSimpson, collocation_spec
    from ettcli.model.networks import file_sha256, load_weights

    first = _train(work, dagger_block(stages=[{"rounds": 1}], monitor=None))  # a network to start from
    shutil.copy(work / "net.h5", work / "start.h5")
    res = _train(work, dagger_block(first_epochs=0, first_learning_rate=None, first_lr_decay=None,
                                    stages=[{"rounds": 1, "seed": 21}], monitor=None),
                 "--force", "--init-weights", work / "start.h5")
    assert res["rounds"][0]["solved"] == 10 and first["kept_rounds"] == [1]
    assert res["init_weights_sha256"] == file_sha256(work / "start.h5")
    layers = load_weights(load_case_spec(), work / "start.h5", "start")
    rng = np.random.default_rng(21)  # the round's first draw: its starts (no initialisation, no first epochs)
    starts = np.tile([-1.0, 0.0], (12, 1))
    starts[:, :] = rng.uniform([-1.3, -0.3], [-0.7, 0.3], (12, 2))
    visited = _fly_recorded(layers, starts, 0.3, 5.0)
    assert len(visited) == res["rounds"][0]["visited"]
    ocp = load_case(work / "ocp.yaml")
    hs = HermiteSimpson(ocp, collocation_spec(ocp))
    with h5py.File(work / "net.h5.pairs.h5") as f:
        X, U, traj, rnd = f["inputs"][()], f["outputs"][()], f["trajectory"][()], f["round"][()]
    new = sorted(set(traj[rnd == 1].tolist()))
    assert len(new) == 10
    for j in new:
        rows = np.flatnonzero(traj == j)
        x0 = X[rows[0]]
        # on a flight: heyoka's states (tolerance 1e-10) and the RK4 ones agree to ~1e-9 at
        # worst (measured 2e-15 on this smooth loop); a state off every flight is >1e-3 away
        assert np.min(np.max(np.abs(visited - x0), axis=1)) < 1e-8
        assert x0[0] < -0.1
        cold = hs.solve(x0, None)
        assert cold.ok
        # IPOPT from the straight-line guess and the chain's warm start reach one optimum: its
        # controls to IPOPT's tolerance (1e-8 on the scaled problem; measured 0 to 6e-9)
        np.testing.assert_allclose(U[rows], cold.u, rtol=0, atol=1e-6)


def test_a_run_is_reproduced_bit_for_bit_with_its_pairs_and_provenance(work, tmp_path_factory):
    """Two runs give the same weights and pairs, bit for bit; the pairs hold the base pairs as
    the base file has them, the new ones by round; the weights name the training file."""
    res = _train(work, dagger_block())
    other = tmp_path_factory.mktemp("again")
    for p in ("ocp.yaml", "cl.yaml", "optimal.h5"):
        shutil.copy(work / p, other / p)
    again = _train(other, dagger_block())
    with h5py.File(work / "net.h5") as a, h5py.File(other / "net.h5") as b:
        for k in a:
            if isinstance(a[k], h5py.Dataset):
                np.testing.assert_array_equal(a[k][()], b[k][()])
        assert a.attrs["trained_by"] == "ett train (dagger)"
        assert a.attrs["training_file"].endswith("dagger.yaml") and len(a.attrs["training_sha256"]) == 64
    with h5py.File(work / "net.h5.pairs.h5") as f, h5py.File(other / "net.h5.pairs.h5") as g, \
            h5py.File(work / "optimal.h5") as base:
        for k in ("inputs", "outputs", "round", "trajectory"):
            np.testing.assert_array_equal(f[k][()], g[k][()])
        n = len(base["inputs"])
        np.testing.assert_array_equal(f["inputs"][:n], base["inputs"][()])
        np.testing.assert_array_equal(f["outputs"][:n], base["outputs"][()])
        rnd = f["round"][()]
        assert (rnd[:n] == 0).all() and sorted(set(rnd[n:].tolist())) == [1, 2, 3]
        for row in (r for r in res["rounds"] if "round" in r):
            assert row["new_pairs"] > 0
        assert json.loads(f.attrs["input_names"]) == ["x", "v"] and f.attrs["base_pairs"] == n
    assert res["pairs"] == again["pairs"] and res["kept_rounds"] == again["kept_rounds"]


def test_training_on_a_round_lowers_its_error_and_keep_best_keeps_the_best_monitored(work):
    """The error on a round's new pairs after training on them is below the logged error before
    (measured 1.7e-3 -> 0.87e-3); keep: best ends with the network of the stage's best monitor score."""
    from ettcli import build_system, load_case
    from ettcli.model.expressions import parse
    from ettcli.model.networks import load_weights
    from ettcli.training.monitor import monitor_outcomes, success_mask
    from ettcli.training.torchnet import TorchNetwork
    from ettcli.uncertainty.distributions import input_model

    res = _train(work, dagger_block())
    layers = load_weights(load_case_spec(), work / "net.h5", "net")
    with h5py.File(work / "net.h5.pairs.h5") as f:
        X, U, rnd = f["inputs"][()], f["outputs"][()], f["round"][()]
    net = TorchNetwork(load_case_spec(), layers, dtype=torch.float32)
    last = [r for r in res["rounds"] if "round" in r][-1]
    sel = rnd == 3
    with torch.no_grad():
        pred = net(torch.tensor(X[sel], dtype=torch.float32))
        after = float(torch.mean((pred - torch.tensor(U[sel], dtype=torch.float32)) ** 2))
    assert after < last["mse_on_new_before"]
    stage2 = [r for r in res["rounds"] if r.get("stage") == 2]
    scores = [r["monitor_before"] for r in stage2 if "round" in r] + [stage2[-1]["monitor_after"]]
    best = max(s["success"] - s["missed"] / s["flights"] for s in scores)
    case = load_case(work / "cl.yaml")
    d = input_model(case.model.uncertainty, ["x", "v"], "u").sample(np.random.default_rng(3), 40)[1]
    cols, hit = monitor_outcomes(build_system(case, weights={"N": layers}), d)
    ok = success_mask(parse("abs(v - 1) < 0.05", "s", logic=True), cols, hit)
    assert float(np.mean(ok)) - np.mean(~hit) == pytest.approx(best, abs=1e-12)


def test_keep_best_ends_with_an_earlier_network_when_the_rounds_make_it_worse(work):
    """A destructive learning rate (3.0) ruins the network in its one round (monitor success 0.875
    -> 0.425): keep: best writes the starting network, bit for bit, with its own loss as
    final_loss (not the discarded one's)."""
    from ettcli.model.networks import load_weights
    from ettcli.training.torchnet import TorchNetwork

    _train(work, dagger_block())  # a good start: 0.875 of the monitor flights succeed
    shutil.copy(work / "net.h5", work / "start.h5")
    block = dagger_block(first_epochs=0, first_learning_rate=None, first_lr_decay=None,
                         stages=[{"rounds": 1, "seed": 4, "keep": "best"}])
    block["training"]["learning_rate"] = 3.0
    res = _train(work, block, "--force", "--init-weights", work / "start.h5")
    assert res["kept_rounds"] == [0]
    start = load_weights(load_case_spec(), work / "start.h5", "start")
    kept = load_weights(load_case_spec(), work / "net.h5", "net")
    for (W0, b0), (W1, b1) in zip(start, kept):
        np.testing.assert_array_equal(W1, W0)
        np.testing.assert_array_equal(b1, b0)
    with h5py.File(work / "net.h5.pairs.h5") as f:
        X, U = f["inputs"][()], f["outputs"][()]
    net = TorchNetwork(load_case_spec(), start, dtype=torch.float32)
    with torch.no_grad():
        mse = float(torch.mean((net(torch.tensor(X, dtype=torch.float32)) - torch.tensor(U, dtype=torch.float32)) ** 2))
    assert res["final_loss"] == mse
    before = res["rounds"][0]["monitor_before"]
    after = res["rounds"][1]["monitor_after"]  # the round's network, discarded, scored worse
    assert after["success"] - after["missed"] / 40 < before["success"] - before["missed"] / 40


def test_stop_events_end_the_recorded_and_the_monitor_flights(work):
    """stop_events: a flight's recording ends in the interval where v crosses 0.5 (the RK4 flights
    of the test, stopped there too, record as many states), and every monitor flight, which must
    speed up to v = 1 at the gate, is stopped and counted missed."""
    from ettcli.model.networks import load_weights

    _train(work, dagger_block(stages=[{"rounds": 1}], monitor=None))
    shutil.copy(work / "net.h5", work / "start.h5")
    block = dagger_block(first_epochs=0, first_learning_rate=None, first_lr_decay=None, stop_events=["v - 0.5"],
                         stages=[{"rounds": 1, "seed": 21}])
    res = _train(work, block, "--force", "--init-weights", work / "start.h5")
    rng = np.random.default_rng(21)
    starts = rng.uniform([-1.3, -0.3], [-0.7, 0.3], (12, 2))
    layers = load_weights(load_case_spec(), work / "start.h5", "start")
    free = _fly_recorded(layers, starts, 0.3, 5.0)
    stopped = _fly_recorded(layers, starts, 0.3, 5.0, stop_v=0.5)
    row = res["rounds"][0]
    assert row["visited"] == len(stopped) < len(free)
    assert row["monitor_before"]["missed"] == 40 and res["rounds"][1]["monitor_after"]["missed"] == 40


def test_cloning_mode_trains_on_the_pairs_a_dagger_run_wrote(work):
    """The pairs file is cloning data: its columns are taken by name."""
    _train(work, dagger_block(stages=[{"rounds": 1}], monitor=None))
    case = dict(CLOSED)
    case["networks"] = {"N": dict(CLOSED["networks"]["N"], weights="cloned.h5")}
    case["training"] = {"mode": "cloning", "data": {"file": "net.h5.pairs.h5"}, "epochs": 2, "seed": 1}
    (work / "clone.yaml").write_text(yaml.safe_dump(case, sort_keys=False))
    r = run("train", work / "clone.yaml", "-q", "--json")
    assert r.exit_code == 0, r.output
    with h5py.File(work / "net.h5.pairs.h5") as f:
        assert json.loads(r.stdout)["samples"] == len(f["inputs"])


@pytest.mark.parametrize("change, words", [
    ({"label_if": "x - 1"}, ["training.dagger.label_if", "not a condition"]),
    ({"label_if": "w < 1"}, ["training.dagger.label_if", "'w'", "not a state or parameter"]),
    ({"stop_events": ["N[0] - 1"]}, ["training.dagger.stop_events[0]", "network"]),
    ({"stop_events": ["w - 1"]}, ["training.dagger.stop_events[0]", "'w'", "not a state or parameter"]),
    ({"monitor": None}, ["training.dagger.stages[1].keep", "monitor"]),
    ({"init_weights": "start.h5"}, ["training.dagger.first_epochs", "init_weights"]),
    ({"monitor": None, "stages": [{"rounds": 1}], "first_epochs": 0, "first_lr_decay": None},
     ["training.dagger.first_learning_rate", "no", "first_epochs"]),
    ({"labels_from": "nowhere.yaml"}, ["nowhere.yaml", "not found"]),
    ({"record_every": 6.0}, ["training.dagger.record_every", "6"]),
    ({"flights": 0}, ["dagger.yaml: training.dagger.flights", "0"]),
    ({"stages": []}, ["training.dagger.stages"]),
    ({"stages": [{"rounds": 1, "epochs": 3}]}, ["training.epochs", "every stage sets its own"]),
    ({"monitor": {"flights": 4, "seed": 1, "success": "w < 1"}}, ["training.dagger.monitor.success", "'w'"]),
    ({"first_learning_rate": 1e300}, ["training.dagger.first_learning_rate", "got 1e+300", "float32"]),
])
def test_bad_dagger_blocks_are_one_line_errors_before_any_work(work, change, words):
    block = dagger_block(**change)
    (work / "dagger.yaml").write_text(yaml.safe_dump(block, sort_keys=False))
    shutil.copy(work / "optimal.h5", work / "start.h5")  # any file: refused before it is read as weights
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "dagger.yaml", "-q"], 2, words,
                     outputs=[work / "net.h5", work / "net.h5.pairs.h5"])


def test_bad_training_files_and_mode_keys_are_one_line_errors(work):
    (work / "two.yaml").write_text(yaml.safe_dump({**dagger_block(), "settings": {}}))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "two.yaml", "-q"], 2,
                     ["--training", "two.yaml", "one mapping, 'training:'"])
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "none.yaml", "-q"], 2,
                     ["--training", "not found"])
    block = dagger_block()
    del block["training"]["dagger"]
    (work / "d.yaml").write_text(yaml.safe_dump(block))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "d.yaml", "-q"], 2,
                     ["d.yaml: training", "needs a 'dagger' block"])
    block = dagger_block()
    block["training"]["validation_fraction"] = 0.1
    (work / "v.yaml").write_text(yaml.safe_dump(block))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "v.yaml", "-q"], 2,
                     ["training.validation_fraction", "holds out no data"])
    (work / "ok.yaml").write_text(yaml.safe_dump(dagger_block()))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "ok.yaml", "--resume", "-q"], 2,
                     ["resume", "no checkpoint"], outputs=[work / "net.h5"])
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "ok.yaml", "--epochs", "3", "-q"], 2,
                     ["--epochs", "per round"], outputs=[work / "net.h5"])
    block = dagger_block()
    block["training"]["checkpoint_every"] = 5
    (work / "k.yaml").write_text(yaml.safe_dump(block))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "k.yaml", "-q"], 2,
                     ["training.checkpoint_every", "no checkpoint"])
    other = dict(OCP, state=["x", "v", "w"], dynamics={"x": "v", "v": "u", "w": "0"},
                 initial_state={"x": -1.0, "v": 0.0, "w": 0.0})
    (work / "ocp3.yaml").write_text(yaml.safe_dump(other, sort_keys=False))
    (work / "s.yaml").write_text(yaml.safe_dump(dagger_block(labels_from="ocp3.yaml")))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "s.yaml", "-q"], 2,
                     ["training.dagger.labels_from", "['w']"])
    for key, value in (("logit_outputs", [0]), ("groups", "trajectory")):
        block = dagger_block()
        block["training"]["data"][key] = value
        (work / "g.yaml").write_text(yaml.safe_dump(block))
        assert_bad_input(["train", work / "cl.yaml", "--training", work / "g.yaml", "-q"], 2,
                         [f"training.data.{key}", "cloning-mode key"])
    shutil.copy(work / "optimal.h5", work / "o.h5.pairs.h5")
    block = dagger_block()
    block["training"]["data"]["file"] = "o.h5.pairs.h5"  # the base pairs are where this run writes its pairs
    (work / "p.yaml").write_text(yaml.safe_dump(block))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "p.yaml", "-o", work / "o.h5", "--force",
                      "-q"], 2,
                     ["training.data.file", "also where this run writes its pairs"], outputs=[work / "o.h5"])
    block = dagger_block()
    block["training"]["mode"] = "cloning"
    (work / "c.yaml").write_text(yaml.safe_dump(block))
    assert_bad_input(["train", work / "cl.yaml", "--training", work / "c.yaml", "-q"], 2,
                     ["'dagger' is dagger mode's block"])


def test_the_drone_s_dagger_file_trains_its_gate_case():
    """cases/drone_racing/dagger.yaml is a valid training block of gate.yaml, labelled by
    case.yaml (the same states; its controls the network's outputs), with the stages of the
    script it replaced."""
    from conftest import CASES
    from ettcli import load_case
    from ettcli.generators.collocation import collocation_spec
    from ettcli.io.case import override_training, training_spec

    case = load_case(CASES / "drone_racing" / "gate.yaml")
    override_training(case, CASES / "drone_racing" / "dagger.yaml")
    spec = training_spec(case)
    dg = spec.dagger_model(case.at("training"))
    assert spec.mode == "dagger" and [(s.rounds, s.seed, s.keep) for s in dg.stages] == \
        [(4, 101, "last"), (3, 102, "last"), (3, 104, "best")]
    ocp = load_case(case.resolve(dg.labels_from))
    assert ocp.model.state == case.model.state
    assert len(collocation_spec(ocp).controls) == case.model.networks["N"].outputs
    assert case.at("training.dagger.flights").startswith(str(CASES / "drone_racing" / "dagger.yaml"))


def test_an_output_path_is_recorded_relative_to_the_working_directory(work, monkeypatch):
    """With -o under the working directory, the weights' pairs_file and the summary's paths are
    relative to it: they were the machine's absolute paths (-o resolves them), so a committed
    weights file named the machine it was trained on (tests/test_repository_files.py refused the
    drone's)."""
    monkeypatch.chdir(work)
    (work / "out").mkdir()
    res = _train(work, dagger_block(), "-o", "out/n.h5")
    with h5py.File(work / "out" / "n.h5") as f:
        assert f.attrs["pairs_file"] == "out/n.h5.pairs.h5", f.attrs["pairs_file"]
    assert res["weights"] == "out/n.h5" and res["pairs_file"] == "out/n.h5.pairs.h5", res
    summary = json.loads((work / "out" / "n.h5.train.json").read_text())
    assert str(work) not in json.dumps(summary), {k: summary[k] for k in ("weights", "log", "pairs_file")}
