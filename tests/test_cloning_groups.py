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
])
def test_bad_cloning_options_name_their_key(tmp_path, extra, outputs, where, text):
    p = _case(tmp_path, extra, outputs)
    with pytest.raises(InputError) as e:
        train(load_case(p))
    assert where in str(e.value) and text in str(e.value)
