"""`ett train`: gradients, parameter recovery, cloning, checkpoints, and the real LV run."""

import json

import heyoka as hy
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import CASES, tanh_cloning_case
from ettcli import build_system, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.model.networks import load_weights
from ettcli.training.sensitivities import AdjointSensitivity, ForwardSensitivity
from ettcli.training.train import train
from ettcli.cli.app import app

runner = CliRunner()


def lv_data(path, t_end=15.0, n=31):
    x, y = hy.make_vars("x", "y")
    ta = hy.taylor_adaptive([(x, 1.1 * x - 0.2 * x * y), (y, 0.1 * x * y - 0.4 * y)], [10.0, 10.0])
    t = np.linspace(0, t_end, n)
    sol = ta.propagate_grid(t)[-1]
    np.savetxt(path, np.c_[t, sol], delimiter=",", header="t,x,y", comments="")


def fit_case(tmp_path, **training):
    lv_data(tmp_path / "lv.csv")
    case = {"name": "fit", "state": ["x", "y"], "parameters": {"a": 1.0, "b": 0.25, "c": 0.08, "d": 0.5},
            "dynamics": {"x": "a*x - b*x*y", "y": "c*x*y - d*y"}, "initial_state": {"x": 10.0, "y": 10.0},
            "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "trajectory", "parameters": ["a", "b", "c", "d"], "data": {"file": "lv.csv"},
                         "epochs": 300, "batch_size": 10, "learning_rate": 0.01, **training}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    return p


@pytest.mark.parametrize("gradient", ["forward", "adjoint"])
def test_trajectory_training_recovers_known_parameters(tmp_path, gradient):
    r = train(load_case(fit_case(tmp_path, gradient=gradient)), force=True)
    assert r["gradient"] == gradient
    # noise-free data from a = 1.1, b = 0.2, c = 0.1, d = 0.4, fitted from 10-25% off
    for k, v in {"a": 1.1, "b": 0.2, "c": 0.1, "d": 0.4}.items():
        assert abs(r["parameters"][k] - v) < 1e-8, (k, r["parameters"][k])
    assert r["final_loss"] < 1e-16


