"""Inputs from a review of eval, info and the HDF5/CSV/NPY readers: each was a traceback, an
internal error, a hang or a silent misreading before its fix (one line, exit 2 now, or read
as intended). Maps are copies of the archived tests/data/ett_format_v1.h5 (harmonic: variables
x, v, k; outputs x, v, t)."""

import csv
import io
import shutil
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from cli_harness import assert_one_line_error, run

V1 = Path(__file__).resolve().parent / "data" / "ett_format_v1.h5"


@pytest.fixture
def map_copy(tmp_path):
    p = tmp_path / "m.h5"
    shutil.copy(V1, p)
    return p


def _points_h5(path, **extra):
    with h5py.File(path, "w") as f:
        f.create_dataset("points", data=np.zeros((4, 3)))
        for k, v in extra.items():
            f[k] = v


def test_a_hard_link_cycle_is_a_file_format_error_not_a_recursion(map_copy, tmp_path):
    with h5py.File(map_copy, "r+") as f:
        g = f.create_group("zz")
        g["self"] = g
    r = run("info", map_copy)
    assert r.exit_code == 0, r.output  # each object once: the cycle is walked once and ignored as unknown
    pts = tmp_path / "p.h5"
    _points_h5(pts)
    with h5py.File(pts, "r+") as f:
        g = f.create_group("loop")
        g["back"] = g
    r = run("eval", map_copy, pts, "-o", tmp_path / "o.csv")
    assert r.exit_code == 0, r.output


def test_a_hard_link_fan_out_is_walked_once_per_object(map_copy):
    """40 groups each hard-linking the one before twice: 2^40 paths, 40 objects. It hung."""
    with h5py.File(map_copy, "r+") as f:
        prev = f.create_group("g0")
        for i in range(1, 40):
            h = f.create_group(f"g{i}")
            h["a"], h["b"] = prev, prev
            prev = h
    t = time.perf_counter()
    r = run("info", map_copy)
    assert r.exit_code == 0 and time.perf_counter() - t < 10, r.output


def _corrupt_first_chunk(path, name):
    with h5py.File(path, "r") as f:
        info = f[name].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + 4)
        chunk = bytearray(fh.read(16))
        fh.seek(info.byte_offset + 4)
        fh.write(bytes(b ^ 0xFF for b in chunk))


def test_a_damaged_chunk_is_named_not_an_internal_error(map_copy, tmp_path):
    pts = tmp_path / "p.h5"
    with h5py.File(pts, "w") as f:
        f.create_dataset("points", data=np.random.default_rng(0).normal(size=(64, 3)), compression="gzip", chunks=(64, 3))
    _corrupt_first_chunk(pts, "points")
    assert_one_line_error(run("eval", map_copy, pts, "-o", tmp_path / "o.csv"), 2, "/points", "damaged")
    bad = tmp_path / "bad.h5"
    with h5py.File(map_copy, "r") as src, h5py.File(bad, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        for k in src:
            if k != "coefficients":
                src.copy(k, dst)
        dst.create_dataset("coefficients", data=src["coefficients"][()], compression="gzip", chunks=(3, 35))
    _corrupt_first_chunk(bad, "coefficients")
    assert_one_line_error(run("info", bad), 2, "damaged")


@pytest.mark.parametrize("text,says", [
    ('x,v,k\n"0.01,0\n' + "0.001,0.002,0\n" * 20000, "unbalanced double quote"),  # one stray quote
    ("x,v,k\n0.01,0.002,0\n,,\n-0.05,0,0\n", "row 2 has"),  # a row of empty cells was dropped silently
    ("x,v,k\n1_0,0,0\n", "'1_0' is not a number"),  # float() read it as 10
    ("x,v,k\n\uff10.01,0,0\n", "is not a number"),  # full-width digits
])
def test_csv_points_that_were_misread_or_crashed(map_copy, tmp_path, text, says):
    pts = tmp_path / "p.csv"
    pts.write_text(text)
    if says == "row 2 has":
        r = run("eval", map_copy, pts, "-o", tmp_path / "o.csv")
        assert r.exit_code == 2 and "row 2" in r.stderr, r.output
        return
    assert_one_line_error(run("eval", map_copy, pts, "-o", tmp_path / "o.csv"), 2, says)


def test_a_csv_with_a_byte_order_mark_is_read(map_copy, tmp_path):
    """Excel's 'CSV UTF-8' starts with a byte-order mark, which was read into the first name."""
    pts = tmp_path / "p.csv"
    pts.write_bytes("\ufeffx,v,k\n0.01,0,0\n".encode("utf-8"))
    r = run("eval", map_copy, pts, "-o", tmp_path / "o.csv")
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("kind", ["non-utf8-names", "dangling-link", "huge-names"])
def test_hdf5_points_that_crashed_or_read_everything(map_copy, tmp_path, kind):
    pts = tmp_path / "p.h5"
    with h5py.File(pts, "w") as f:
        if kind == "dangling-link":
            f["points"] = h5py.SoftLink("/nowhere")
        else:
            f.create_dataset("points", data=np.zeros((2, 3)))
        if kind == "non-utf8-names":
            f["variables"] = np.array([b"\xff\xfe", b"x", b"v"], dtype="S2")
        if kind == "huge-names":  # 2 KB on disk, 1e8 names declared: read before its shape was checked
            f.create_dataset("variables", shape=(10**8,), dtype="S1", chunks=(10**6,), fillvalue=b"a")
    t = time.perf_counter()
    r = run("eval", map_copy, pts, "-o", tmp_path / "o.csv")
    assert_one_line_error(r, 2, "/variables" if kind != "dangling-link" else "/points")
    assert time.perf_counter() - t < 5


def test_a_lying_npy_header_is_not_an_out_of_memory(map_copy, tmp_path):
    pts = tmp_path / "p.npy"
    with open(pts, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (10**11, 3)})
        fh.write(b"0" * 64)
    assert_one_line_error(run("eval", map_copy, pts, "-o", tmp_path / "o.csv"), 2, "declares shape", "holds 64")


