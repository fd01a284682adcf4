"""Cloning data files as ett train reads them (ettcli.training.data.load_cloning): columns by
name, and empty or non-finite data refused before training."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from ettcli.errors import InputError
from ettcli.io.config import CloningData
from ettcli.training.data import load_cloning

NAMES = ["x", "y", "z", "m"]


def _file(path, X, Y, names=NAMES, attr="input_names"):
    with h5py.File(path, "w") as f:
        f.create_dataset("inputs", data=X)
        f.create_dataset("outputs", data=Y)
        if names is not None:
            f.attrs[attr] = json.dumps(names)
    return path


@pytest.mark.parametrize("attr", ["input_names", "states"])  # BGOE / sampled targets, collocation
def test_named_columns_are_taken_in_the_networks_order(tmp_path, attr):
    """A network whose inputs are the file's states in another order (or a subset) gets the
    columns by name, not by position: a permutation read by position trained x as m."""
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(20, 4)), rng.normal(size=(20, 2))
    p = _file(tmp_path / "d.h5", X, Y, attr=attr)
    spec = CloningData(file="d.h5")
    Xr, Yr = load_cloning(p, spec, 4, 2, "training.data", inputs=["m", "z", "y", "x"])
    np.testing.assert_array_equal(Xr, X[:, ::-1])
    np.testing.assert_array_equal(Yr, Y)
    Xs, _ = load_cloning(p, spec, 2, 2, "training.data", inputs=["z", "x"])
    np.testing.assert_array_equal(Xs, X[:, [2, 0]])
    with pytest.raises(InputError, match=r"networks.K.inputs.*\['vz'\] is not among the data file's input columns"):
        load_cloning(p, spec, 4, 2, "training.data", inputs=["x", "y", "vz", "m"], inputs_where="networks.K.inputs")


def test_a_file_without_names_is_read_by_position(tmp_path):
    X, Y = np.arange(8.0).reshape(4, 2), np.ones((4, 1))
    p = _file(tmp_path / "d.h5", X, Y, names=None)
    Xr, _ = load_cloning(p, CloningData(file="d.h5"), 2, 1, "training.data", inputs=["b", "a"])
    np.testing.assert_array_equal(Xr, X)


def test_empty_or_non_finite_data_are_one_line_errors(tmp_path):
    """No rows (a region no arc stays in) or a NaN / inf anywhere: an error naming the dataset,
    not a 'lower learning_rate' divergence or a reduction of an empty array."""
    spec = CloningData(file="d.h5")
    p = _file(tmp_path / "e.h5", np.zeros((0, 4)), np.zeros((0, 2)))
    with pytest.raises(InputError, match="training.data.file.*'inputs' has no rows"):
        load_cloning(p, spec, 4, 2, "training.data", inputs=NAMES)
    X, Y = np.ones((6, 4)), np.ones((6, 2))
    X[3, 2] = np.nan
    p = _file(tmp_path / "n.h5", X, Y)
    with pytest.raises(InputError, match=r"'inputs' has 1 non-finite value\(s\) \(first: row 3, column 2: nan\)"):
        load_cloning(p, spec, 4, 2, "training.data", inputs=NAMES)
    X[3, 2] = 0.0
    Y[5, 1] = np.inf
    p = _file(tmp_path / "i.h5", X, Y)
    with pytest.raises(InputError, match=r"'outputs' has 1 non-finite value\(s\) \(first: row 5, column 1: inf\)"):
        load_cloning(p, spec, 4, 2, "training.data", inputs=NAMES)
