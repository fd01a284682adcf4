"""`ett info`, `ett eval` and `ett --version`."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import run
from conftest import harmonic
from ettcli import __version__
from ettcli.io.ettfile import read_ett

FIXTURE = Path(__file__).resolve().parent / "data" / "ett_format_v1.h5"


@pytest.fixture(scope="module")
def linear_map(tmp_path_factory):
    """Harmonic oscillator at the fixed time 1.3 in (x, v): the flow is linear, so the
    order-4 map is exact and its values have a closed form."""
    d = tmp_path_factory.mktemp("lin")
    (d / "case.yaml").write_text(yaml.safe_dump(harmonic(event={"time": 1.3},
                                                         expansion={"variables": ["x", "v"], "order": 4})))
    assert run("expand", d / "case.yaml", "-o", d / "lin.h5", "-q").exit_code == 0
    return d / "lin.h5"


def _closed_form(d):
    w, t = math.sqrt(2.5), 1.3
    x0, v0 = 0.3 + d[:, 0], 1.1 + d[:, 1]
    return np.c_[x0 * math.cos(w * t) + v0 / w * math.sin(w * t), -x0 * w * math.sin(w * t) + v0 * math.cos(w * t)]


def test_version():
    r = run("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"ett {__version__}"
    p = subprocess.run([sys.executable, "-m", "ettcli", "--version"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == f"ett {__version__}" and not p.stderr


def test_info_reports_what_h5py_reads(tmp_path):
    r = run("info", FIXTURE, "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    with h5py.File(FIXTURE) as f:  # the reference: the file read directly
        assert info["format"] == f.attrs["format"] and info["format_version"] == int(f.attrs["format_version"])
        assert info["kind"] == f.attrs["kind"] and info["order"] == int(f.attrs["order"])
        assert info["variables"] == list(f["variables"].asstr()[()])
        assert info["outputs"] == list(f["outputs"].asstr()[()])
        assert list(info["nominal_inputs"].values()) == f["nominal/inputs"][()].tolist()
        assert list(info["nominal_outputs"].values()) == f["nominal/outputs"][()].tolist()
        assert info["terms"] == f["coefficients"].shape[1]
        for k in ("case_name", "case_sha256", "created", "ettcli_version", "heyoka_version"):
            assert info["provenance"][k] == f.attrs[k]
        assert info["metadata"]["t_event"] == f["metadata"].attrs["t_event"]
        assert info["uncertainty"] == json.loads(f["uncertainty"].asstr()[()])
    assert info["case_yaml_embedded"] is True
    text = run("info", FIXTURE)
    assert text.exit_code == 0
    for word in ("event map of order 4", "3 variables", "format ett version 1", info["provenance"]["case_sha256"],
                 "t_event", "0.7359691310071157"):
        assert word in text.stdout, word
    # through a pipe
    r = run("info", "-", "--json", input=FIXTURE.read_bytes())
    assert r.exit_code == 0 and json.loads(r.stdout)["variables"] == info["variables"]


def test_eval_csv_matches_the_closed_form_and_the_map(linear_map, tmp_path):
    rng = np.random.default_rng(7)
    d = rng.normal(scale=[0.05, 0.1], size=(50, 2))
    pts = tmp_path / "p.csv"
    # columns in another order than the file's variables: the header decides
    pts.write_text("v,x\n" + "".join(f"{float(b)!r},{float(a)!r}\n" for a, b in d))
    out = tmp_path / "o.csv"
    r = run("eval", linear_map, pts, "-o", out)
    assert r.exit_code == 0, r.output
    lines = out.read_text().splitlines()
    m = read_ett(linear_map)
    assert lines[0].split(",") == m.outputs
    vals = np.array([[float(c) for c in l.split(",")] for l in lines[1:]])
    # 17 significant digits: the CSV holds EttMap.evaluate's values bit for bit
    assert np.array_equal(vals, m.evaluate(d))
    # the independent reference: the linear flow's closed form. The map's coefficients come
    # from an integration at machine-epsilon tolerance; 1e-13 of values of size ~1 leaves
    # ~200x room over the error measured (5.6e-16), while any wrong coefficient shows at >= 1e-4.
    i = [m.outputs.index("x"), m.outputs.index("v")]
    assert np.abs(vals[:, i] - _closed_form(d)).max() < 1e-13


@pytest.mark.parametrize("fmt", ["npy", "h5"])
def test_eval_npy_and_hdf5_round_trip(fmt, tmp_path):
    m = read_ett(FIXTURE)
    d = np.random.default_rng(3).normal(scale=[0.01, 0.02, 0.05], size=(20, 3))
    pts = tmp_path / f"p.{fmt}"
    if fmt == "npy":
        np.save(pts, d)
    else:
        with h5py.File(pts, "w") as f:  # columns named, in another order
            f["points"] = d[:, [2, 0, 1]]
            f.create_dataset("variables", data=np.array(["k", "x", "v"], dtype=h5py.string_dtype()))
    out = tmp_path / f"o.{fmt}"
    r = run("eval", FIXTURE, pts, "-o", out)
    assert r.exit_code == 0, r.output
    if fmt == "npy":
        vals = np.load(out, allow_pickle=False)
    else:
        with h5py.File(out) as f:
            vals = f["values"][()]
            assert list(f["outputs"].asstr()[()]) == m.outputs
            assert list(f["variables"].asstr()[()]) == m.variables
            assert np.array_equal(f["points"][()], d)
    assert vals.shape == (20, len(m.outputs)) and np.array_equal(vals, m.evaluate(d))
    # an existing output needs --force; with it, the file is replaced
    before = out.read_bytes()
    r = run("eval", FIXTURE, pts, "-o", out)
    assert r.exit_code == 2 and "--force" in r.stderr and out.read_bytes() == before
    assert run("eval", FIXTURE, pts, "-o", out, "--force").exit_code == 0
    assert not list(tmp_path.glob(".o.*"))  # no temporary left


def test_eval_to_stdout(tmp_path):
    m = read_ett(FIXTURE)
    np.save(tmp_path / "p.npy", np.zeros((2, 3)))
    r = run("eval", FIXTURE, tmp_path / "p.npy", "-o", "-")
    assert r.exit_code == 0, r.output
    rows = list(io.StringIO(r.stdout))
    assert rows[0].strip() == ",".join(m.outputs)
    assert np.array_equal(np.array([[float(c) for c in rows[1].split(",")]]), m.nominal_outputs[None])


def test_info_and_eval_take_quiet_as_every_command_does(tmp_path):
    """`-q` on every command, so that a pipeline can pass it to all of them (info and eval
    refused it as an unknown option); stdout is the same with it."""
    np.save(tmp_path / "p.npy", np.zeros((2, 3)))
    for args in (("info", FIXTURE), ("eval", FIXTURE, tmp_path / "p.npy", "-o", "-")):
        plain, quiet = run(*args), run(*args, "-q")
        assert plain.exit_code == 0 and quiet.exit_code == 0, quiet.output
        assert quiet.stdout == plain.stdout