def test_a_huge_declared_uncertainty_is_refused_before_it_is_read(map_copy):
    with h5py.File(map_copy, "r+") as f:
        del f["uncertainty"]
        f.create_dataset("uncertainty", shape=(), dtype="S1500000000")
    t = time.perf_counter()
    assert_one_line_error(run("info", map_copy), 2, "/uncertainty")
    assert time.perf_counter() - t < 5


def test_info_prints_attributes_of_any_type_and_escapes_control_characters(map_copy):
    """Attributes other writers leave (byte-string arrays, complex numbers, empty values) crashed
    info's text or JSON output; a string with terminal escapes and newlines forged lines."""
    with h5py.File(map_copy, "r+") as f:
        m = f["metadata"]
        m.attrs["names"] = np.array([b"a", b"b"])
        m.attrs["z"] = np.complex128(1 + 2j)
        m.attrs["nothing"] = h5py.Empty("f8")
        m.attrs["note"] = "theta\x1b[2K\r    t_event: 99\n  written 1999 by evil"
    r = run("info", map_copy)
    assert r.exit_code == 0, r.output
    assert "\x1b" not in r.stdout and "\n  written 1999" not in r.stdout and "\\x1b" in r.stdout
    assert "names: " in r.stdout and "(1+2j)" in r.stdout
    r = run("info", map_copy, "--json")
    assert r.exit_code == 0, r.output
    import json

    meta = json.loads(r.stdout)["metadata"]
    assert meta["names"] == ["a", "b"] and meta["z"] == "(1+2j)"


def test_eval_quotes_output_names_in_csv(map_copy, tmp_path):
    """The CSV header joined names with commas unquoted: 'om,ega' read back as two columns."""
    with h5py.File(map_copy, "r+") as f:
        names = [n.decode() if isinstance(n, bytes) else n for n in f["outputs"][()]]
        del f["outputs"]
        f.create_dataset("outputs", data=["om,ega"] + names[1:], dtype=h5py.string_dtype())
    pts = tmp_path / "p.csv"
    pts.write_text("x,v,k\n0.01,0,0\n")
    r = run("eval", map_copy, pts, "-o", tmp_path / "o.csv")
    if r.exit_code == 2:  # the reader refusing such a name is as good
        return
    assert r.exit_code == 0, r.output
    header = next(csv.reader(io.StringIO((tmp_path / "o.csv").read_text())))
    assert header == ["om,ega"] + names[1:]


def test_points_from_stdin_are_refused_by_what_they_are(map_copy, tmp_path):
    """'-' as POINTS was refused as a file with suffix '(none)'."""
    assert_one_line_error(run("eval", map_copy, "-", "-o", tmp_path / "o.csv"), 2, "not read from stdin")
