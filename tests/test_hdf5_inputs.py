"""HDF5 inputs are read as data inside the file, of the size their datasets should have
(ettcli/hdf5_safety.py), and ETT files are checked before they are used. Each case here was
found by a review: ett read another file's bytes (external link, virtual dataset, external
storage), read a declared 3 GB dataset from a 17 KB file, built a basis of C(72, 32) terms, read
the wrong column of a repeated output name, or summed a piecewise map's overlapping boxes twice."""

from __future__ import annotations

import time

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_one_line_error, run
from conftest import harmonic
from ettcli.errors import FileFormatError, InputError
from ettcli.io.config import NetworkSpec
from ettcli.io.ettfile import read_ett, write_ett
from ettcli.model.networks import load_weights, save_weights, siren_init

SPEC = NetworkSpec(inputs=["x", "v"], hidden=[4], outputs=1, activation="tanh", input_bounds=[[-1, 1], [-1, 1]])


def _weights(path):
    save_weights(path, siren_init(SPEC, np.random.default_rng(0)))
    return path


@pytest.mark.parametrize("how", ["external link", "virtual dataset", "external storage"])
def test_weights_that_point_outside_their_file_are_refused(tmp_path, how):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["W0"] = np.ones((4, 2))
    raw = tmp_path / "raw.bin"
    raw.write_bytes(np.ones(8).tobytes())
    w = _weights(tmp_path / "w.h5")
    with h5py.File(w, "a") as f:
        del f["W0"]
        if how == "external link":
            f["W0"] = h5py.ExternalLink(str(other), "/W0")
        elif how == "virtual dataset":
            layout = h5py.VirtualLayout(shape=(4, 2), dtype="f8")
            layout[:] = h5py.VirtualSource(str(other), "W0", shape=(4, 2))
            f.create_virtual_dataset("W0", layout)
        else:
            f.create_dataset("W0", shape=(4, 2), dtype="f8", external=[(str(raw), 0, 64)])
    words = {"external link": "external link", "virtual dataset": "virtual dataset",
             "external storage": "external file"}[how]
    with pytest.raises(InputError, match=f"{words}.*only what is inside the file"):
        load_weights(SPEC, w, "networks.u.weights")


def test_a_huge_declared_dataset_is_refused_by_its_shape_before_it_is_read(tmp_path):
    """20,000 x 20,000 with a fill value: a small file, 3.2 GB to read. Refused at once."""
    w = _weights(tmp_path / "w.h5")
    with h5py.File(w, "a") as f:
        del f["W0"]
        f.create_dataset("W0", shape=(20000, 20000), dtype="f8", chunks=(100, 100), fillvalue=0.5)
    assert w.stat().st_size < 100_000
    t = time.perf_counter()
    with pytest.raises(InputError, match=r"layer 0: W0 has shape \(20000, 20000\), expected \(4, 2\)"):
        load_weights(SPEC, w, "networks.u.weights")
    assert time.perf_counter() - t < 5.0  # nothing read (reading it took 22 s and 3.4 GB)


@pytest.fixture(scope="module")
def ett_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("h5")
    (d / "case.yaml").write_text(yaml.safe_dump(harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01}})))
    assert run("expand", d / "case.yaml", "-o", d / "m.h5", "-q").exit_code == 0
    return d / "m.h5"


def _copy(src, dst):
    dst.write_bytes(src.read_bytes())
    return dst


def test_an_ett_file_declaring_a_huge_basis_is_refused_at_once(ett_file, tmp_path):
    p = _copy(ett_file, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        del f["variables"]
        f["variables"] = np.array([f"v{i}" for i in range(40)], dtype="S")
        f.attrs["order"] = 32
    t = time.perf_counter()
    with pytest.raises(FileFormatError, match="40 variables at order 32 would be .* terms"):
        read_ett(p)
    assert time.perf_counter() - t < 5.0


def test_an_ett_file_with_a_repeated_output_name_is_refused(ett_file, tmp_path):
    p = _copy(ett_file, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        names = [v.decode() if isinstance(v, bytes) else v for v in f["outputs"][()]]
        del f["outputs"]
        f["outputs"] = np.array([names[0]] * len(names), dtype="S")
    assert_one_line_error(run("propagate", p, "--prob", f"{names[0]} < 0.9"), 2, "/outputs", f"{names[0]!r} twice")


def test_an_ett_file_whose_coefficients_live_in_another_file_is_refused(ett_file, tmp_path):
    other = _copy(ett_file, tmp_path / "other.h5")
    p = _copy(ett_file, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        del f["coefficients"]
        f["coefficients"] = h5py.ExternalLink(str(other), "/coefficients")
    assert_one_line_error(run("propagate", p), 2, "/coefficients is an external link")


def _piecewise(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_splitting import _synthetic

    pm = _synthetic(["uniform", "normal"], np.array([[1.0, 0.0], [0.2, 0.5]]), np.zeros(2), np.random.default_rng(3))
    p = tmp_path / "pw.h5"
    write_ett(pm, p)
    return p


@pytest.mark.parametrize("edit,words", [
    (lambda lo, hi: hi.__setitem__((0, 0), hi[0, 0] + 0.3), "overlap"),  # box 00 reaches into box 1
    (lambda lo, hi: hi.__setitem__((0, 0), hi[0, 0] - 0.3), "a gap"),  # box 00 stops short of box 1
    (lambda lo, hi: lo.__setitem__((1, 1), np.nan), "non-finite"),
])
def test_a_piecewise_file_whose_boxes_do_not_tile_their_domain_is_refused(tmp_path, edit, words):
    p = _piecewise(tmp_path)
    assert read_ett(p, piecewise=True).piecewise
    with h5py.File(p, "a") as f:
        lo, hi = f["boxes/latent_low"][()], f["boxes/latent_high"][()]
        edit(lo, hi)
        f["boxes/latent_low"][...] = lo
        f["boxes/latent_high"][...] = hi
    with pytest.raises(FileFormatError, match=words):
        read_ett(p, piecewise=True)


def test_a_piecewise_dataset_of_the_wrong_length_is_a_format_error(tmp_path):
    """It was an internal IndexError."""
    p = _piecewise(tmp_path)
    with h5py.File(p, "a") as f:
        d = f["boxes/depth"][()]
        del f["boxes/depth"]
        f["boxes/depth"] = d[:-1]
    with pytest.raises(FileFormatError, match=r"/boxes/depth has shape \(2,\), expected \(3,\)"):
        read_ett(p, piecewise=True)
