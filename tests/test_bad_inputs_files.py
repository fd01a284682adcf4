"""Data files and case keys that a review of input safety found ett reading wrongly: declared
sizes that fill memory, malformed trajectory files (internal errors), text that is not UTF-8, a
directory or device where a file belongs, and keys the schema let through. Each is one line
naming the input and exit 2, before any work, and writes nothing."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_one_line_error, run
from conftest import CASES
from test_train import _small_fit


def _bomb(path, name, shape):
    """A small file declaring a huge chunked dataset (its fill value: nothing stored)."""
    with h5py.File(path, "w") as f:
        f.create_dataset(name, shape=shape, dtype="f8", chunks=(1024,) + tuple(shape[1:]), fillvalue=1.0)
    assert path.stat().st_size < 100_000


def test_points_declaring_more_than_the_memory_are_refused_before_reading(tmp_path):
    """ett eval on a 1.4 KB file declaring (1e10, 3) grew to 12 GB and more before anything noticed."""
    ett = tmp_path / "k.h5"
    assert run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", ett, "-q").exit_code == 0
    _bomb(tmp_path / "p.h5", "points", (10**10, 4))
    out = tmp_path / "o.csv"
    assert_one_line_error(run("eval", ett, tmp_path / "p.h5", "-o", out), 2, "/points", "declares shape (10000000000, 4)",
                          "more than half of this machine's")
    assert not out.exists()


def _cloning_case(tmp_path, outputs: int):
    """A cloning case of a 2-input network on tmp_path/bc.h5 (the caller writes the data)."""
    case = {"name": "clone", "state": ["x", "v"], "parameters": {},
            "networks": {"u": {"inputs": ["x", "v"], "hidden": [4], "outputs": outputs,
                               "input_bounds": [[-1, 1], [-1, 1]], "weights": "u.h5"}},
            "dynamics": {"x": "v", "v": "u[0]"}, "initial_state": {"x": 0.5, "v": 0.0}, "event": {"time": 1.0},
            "expansion": {"variables": ["x"], "order": 1},
            "training": {"mode": "cloning", "data": {"file": "bc.h5"}, "epochs": 1}}
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(case))
    return p


def test_cloning_data_declaring_more_than_the_memory_are_refused_before_reading(tmp_path):
    p = _cloning_case(tmp_path, 1)
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        f.create_dataset("inputs", shape=(10**10, 2), dtype="f8", chunks=(1024, 2), fillvalue=0.0)
        f["outputs"] = np.zeros((10, 1))
    assert_one_line_error(run("train", p), 2, "training.data.file", "declares shape (10000000000, 2)")
    assert not (tmp_path / "u.h5").exists()


def _arcs(edit):
    def write(path):
        t = np.linspace(0, 2, 11)
        with h5py.File(path, "w") as f:
            g = f.create_group("arcs/a0")
            g["t"], g["x"], g["y"] = t, np.exp(-0.5 * t), 0.5 * t
            edit(f)
    return write


def _replace(f, name, data):
    del f[name]
    f[name] = data


@pytest.mark.parametrize("write,words", [
    # each was an internal error (IndexError, ValueError, UFuncTypeError, AxisError, TypeError, ...)
    (_arcs(lambda f: _replace(f, "arcs/a0/x", np.ones(5))), ["/arcs/a0/x has 5 values for 11 times"]),
    (_arcs(lambda f: _replace(f, "arcs/a0/x", np.ones((11, 2)))), ["/arcs/a0/x is 2-D", "1-D dataset of real numbers"]),
    (_arcs(lambda f: _replace(f, "arcs/a0/t", np.array([b"0"] * 11))), ["/arcs/a0/t is 1-D of dtype |S1"]),
    (_arcs(lambda f: _replace(f, "arcs/a0/x", np.ones(11) * (1 + 1j))), ["/arcs/a0/x is 1-D of dtype complex128"]),
    (_arcs(lambda f: _replace(f, "arcs/a0/y", np.ones(11, dtype=bool))), ["/arcs/a0/y is 1-D of dtype bool"]),
    (_arcs(lambda f: _replace(f, "arcs/a0/x", 1.0)), ["/arcs/a0/x is 0-D"]),
    (_arcs(lambda f: (f.__delitem__("arcs/a0/t"), f.create_group("arcs/a0/t"))), ["/arcs/a0/t is a group"]),
    (_arcs(lambda f: (f.__delitem__("arcs"), f.create_dataset("arcs", data=np.ones(3)))), ["has no group /arcs"]),
    (_arcs(lambda f: f.__delitem__("arcs/a0")), ["/arcs holds no arc"]),  # was 'held_out: holds out every arc'
    (lambda path: path.write_bytes(b"not an HDF5 file at all\n"), ["not an HDF5 file"]),
])
def test_malformed_trajectory_files_are_one_line_errors(tmp_path, write, words):
    case = _small_fit(tmp_path, data={"file": "d.h5"})
    write(tmp_path / "d.h5")
    assert_one_line_error(run("train", case, "--force"), 2, "training.data.file", *words)


def test_a_training_table_that_is_not_utf8_is_a_one_line_error(tmp_path):
    case = _small_fit(tmp_path)
    (tmp_path / "d.csv").write_bytes("t,x,y\n0,1,0\n1,0.6,0.2 # caf\xe9\n".encode("latin-1"))
    assert_one_line_error(run("train", case, "--force"), 2, "training.data.file", "not UTF-8 text", "byte 0xe9")


@pytest.mark.parametrize("target", ["directory", "/dev/zero"])
def test_a_directory_or_device_where_a_file_belongs_is_named_as_such(tmp_path, target):
    """They were 'not found' (or read forever)."""
    where = str(tmp_path) if target == "directory" else target
    case = _small_fit(tmp_path, data={"file": where})
    assert_one_line_error(run("train", case, "--force"), 2, "training.data.file", "is not a regular file")
    c = yaml.safe_load((CASES / "kepler_sphere" / "neural.yaml").read_text())
    c["networks"]["h"]["weights"] = where
    p = tmp_path / "n.yaml"
    p.write_text(yaml.safe_dump(c))
    assert_one_line_error(run("expand", p, "-o", tmp_path / "o.h5"), 2, "weights", "is not a regular file")


def test_an_empty_outputs_list_is_refused_by_the_schema(tmp_path):
    """outputs: [] loaded, then expand failed with an internal IndexError."""
    c = yaml.safe_load((CASES / "kepler_sphere" / "case.yaml").read_text())
    c["outputs"] = []
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(c))
    assert_one_line_error(run("expand", p, "-o", tmp_path / "o.h5"), 2, "outputs", "at least 1")


def test_samples_from_a_setting_are_named_as_the_setting(tmp_path):
    """settings.validate.samples 1e12 was reported as '--samples: got ...', a flag never given."""
    c = yaml.safe_load((CASES / "kepler_sphere" / "case.yaml").read_text())
    c.setdefault("settings", {}).setdefault("validate", {})["samples"] = 10**12
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(c))
    ett = tmp_path / "k.h5"
    assert run("expand", p, "-o", ett, "-q").exit_code == 0
    r = run("validate", p, ett)
    assert_one_line_error(r, 2, "settings.validate.samples", "got 1000000000000")
    assert "--samples" not in r.stderr.split("GiB")[0]


def test_datasets_each_under_the_limit_but_over_it_together_are_refused(tmp_path):
    """inputs and outputs of 0.3 x the machine's memory each (with their float64 copies): each
    passed a per-dataset check, together they were 90% of the memory (a review's 1.7 KB file)."""
    import os

    have = float(os.sysconf("SC_PAGE_SIZE")) * float(os.sysconf("SC_PHYS_PAGES"))
    n = int(0.3 * have / 32)  # 2 columns x 8 bytes x 2 copies
    p = _cloning_case(tmp_path, 2)
    with h5py.File(tmp_path / "bc.h5", "w") as f:
        for k in ("inputs", "outputs"):
            f.create_dataset(k, shape=(n, 2), dtype="f8", chunks=(1024, 2), fillvalue=0.0)
    assert_one_line_error(run("train", p), 2, "training.data.file", "with what is read with it")
    assert not (tmp_path / "u.h5").exists()
