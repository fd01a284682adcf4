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

DATA_V1 = __import__("pathlib").Path(__file__).parent / "data" / "ett_format_v1.h5"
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


# --- a second review (format and API): every dataset shape-checked before it is read, the
# --- boundary block reordered and checked like /coefficients, names, /case, pinned outputs,
# --- and the piecewise reader as strict as the single-map one


def _replace(f, name, data):
    del f[name]
    f[name] = data


@pytest.mark.parametrize("name,shape", [("nominal/inputs", (4000, 4000)), ("boundary/coefficients", (4000, 4000))])
def test_every_declared_dataset_is_shape_checked_before_it_is_read(ett_file, tmp_path, name, shape):
    """An 18 KB file declaring a 4000 x 4000 /boundary/coefficients was read (128 MB; 3.2 GB at
    20,000 x 20,000) and accepted; a huge /nominal/inputs was read before it was refused."""
    p = _copy(ett_file, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        if name.startswith("boundary"):
            f["boundary/outputs"] = np.array(["u"], dtype="S")
        elif name in f:
            del f[name]
        f.create_dataset(name, shape=shape, dtype="f8", chunks=(100, 100), fillvalue=0.5)
    assert p.stat().st_size < 100_000
    t = time.perf_counter()
    with pytest.raises(FileFormatError, match=rf"/{name} has shape \(4000, 4000\), expected"):
        read_ett(p)
    assert time.perf_counter() - t < 2.0


def _with_boundary(tmp_path):
    """A map with a boundary block (two unknowns as polynomials) written by ett's writer."""
    m = read_ett(DATA_V1)
    rng = np.random.default_rng(5)
    m.attrs["boundary_solution"] = {"outputs": ["u1", "u2"], "coefficients": rng.normal(size=(2, m.basis.n_terms))}
    p = tmp_path / "b.h5"
    write_ett(m, p)
    return p, m


def test_the_boundary_block_is_reordered_with_the_exponents(tmp_path):
    """The spec: /boundary/coefficients uses "the same variables and exponents as /coefficients";
    a writer's permuted exponents reordered /coefficients only (the unknowns came out wrong)."""
    p, m = _with_boundary(tmp_path)
    perm = np.random.default_rng(0).permutation(m.basis.n_terms)
    with h5py.File(p, "a") as f:
        for name in ("exponents", "coefficients", "boundary/coefficients"):
            data = f[name][()]
            _replace(f, name, data[perm] if name == "exponents" else data[:, perm])
    r = read_ett(p)
    assert np.array_equal(r.coefficients, m.coefficients)
    assert np.array_equal(r.attrs["boundary_solution"]["coefficients"], m.attrs["boundary_solution"]["coefficients"])


@pytest.mark.parametrize("edit,words", [
    (lambda f: _replace(f, "boundary/coefficients", f["boundary/coefficients"][()][:, :10]),
     r"/boundary/coefficients has shape \(2, 10\), expected \(2, 35\)"),  # was an internal error in validate
    (lambda f: _replace(f, "boundary/outputs", np.array(["u1", "u1"], dtype="S")), "/boundary/outputs names 'u1' twice"),
])
def test_a_malformed_boundary_block_is_refused(tmp_path, edit, words):
    p, _ = _with_boundary(tmp_path)
    with h5py.File(p, "a") as f:
        edit(f)
    with pytest.raises(FileFormatError, match=words):
        read_ett(p)


@pytest.mark.parametrize("data,words", [
    ("xk", r"/variables has shape \(\), expected \(N,\)"),  # was read as the names '120', '107'
    (np.array([1.0, 2.0]), "/variables must hold strings, got dtype float64"),
    (np.array(["x", ""], dtype="S"), "/variables holds an empty name"),
])
def test_names_must_be_a_list_of_non_empty_strings(tmp_path, data, words):
    p = _copy(DATA_V1, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        _replace(f, "variables", data if not isinstance(data, str) else np.array(data, dtype=h5py.string_dtype()))
    with pytest.raises(FileFormatError, match=words):
        read_ett(p)


def test_a_missing_format_version_is_named(tmp_path):
    p = _copy(DATA_V1, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        del f.attrs["format_version"]
    with pytest.raises(FileFormatError, match="missing root attribute 'format_version'"):  # was "invalid ... -1"
        read_ett(p)


@pytest.mark.parametrize("edit", [
    lambda g: g.create_dataset("sub/deep", data="x"),  # a nested group: the whole file was refused
    lambda g: g.create_dataset("yaml", data=np.arange(3.0)),  # an array: an internal error in the CLI
    lambda g: g.create_dataset("yaml", data=1.5),
    lambda g: g.create_dataset("yaml", data="name: c\nsettings: [1, 2]\n", dtype=h5py.string_dtype()),
])
def test_what_case_holds_besides_a_yaml_string_is_skipped(ett_file, tmp_path, edit):
    """/case is provenance: members this reader does not know are optional additions it skips
    (docs/ett-format.md, Versioning); settings that are not a mapping are not used."""
    p = _copy(ett_file, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        if "case" in f:
            del f["case"]
        edit(f.create_group("case"))
    r = run("propagate", p, "-q")
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output


def test_a_pinned_output_that_varies_is_refused(tmp_path):
    """propagate --at reported the pinned constant, eval and the API the polynomial."""
    p = _copy(DATA_V1, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        f["metadata"].attrs["pinned_outputs"] = '["x"]'
    with pytest.raises(FileFormatError, match="pinned_outputs names 'x', but /coefficients give it nonzero"):
        read_ett(p)


def test_nominal_outputs_that_are_not_the_constant_coefficients_are_refused(tmp_path):
    """The spec says /nominal/outputs equals coefficients[:, 0]; both are read (nominal.<output>
    and --at use the first, moments the second): a file where they differed gave P[y < nominal.y]
    = 1 for a true 0.47. Another writer's rounding (1e-15 relative) is still read."""
    p = _copy(DATA_V1, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        nout = f["nominal/outputs"][()]
        _replace(f, "nominal/outputs", nout * (1 + 1e-15))
    read_ett(p)
    with h5py.File(p, "a") as f:
        nout[1] += 1.0
        _replace(f, "nominal/outputs", nout)
    with pytest.raises(FileFormatError, match=r"/nominal/outputs\[1\] .* but the constant coefficient"):
        read_ett(p)


def test_names_that_expressions_would_read_as_others_are_refused(tmp_path):
    """An output named 'ｘ' (fullwidth) could not be named in `prob`, and beside a 'x' it read x's."""
    p = _copy(DATA_V1, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        names = [n.decode() if isinstance(n, bytes) else n for n in f["outputs"][()]]
        names[0] = "ｘ"
        _replace(f, "outputs", np.array(names, dtype=h5py.string_dtype()))
    with pytest.raises(FileFormatError, match="holds 'ｘ', which expressions read as 'x'"):
        read_ett(p)


def test_the_uncertainty_of_an_ett_file_is_named_with_the_file(ett_file, tmp_path):
    p = _copy(ett_file, tmp_path / "t.h5")
    with h5py.File(p, "a") as f:
        _replace(f, "uncertainty", np.array('{"q": {"distribution": "normal", "std": 0.1}}',
                                            dtype=h5py.string_dtype()))
    assert_one_line_error(run("propagate", p), 2, f"{p}: /uncertainty.q", "not an expansion variable")


@pytest.mark.parametrize("edit,words", [
    (lambda f: _replace(f, "boxes/coefficients", f["boxes/coefficients"][()] * (1 + 1j)),
     "/boxes/coefficients must hold real numbers, got dtype complex128"),  # the imaginary part was dropped
    (lambda f: _replace(f, "boxes/coefficients", f["boxes/coefficients"][()] > 0), "must hold real numbers, got dtype bool"),
    (lambda f: _replace(f, "exponents", f["exponents"][()] + 0.5), "/exponents must hold integers"),  # truncated
    (lambda f: f.attrs.__setitem__("order", "3"), "root attribute order = '3' is not an integer"),
    (lambda f: f.attrs.__setitem__("order", 3.5), "root attribute order = 3.5 is not an integer"),
    (lambda f: _replace(f, "boxes/depth", f["boxes/depth"][()] + 0.5), "/boxes/depth must hold integers"),
    (lambda f: f["metadata"].attrs.__setitem__("pinned_outputs", '["nope"]'), "pinned_outputs is"),
    (lambda f: _replace(f, "boxes/open_low", np.full(f["boxes/open_low"].shape, 2, dtype=np.int8)), "must hold 0 or 1"),
])
def test_the_piecewise_reader_refuses_what_the_single_map_reader_refuses(tmp_path, edit, words):
    p = _piecewise(tmp_path)
    with h5py.File(p, "a") as f:
        if "metadata" not in f:
            f.create_group("metadata")
        edit(f)
    with pytest.raises(FileFormatError, match=words):
        read_ett(p, piecewise=True)


def test_open_ends_only_at_the_outer_bounds_of_normal_latents_and_all_of_them(tmp_path):
    """An inner box marked open overlapped the tail box (its probability counted twice: the mean
    moved); a file with no open ends sent tail samples to no box ("overflow ..."). Box 1 spans
    latent 1 (normal) entirely; box 00 is the low half of latent 0 (uniform) and of latent 1."""
    for edit, words in (
        (lambda lo: lo.__setitem__((1, 1), 1), "box 1 is open_low along latent 1"),  # box 01: inner side
        (lambda lo: lo.__setitem__((0, 0), 1), "box 0 is open_low along latent 0 (uniform)"),
        (lambda lo: lo.__setitem__((2, 1), 0), "box 2 lies at the outer low bound of normal latent 1 but is not"),
    ):
        d = tmp_path / words[:5].replace(" ", "_")
        d.mkdir()
        p = _piecewise(d)
        with h5py.File(p, "a") as f:
            olo = f["boxes/open_low"][()]
            edit(olo)
            f["boxes/open_low"][...] = olo
        with pytest.raises(FileFormatError, match=__import__("re").escape(words)):
            read_ett(p, piecewise=True)


def test_exact_moments_of_a_piecewise_map_through_the_api(tmp_path):
    """ettcli.moments on read_ett(path, piecewise=True) raised a raw numpy error; it is the sum
    over the boxes, as ett propagate computes it (and takes only the map's own uncertainty)."""
    import ettcli
    from ettcli.splitting.piecewise import piecewise_moments

    pm = read_ett(_piecewise(tmp_path), piecewise=True)
    m = ettcli.moments(pm, max_moment=3)
    ref = piecewise_moments(pm, max_moment=3)
    np.testing.assert_array_equal(m["mean"], ref["mean"])
    np.testing.assert_array_equal(m["skewness"], ref["skewness"])