def test_forward_and_adjoint_gradients_match_finite_differences(write_case):
    case = load_case(write_case({
        "name": "g", "state": ["x", "y"], "parameters": {"a": 1.1, "b": 0.4},
        "networks": {"u": {"inputs": ["x", "y"], "hidden": [3], "outputs": 2, "activation": "sin", "omega0": 3.0,
                           "input_bounds": [[0, 3], [0, 3]]}},
        "dynamics": {"x": "a*x - 0.2*x*y + 0.1*u[0]", "y": "0.1*x*y - b*y + 0.1*u[1]"},
        "initial_state": {"x": 1.0, "y": 1.0}, "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1}}))
    system = build_system(case, need_weights=False)
    rng = np.random.default_rng(0)
    pars = system.par_values.copy()
    pars[2:] = rng.normal(scale=0.5, size=len(pars) - 2)
    trainable = list(range(len(pars)))
    n = 11
    t0 = rng.uniform(0, 1, n)
    t1 = t0 + rng.uniform(0.2, 1.0, n)
    x0 = rng.uniform(0.5, 2, (n, 2))
    x1 = x0 + rng.normal(scale=0.1, size=(n, 2))
    scale = np.array([1.0, 2.0])
    grads = []
    for cls in (ForwardSensitivity, AdjointSensitivity):
        eng = cls(system, trainable, scale, 1e-15, IntegratorCache(enabled=False))
        loss, g = eng.value_and_grad(pars, t0, x0, t1, x1)
        fd = np.zeros(len(trainable))
        h = 1e-6
        for k, j in enumerate(trainable):
            p = pars.copy()
            p[j] += h
            lp = eng.loss(p, t0, x0, t1, x1)
            p[j] -= 2 * h
            fd[k] = (lp - eng.loss(p, t0, x0, t1, x1)) / (2 * h)
        # central differences err by ~h^2 f''' + eps f / h ~ 1e-9 of the gradient's scale
        assert np.abs(g - fd).max() < 1e-7 * np.abs(fd).max()
        grads.append(g)
    np.testing.assert_allclose(grads[0], grads[1], rtol=1e-9, atol=1e-12)


def test_cloning_reproduces_a_known_feedback_law(tmp_path):
    import h5py
    import torch

    from ettcli.model.networks import network_expression, heyoka_parameters
    from ettcli.training.torchnet import TorchNetwork

    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(4000, 2))
    Y = np.tanh(-1.5 * X[:, :1] - 0.8 * X[:, 1:])  # the law to clone
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        f["inputs"], f["outputs"] = X, Y
    case = {"name": "clone", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [16, 16], "outputs": 1, "activation": "sin",
                               "omega0": 3.0, "input_bounds": [[-1, 1], [-1, 1]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.5, "v": 0.0}, "event": {"time": 1.0},
            "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "cloning", "data": {"file": "bc.h5"}, "epochs": 60, "batch_size": 64,
                         "learning_rate": 3e-3, "validation_fraction": 0.2}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    r = train(load_case(p))
    assert r["final_validation_loss"] < 2e-4, r["final_validation_loss"]
    c = load_case(p)
    spec = c.model.networks["u"]
    layers = load_weights(spec, tmp_path / "u.h5", "u")
    with h5py.File(tmp_path / "u.h5") as f:  # the file pins the normalisation it was trained under
        assert json.loads(f.attrs["input_bounds"]) == [[-1.0, 1.0], [-1.0, 1.0]] and f.attrs["omega0"] == 3.0
    Xt = rng.uniform(-1, 1, size=(500, 2))
    net = TorchNetwork(spec, layers)
    pred = net(torch.tensor(Xt)).detach().numpy()
    assert np.abs(pred - np.tanh(-1.5 * Xt[:, :1] - 0.8 * Xt[:, 1:])).max() < 0.05
    # the weights load back into heyoka unchanged: the same network to ~1e-13
    x, v = hy.make_vars("x", "v")
    cf = hy.cfunc(network_expression(spec, [x, v], 0), [x, v])
    got = cf(np.ascontiguousarray(Xt.T), pars=np.repeat(heyoka_parameters(spec, layers)[:, None], 500, 1)).T
    np.testing.assert_allclose(got, pred, rtol=0, atol=1e-13)


def test_cloning_runs_onone_torch_thread_with_the_loss_history_of_the_threaded_run(tmp_path, monkeypatch):
    """Cloning sets torch to one intra-op thread (2 threads on a loaded 2-core machine made the
    drone case's epochs 28x slower) and restores the caller's count; the loss history is the one
    the multi-threaded run gives: the same steps, only reductions summed in another order."""
    import contextlib

    import torch

    import ettcli.training.cloning as C

    p = tanh_cloning_case(tmp_path, epochs=4, batch_size=1024)

    def history():
        rows = [r.split(",") for r in (tmp_path / "u.h5.log.csv").read_text().splitlines()[1:]]
        return np.array([[float(v) for v in r[:3]] for r in rows])

    seen = []
    orig_step = torch.optim.Adam.step

    def step(self, *a, **k):
        seen.append(torch.get_num_threads())
        return orig_step(self, *a, **k)

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        monkeypatch.setattr(torch.optim.Adam, "step", step)
        train(load_case(p), force=True)
        assert set(seen) == {1} and torch.get_num_threads() == 2  # one thread inside, restored after
        one = history()
        torch.set_num_threads(1)
        train(load_case(p), force=True)
        np.testing.assert_array_equal(history(), one)  # independent of the caller's thread count
        monkeypatch.setattr(C, "one_torch_thread", contextlib.nullcontext)  # the old, threaded loop
        torch.set_num_threads(2)
        train(load_case(p), force=True)
        # float32 sums of ~2,400 squared errors in another order differ by a few ulps (1e-7
        # relative) per step; 4 epochs of 3 steps keep the history within 1e-5
        np.testing.assert_allclose(history(), one, rtol=1e-5, atol=0)
    finally:
        torch.set_num_threads(before)


def test_interrupted_training_resumes_to_the_same_result(tmp_path, monkeypatch):
    import ettcli.training.sensitivities as S

    p = fit_case(tmp_path, epochs=20, checkpoint_every=5, batch_size=7)
    ref = train(load_case(p), force=True)
    calls = {"n": 0}
    orig = S.ForwardSensitivity.value_and_grad

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 5 * 12 + 2:  # during epoch 13 (5 steps per epoch)
            raise KeyboardInterrupt
        return orig(self, *a, **k)

    monkeypatch.setattr(S.ForwardSensitivity, "value_and_grad", flaky)
    with pytest.raises(KeyboardInterrupt):
        train(load_case(p), force=True)
    monkeypatch.setattr(S.ForwardSensitivity, "value_and_grad", orig)
    assert (tmp_path / "fit.parameters.ckpt.h5").is_file()
    res = train(load_case(p), force=True, resume=True)
    assert res["parameters"] == ref["parameters"]  # bit for bit
    assert not (tmp_path / "fit.parameters.ckpt.h5").exists()


def test_the_real_lotka_volterra_training_reproduces_the_shipped_weights(tmp_path):
    """CI's real training run: 3000 epochs on the 1900-1920 records (a few seconds)."""
    out = tmp_path / "lv_net.h5"
    r = runner.invoke(app, ["train", str(CASES / "lotka_volterra" / "learn.yaml"), "-o", str(out), "-q", "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["final_loss"] < 0.2 and res["epochs"] == 3000
    case = load_case(CASES / "lotka_volterra" / "learn.yaml")
    spec = case.model.networks["N"]
    new = load_weights(spec, out, "new")
    shipped = load_weights(spec, CASES / "lotka_volterra" / "weights" / "lv_net.h5", "shipped")
    # Bit for bit on the machine that trained them. Another CPU's JIT code (AVX-512 vs AVX2 vector
    # widths, FMA contraction) rounds at the ulp level differently, which 3000 Adam steps grew to
    # 1.1e-14 relative (1.6e-15 absolute) on a second machine. rtol 1e-10 leaves four orders of room
    # and still fails on any real change: a different seed, loss, data or optimiser step moves the
    # weights by > 1e-3.
    for (a, b), (c, d) in zip(new, shipped):
        np.testing.assert_allclose(a, c, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(b, d, rtol=1e-10, atol=1e-12)
    assert (tmp_path / "lv_net.h5.fit.png").is_file() and (tmp_path / "lv_net.h5.log.csv").is_file()


def test_train_cli_refuses_to_overwrite_and_reports_bad_blocks(tmp_path):
    p = fit_case(tmp_path, epochs=2)
    assert runner.invoke(app, ["train", str(p), "-q"]).exit_code == 0
    r = runner.invoke(app, ["train", str(p), "-q"])
    assert r.exit_code == 2 and "exists" in r.stderr and "--force" in r.stderr
    data = yaml.safe_load(p.read_text())
    data["training"]["parameters"] = ["zz"]
    p.write_text(yaml.safe_dump(data))
    r = runner.invoke(app, ["train", str(p), "--force"])
    assert r.exit_code == 2 and "training.parameters[0]" in r.stderr and "'zz'" in r.stderr
    data["training"] = {"mode": "trajectory", "data": {"file": "lv.csv"}, "epochs": "many", "parameters": ["a"]}
    p.write_text(yaml.safe_dump(data))
    r = runner.invoke(app, ["train", str(p), "--force"])
    assert r.exit_code == 2 and "training.epochs" in r.stderr


def test_a_non_finite_time_in_trajectory_data_is_a_one_line_error(tmp_path):
    """An inf time passes 'times must increase' (inf > every finite time) and reached heyoka's
    propagate_until as an internal error; it is an input error naming the row."""
    p = fit_case(tmp_path, epochs=2)
    lines = (tmp_path / "lv.csv").read_text().splitlines()
    last = lines[-1].split(",")
    last[0] = "inf"
    (tmp_path / "lv.csv").write_text("\n".join(lines[:-1] + [",".join(last)]) + "\n")
    r = runner.invoke(app, ["train", str(p), "-q"])
    assert r.exit_code == 2 and "training.data.file" in r.stderr and "is not finite" in r.stderr, r.output
    assert "Traceback" not in r.output


def test_physical_parameters_of_very_different_sizes_are_fitted_together(tmp_path):
    """Physical parameters were optimised in absolute units: Adam's steps are ~learning_rate
    per coordinate, so Lotka-Volterra in animals (a = 1.1 next to k = 2e-6) diverged at rates
    1e-2 and 1e-4 and stalled at 1e-7 (a = 1.00002; a review). They are optimised relative to
    their starting values now: the same fit as in units of 1e5 animals (where k = 0.2)."""
    import heyoka as hy
    import yaml

    from ettcli import load_case
    from ettcli.training.train import train

    x, y = hy.make_vars("x", "y")
    ta = hy.taylor_adaptive([(x, 1.1 * x - 2e-6 * x * y), (y, 1e-6 * x * y - 0.4 * y)], [1e5, 1e5])
    t = np.linspace(0, 15, 31)
    np.savetxt(tmp_path / "lv.csv", np.c_[t, ta.propagate_grid(t)[-1]], delimiter=",", header="t,x,y", comments="")
    c = {"name": "fit", "state": ["x", "y"], "parameters": {"a": 1.0, "k": 2.2e-6, "c": 1e-6, "d": 0.4},
         "dynamics": {"x": "a*x - k*x*y", "y": "c*x*y - d*y"}, "initial_state": {"x": 1e5, "y": 1e5},
         "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1},
         "training": {"mode": "trajectory", "parameters": ["a", "k"], "data": {"file": "lv.csv"},
                      "epochs": 100, "batch_size": 10, "learning_rate": 1e-2, "loss_scale": {"x": 1e5, "y": 1e5}}}
    (tmp_path / "fit.yaml").write_text(yaml.safe_dump(c))
    r = train(load_case(tmp_path / "fit.yaml"), force=True)
    # noise-free data from the true parameters: 100 epochs of Adam reach 9e-9 (a) and 1.5e-8 (k)
    # relative here; 1e-6 leaves two orders of margin (the old code did not converge at all)
    assert abs(r["parameters"]["a"] - 1.1) < 1e-6 * 1.1 and abs(r["parameters"]["k"] - 2e-6) < 1e-6 * 2e-6, r["parameters"]


def _small_fit(tmp_path, **training):
    """A two-state trajectory fit on one CSV arc (x' = -a x, y' = a x - b y)."""
    import yaml

    t = np.linspace(0, 2, 11)
    x = np.exp(-0.5 * t)
    y = 0.5 / 0.3 * (np.exp(-0.5 * t) - np.exp(-0.8 * t))
    np.savetxt(tmp_path / "d.csv", np.c_[t, x, y], delimiter=",", header="t,x,y", comments="")
    block = {"mode": "trajectory", "parameters": ["a"], "data": {"file": "d.csv"}, "epochs": 2, **training}
    c = {"name": "small", "state": ["x", "y"], "parameters": {"a": 0.4, "b": 0.3},
         "dynamics": {"x": "-a*x", "y": "a*x - b*y"}, "initial_state": {"x": 1.0, "y": 0.0},
         "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1}, "training": block}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(c, sort_keys=False))
    return tmp_path / "c.yaml"


@pytest.mark.parametrize("training,words", [
    ({"data": {"file": "d.csv", "held_out": [5]}}, ["training.data.held_out[0]", "got 5", "arc indices 0..0"]),
    ({"loss_scale": {"x": 0}}, ["training.loss_scale.x", "greater than 0"]),  # was 'diverged', exit 3
    ({"parameters": ["a", "a"]}, ["training.parameters[1]", "listed twice"]),  # was an internal error
    ({"data": {"file": "d.csv", "states": {"x": "x", "z": "y"}}}, ["training.data.states.z", "not a state"]),
    # (trajectory mode's Adam is numpy's: the cap is torch's, but one rule for every mode)
    ({"learning_rate": 1e300}, ["training.learning_rate", "got 1e+300", "float32"]),
])
def test_training_block_mistakes_found_by_a_review(tmp_path, training, words):
    """Each was accepted silently or failed the wrong way (held_out: [5] of one arc held out
    nothing and the summary said it had)."""
    from cli_harness import assert_one_line_error, run

    assert_one_line_error(run("train", _small_fit(tmp_path, **training), "--force"), 2, *words)


def test_cloning_data_beyond_the_input_bounds_are_warned_about_and_a_validation_fraction_holds_out_a_group(
        tmp_path, caplog):
    import logging

    import h5py
    import yaml

    from ettcli import load_case
    from ettcli.training.cloning import validation_split
    from ettcli.training.train import train

    rng = np.random.default_rng(0)
    X = rng.uniform(-5, 5, (200, 2))
    with h5py.File(tmp_path / "pairs.h5", "w") as f:
        f["inputs"], f["outputs"] = X, np.c_[np.sin(X[:, 0]), X[:, 1]]
    c = {"name": "cl", "state": ["x", "y"], "networks": {"u": {"inputs": ["x", "y"], "hidden": [4], "outputs": 2,
         "activation": "tanh", "input_bounds": [[0, 0.5], [-5, 5]], "weights": "u.h5"}},
         "dynamics": {"x": "u[0]", "y": "u[1]"}, "initial_state": {"x": 0.1, "y": 0.2}, "event": {"time": 1.0},
         "expansion": {"variables": ["x"], "order": 1},
         "training": {"mode": "cloning", "data": {"file": "pairs.h5"}, "epochs": 1, "batch_size": 64}}
    (tmp_path / "cl.yaml").write_text(yaml.safe_dump(c))
    with caplog.at_level(logging.WARNING, logger="ett"):
        train(load_case(tmp_path / "cl.yaml"), force=True)
    warned = [r.getMessage() for r in caplog.records if "beyond input_bounds" in r.getMessage()]
    assert len(warned) == 1 and "the data's x spans" in warned[0], warned  # y's data fit its bounds: no word
    # 0.2 of 2 groups rounded to none: a fraction asked for holds out one group
    val, tr = validation_split(np.random.default_rng(1), 10, 0.2, groups=np.repeat([0, 1], 5))
    assert len(val) == 5 and len(tr) == 5


def test_the_adjoint_falls_back_to_forward_sensitivities_where_the_dynamics_contract(tmp_path, caplog):
    """The adjoint rebuilds the state backward from Phi(t1), unstable where the flow contracts:
    at a decay rate of 20 its gradient was 2.7e-5 off, at 40 the backward integration failed
    ('lower learning_rate'; a review). Its rebuilt state must return to the pair's start, else
    forward sensitivities take over; the gradient against central differences of the loss
    (an independent heyoka integration at tolerance 1e-16)."""
    import logging

    import heyoka as hy
    import yaml

    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.training.sensitivities import AdjointSensitivity

    t0, t1 = np.array([0.0, 0.3]), np.array([1.0, 2.0])
    x0, x1 = np.array([[1.0, 1.0], [2.0, 0.5]]), np.array([[0.1, 0.6], [0.05, 0.4]])
    X, Y = hy.make_vars("x", "y")
    ta = hy.taylor_adaptive([(X, -hy.par[0] * X + hy.par[1] * Y), (Y, -hy.par[1] * X * Y)], [1.0, 1.0], tol=1e-16)

    def loss(p):
        ta.pars[:] = p
        out = 0.0
        for i in range(2):
            ta.state[:], ta.time = x0[i], t0[i]
            ta.propagate_until(t1[i])
            out += float((ta.state - x1[i]) @ (ta.state - x1[i]))
        return out

    for a, falls_back in ((5.0, False), (40.0, True)):
        c = {"name": "g", "state": ["x", "y"], "parameters": {"a": a, "b": 0.5},
             "dynamics": {"x": "-a*x + b*y", "y": "-b*x*y"}, "initial_state": {"x": 1.0, "y": 1.0},
             "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1}}
        (tmp_path / "c.yaml").write_text(yaml.safe_dump(c))
        s = build_system(load_case(tmp_path / "c.yaml"))
        p = s.par_values.copy()
        fd = np.array([(loss(p + 1e-6 * e) - loss(p - 1e-6 * e)) / 2e-6 for e in np.eye(2)])
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="ett"):
            _, g = AdjointSensitivity(s, [0, 1], np.ones(2), 1e-15, IntegratorCache(enabled=False)).value_and_grad(
                p, t0, x0, t1, x1)
        assert any("using forward sensitivities" in r.getMessage() for r in caplog.records) == falls_back
        # central differences at h = 1e-6: truncation ~h^2 |L'''| and rounding ~eps L / h: 1e-6 relative
        np.testing.assert_allclose(g, fd, rtol=1e-6)


@pytest.mark.parametrize("text,words", [
    ("t,x,y\n0,1,0\n1,0.6,0.2,9\n", ["data row 2 has 4 values for 3 columns"]),  # numpy's 'inhomogeneous shape'
    ("t,x,x\n0,1,0\n1,0.6,0.2\n", ["names column 'x' twice"]),  # the last column was kept silently
    ("t,x,y\n0,1,0\n1,nan,0.2\n", ["data row 2, column 'x' is not finite"]),  # 'arc: non-finite observations'
    ("t,x,y\n0,1,0\n1,abc,0.2\n", ["data row 2, column 'x': 'abc' is not a number"]),
])
def test_csv_mistakes_name_their_row_and_column(tmp_path, text, words):
    from cli_harness import assert_one_line_error, run

    case = _small_fit(tmp_path)
    (tmp_path / "d.csv").write_text(text)
    assert_one_line_error(run("train", case, "--force"), 2, "training.data.file", *words)


def test_trajectory_training_refuses_a_network_the_dynamics_do_not_use(tmp_path):
    """A review: a network only in the event has zero gradient, so Adam left its random start
    and ett wrote it as trained. Named, it is refused; by default a fit of physical parameters
    in such a case trains the parameters alone (the network was the only one, so the default)."""
    import yaml

    from cli_harness import assert_one_line_error, run

    p = _small_fit(tmp_path)
    c = yaml.safe_load(p.read_text())
    c["networks"] = {"N": {"inputs": ["x"], "hidden": [4], "outputs": 1, "activation": "tanh", "weights": "n.h5"}}
    c["event"] = {"expression": "x - 0.5 + 0.01*N[0]", "direction": "decreasing", "t_max": 5.0}
    p.write_text(yaml.safe_dump(c, sort_keys=False))
    r = run("train", p, "-q", "--json")
    assert r.exit_code == 0, r.output
    assert list(json.loads(r.stdout)["parameters"]) == ["a"] and not (tmp_path / "n.h5").exists()
    c["training"]["network"] = "N"
    p.write_text(yaml.safe_dump(c, sort_keys=False))
    assert_one_line_error(run("train", p, "--force"), 2, "training.network", "not in the dynamics")
    assert not (tmp_path / "n.h5").exists()


@pytest.mark.parametrize("lr", [1e38, 1e300])
def test_a_learning_rate_torch_cannot_apply_is_refused_before_cloning(tmp_path, lr):
    """torch's Adam raised "value cannot be converted to type float without overflow" for a
    learning rate whose first step (10x the rate) exceeds float32: an internal error. 3e37 is
    under the cap and its divergence is a named error (tests elsewhere)."""
    import yaml

    from cli_harness import assert_one_line_error, run

    p = tanh_cloning_case(tmp_path, epochs=1, batch_size=256)
    c = yaml.safe_load(p.read_text())
    c["training"]["learning_rate"] = lr
    p.write_text(yaml.safe_dump(c))
    assert_one_line_error(run("train", p, "--force"), 2, "training.learning_rate", f"got {lr:g}", "float32")
