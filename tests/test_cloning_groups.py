"""Cloning extensions for the comet G&CNET (issue 13, item 4): validation on whole held-out
groups (BGOE arcs) and outputs fitted through a logit (a throttle in (0, 1))."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from ettcli.io.case import load_case
from ettcli.training.cloning import validation_split
from ettcli.errors import InputError
from ettcli.training.train import train


def test_validation_split_holds_out_whole_groups():
    rng = np.random.default_rng(3)
    groups = np.repeat(np.arange(50), rng.integers(1, 30, 50))
    val, tr = validation_split(np.random.default_rng(0), len(groups), 0.2, groups)
    assert set(groups[val]).isdisjoint(groups[tr])  # no arc on both sides
    assert len(set(groups[val])) == 10  # 20 % of the 50 groups
    assert sorted(np.r_[val, tr].tolist()) == list(range(len(groups)))  # every row once
    v2, _ = validation_split(np.random.default_rng(0), len(groups), 0.2, None)
    assert len(v2) == round(0.2 * len(groups))  # without groups: a fraction of the rows


def _case(tmp_path, data_extra, outputs):
    import h5py

    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(3000, 2))
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        f["inputs"], f["outputs"] = X, outputs(X)
        f["arc"] = np.repeat(np.arange(100), 30)
    case = {"name": "clone", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [16, 16], "outputs": 1, "activation": "sin",
                               "omega0": 3.0, "input_bounds": [[-1, 1], [-1, 1]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.5, "v": 0.0}, "event": {"time": 1.0},
            "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "cloning", "data": {"file": "bc.h5", **data_extra}, "epochs": 40, "batch_size": 64,
                         "learning_rate": 3e-3, "validation_fraction": 0.2}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    return p


def test_logit_output_clones_a_throttle_law(tmp_path):
    from ettcli.model.networks import load_weights, numpy_forward

    law = lambda X: 1.0 / (1.0 + np.exp(-(1.5 * X[:, :1] - 0.8 * X[:, 1:])))  # noqa: E731 - a throttle in (0, 1)
    p = _case(tmp_path, {"groups": "arc", "logit_outputs": [0]}, law)
    r = train(load_case(p))
    assert len(r["validation_groups"]) == 20  # 20 % of 100 arcs, named in the summary
    spec = load_case(p).model.networks["u"]
    X = np.random.default_rng(1).uniform(-1, 1, size=(500, 2))
    u = 1.0 / (1.0 + np.exp(-numpy_forward(spec, load_weights(spec, tmp_path / "u.h5", "u"), X)))
    # the network learnt the logit (a plane): sigmoid of its output is the law to ~1e-2
    # (40 epochs of a 2-16-16-1 SIREN; the logit's fit error is ~3e-2, the sigmoid's slope <= 1/4)
    assert np.abs(u - law(X)).max() < 0.02


@pytest.mark.parametrize("extra, outputs, where, text", [
    ({"logit_outputs": [0]}, lambda X: X[:, :1], "training.data.logit_outputs", "outside (0, 1)"),
    ({"logit_outputs": [1]}, lambda X: 0.5 + 0 * X[:, :1], "training.data.logit_outputs", "not an output column"),
    ({"groups": "arcs"}, lambda X: X[:, :1], "training.data.groups", "no dataset 'arcs'"),
    # a repeated column took the logit twice and blamed the data's range (a review)
    ({"logit_outputs": [0, 0]}, lambda X: 0.5 + 0.1 * X[:, :1], "training.data.logit_outputs", "listed 2 times"),
    # trajectory-mode keys were ignored in cloning without a word (a review)
    ({"top": {"loss_scale": {"x": 10.0}}}, lambda X: X[:, :1], "training.loss_scale", "trajectory-mode option"),
    ({"top": {"gradient": "adjoint"}}, lambda X: X[:, :1], "training.gradient", "trajectory-mode option"),
    ({"top": {"tolerance": 1e-3}}, lambda X: X[:, :1], "training.tolerance", "trajectory-mode option"),
])
def test_bad_cloning_options_name_their_key(tmp_path, extra, outputs, where, text):
    p = _case(tmp_path, extra, outputs)
    if extra.get("top"):
        c = yaml.safe_load(p.read_text())
        c["training"].update(c["training"]["data"].pop("top"))
        p.write_text(yaml.safe_dump(c))
    with pytest.raises(InputError) as e:
        train(load_case(p))
    assert where in str(e.value) and text in str(e.value)


@pytest.mark.parametrize("name, values, where, text", [
    # groups that are not integers: floats were held out and reported wrongly (6.5 as 6), NaN
    # never held out, strings an internal error after every epoch (a review)
    ("arc", lambda n: np.repeat(np.arange(100) * 0.5, 30), "training.data.groups", "holds float64"),
    ("arc", lambda n: np.repeat(np.array([f"arc{i}".encode() for i in range(100)]), 30), "training.data.groups",
     "holds |S5"),
    ("inputs", lambda n: np.array([[b"1.0", b"2.0"]] * n), "training.data.inputs", "not real numbers"),
    ("outputs", lambda n: np.ones((n, 1)) * (1 + 1j), "training.data.outputs", "not real numbers"),
])
def test_cloning_data_of_the_wrong_kind_is_refused_before_training(tmp_path, name, values, where, text):
    import h5py

    p = _case(tmp_path, {"groups": "arc"}, lambda X: X[:, :1])
    with h5py.File(tmp_path / "bc.h5", "a") as f:
        del f[name]
        f[name] = values(3000)
    with pytest.raises(InputError) as e:
        train(load_case(p))
    assert where in str(e.value) and text in str(e.value), str(e.value)


def test_a_validation_fraction_that_holds_out_no_group_is_refused_and_a_distorted_one_warned(tmp_path, caplog):
    """A review: one group with validation_fraction 0.2 held out nothing (no validation loss,
    no word), and two groups held out half."""
    import h5py

    p = _case(tmp_path, {"groups": "arc"}, lambda X: X[:, :1])
    with h5py.File(tmp_path / "bc.h5", "a") as f:
        del f["arc"]
        f["arc"] = np.zeros(3000, dtype=np.int64)
    with pytest.raises(InputError) as e:
        train(load_case(p))
    assert "training.validation_fraction" in str(e.value) and "holds out no group" in str(e.value)
    with h5py.File(tmp_path / "bc.h5", "a") as f:
        del f["arc"]
        f["arc"] = np.repeat(np.arange(2), 1500)
    with caplog.at_level("WARNING", logger="ett"):
        r = train(load_case(p), force=True, epochs=1)
    assert r["validation_samples"] == 1500
    assert any("holds out 1 of 2 groups (50% of them, not 20%)" in m for m in caplog.messages)


def test_an_interrupt_while_the_outputs_are_written_leaves_none_of_them(tmp_path, monkeypatch):
    """A review: a Ctrl-C while the fit figure rendered left the weights and the log, and the
    rerun then refused to overwrite them. They are committed together now."""
    import ettcli.training.cloning as cloning

    p = _case(tmp_path, {"groups": "arc"}, lambda X: X[:, :1])

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cloning, "cloning_fit", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(load_case(p), epochs=2)
    left = sorted(q.name for q in tmp_path.iterdir() if q.name.startswith("u.h5"))
    assert left == [], left
    monkeypatch.undo()
    r = train(load_case(p), epochs=2)  # no `force` needed: nothing was left
    assert (tmp_path / "u.h5").is_file() and (tmp_path / "u.h5.train.json").is_file() and r["epochs"] == 2
