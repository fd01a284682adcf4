"""The ETT file format (docs/ett-format.md): round trip, back-compat, and refusals."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import harmonic
from ettcli import build_system, expand, load_case
from ettcli.errors import FileFormatError
from ettcli.io.ettfile import FORMAT_VERSION, read_ett, write_ett

DATA = Path(__file__).parent / "data"


def test_roundtrip_preserves_everything(write_case, tmp_path):
    case = load_case(write_case(harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01}})))
    m = expand(build_system(case))
    write_ett(m, tmp_path / "m.h5", extra={"case/yaml": case.text})
    r = read_ett(tmp_path / "m.h5")
    assert (r.variables, r.outputs, r.kind, r.order) == (m.variables, m.outputs, m.kind, m.order)
    assert np.array_equal(r.coefficients, m.coefficients)
    assert np.array_equal(r.nominal_outputs, m.nominal_outputs)
    assert r.uncertainty["x"].std == 0.01
    assert r.attrs["_extra"]["case/yaml"] == case.text
    with h5py.File(tmp_path / "m.h5") as f:
        for key in ("format", "format_version", "kind", "order", "case_name", "case_sha256", "created",
                    "ettcli_version", "heyoka_version"):
            assert key in f.attrs, key
        assert f.attrs["format"] == "ett" and f.attrs["format_version"] == 1  # single maps stay version 1
        assert f.attrs["case_sha256"] == case.sha256
        assert (f["exponents"][0] == 0).all()  # the zero multi-index first
        assert f["exponents"].shape == (35, 3) and f["coefficients"].shape == (3, 35)


def test_reads_the_committed_version_1_file():
    m = read_ett(DATA / "ett_format_v1.h5")
    assert m.kind == "event" and m.order == 4 and m.variables == ["x", "v", "k"]
    x0, v0, k = 0.3, 1.1, 2.5
    np.testing.assert_allclose(m.nominal_outputs[[0, 2]],
                               [np.sqrt(x0**2 + v0**2 / k), np.arctan2(v0 / np.sqrt(k), x0) / np.sqrt(k)], rtol=1e-14)
    # a first-order coefficient against its closed form: d x_f / d x0 = x0 / x_f
    assert abs(m.coefficients[0, 1] - x0 / np.sqrt(x0**2 + v0**2 / k)) < 1e-13
    assert m.uncertainty["v"].bounds == (-0.02, 0.02)


def test_reorders_exponents_written_in_another_order(tmp_path):
    src = DATA / "ett_format_v1.h5"
    m = read_ett(src)
    p = tmp_path / "shuffled.h5"
    perm = np.random.default_rng(0).permutation(m.coefficients.shape[1])
    with h5py.File(src) as f, h5py.File(p, "w") as g:
        for k, v in f.attrs.items():
            g.attrs[k] = v
        for name in ("variables", "outputs", "nominal/inputs", "nominal/outputs"):
            g.create_dataset(name, data=f[name][()])
        g.create_dataset("exponents", data=f["exponents"][()][perm])
        g.create_dataset("coefficients", data=f["coefficients"][()][:, perm])
    r = read_ett(p)
    assert np.array_equal(r.coefficients, m.coefficients)


def test_refuses_newer_versions_and_other_files(tmp_path):
    src = DATA / "ett_format_v1.h5"
    newer = tmp_path / "newer.h5"
    newer.write_bytes(src.read_bytes())
    with h5py.File(newer, "a") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(FileFormatError, match="newer than this ett reads"):
        read_ett(newer)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("x", data=[1])
    with pytest.raises(FileFormatError, match="not an ETT file"):
        read_ett(other)
    text = tmp_path / "t.h5"
    text.write_text("hello")
    with pytest.raises(FileFormatError, match="not an HDF5 file"):
        read_ett(text)
    with pytest.raises(FileFormatError, match="not found"):
        read_ett(tmp_path / "missing.h5")
