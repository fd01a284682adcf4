"""Bad flags and bad outputs, table-driven: one ``ett: error:`` line, the exit code, the
words that name the flag, the value and the fix, and nothing written (the test snapshots
every file of the working folder before and after each row: none created, none changed).

Rows are ``(args, code, words)``; ``{d}`` is the working folder, ``{case}`` a harmonic
case with an uncertainty, ``{map}`` the ETT file expanded from it.
"""

from __future__ import annotations

import shlex
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_bad_input, run
from conftest import harmonic


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad-cli")
    case = harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01},
                                 "v": {"distribution": "uniform", "half_width": 0.02}})
    (d / "case.yaml").write_text(yaml.safe_dump(case, sort_keys=False))
    r = run("expand", d / "case.yaml", "-o", d / "map.h5", "-q")
    assert r.exit_code == 0, r.output
    (d / "existing.json").write_text("{}\n")
    (d / "existing.h5").write_bytes(b"not yet an output")
    (d / "afile").write_text("a file, not a directory\n")
    (d / "adir").mkdir()
    (d / "plots_full").mkdir()
    (d / "plots_full" / "histograms.png").write_bytes(b"an earlier figure")
    # points files for `ett eval` (variables x, v, k)
    (d / "ok.csv").write_text("x,v,k\n0.01,0.0,0\n")
    (d / "missing_col.csv").write_text("x,v\n0.01,0\n")
    (d / "unknown_col.csv").write_text("x,v,k,q\n0.01,0,0,1\n")
    (d / "dup_col.csv").write_text("x,v,x,k\n0.01,0,0,0\n")
    (d / "nan.csv").write_text("x,v,k\n0.01,nan,0\n")
    (d / "inf.csv").write_text("x,v,k\n0.01,0,-inf\n")
    (d / "word.csv").write_text("x,v,k\n0.01,abc,0\n")
    (d / "noheader.csv").write_text("0.01,0,0\n0.02,0,0\n")
    (d / "empty.csv").write_text("")
    (d / "headeronly.csv").write_text("x,v,k\n")
    (d / "ragged.csv").write_text("x,v,k\n0.01,0\n")
    (d / "huge.csv").write_text("x,v,k\n1e200,0,0\n")  # x^4 * c overflows: the map gives inf
    np.save(d / "flat.npy", np.zeros(3))
    np.save(d / "cols.npy", np.zeros((4, 2)))
    np.save(d / "complex.npy", np.zeros((2, 3), dtype=complex))
    np.save(d / "bool.npy", np.zeros((2, 3), dtype=bool))
    np.save(d / "object.npy", np.array([[1, "a", None]], dtype=object), allow_pickle=True)
    np.save(d / "nan.npy", np.array([[0.0, np.nan, 0.0]]))
    np.save(d / "norows.npy", np.zeros((0, 3)))
    (d / "garbage.npy").write_bytes(b"not an npy file at all")
    (d / "binary.bin").write_bytes(b"\xff\xfe\x00binary")
    with h5py.File(d / "nopoints.h5", "w") as f:
        f["pts"] = np.zeros((2, 3))
    with h5py.File(d / "cols.h5", "w") as f:
        f["points"] = np.zeros((2, 4))
    with h5py.File(d / "badnames.h5", "w") as f:
        f["points"] = np.zeros((2, 3))
        f.create_dataset("variables", data=np.array(["x", "v", "q"], dtype=h5py.string_dtype()))
    with h5py.File(d / "group.h5", "w") as f:
        f.create_group("points")
    with h5py.File(d / "strings.h5", "w") as f:
        f["points"] = [[b"a", b"b", b"c"]]
    (d / "points.txt").write_text("x,v,k\n0,0,0\n")
    return d


ROWS = [
    # flags: click's usage errors as one line, naming the flag and echoing the value
    ("propagate {map} --samples 0", 2, ["--samples", "'0'", "greater than or equal to 1", "ett propagate --help"]),
    ("propagate {map} --samples abc", 2, ["--samples", "'abc'", "integer"]),
    ("propagate {map} --samples=-3", 2, ["--samples", "'-3'"]),
    ("propagate {map} --max-moment 1", 2, ["--max-moment", "'1'", "greater than or equal to 2"]),
    ("propagate {map} --max-moment 9", 2, ["--max-moment", "'9'", "less than or equal to 8"]),
    ("propagate {map} --bogus", 2, ["--bogus", "no such option", "ett propagate"]),
    ("propagate {map} --jso", 2, ["--jso", "did you mean", "--json"]),
    ("propagate {map} --seed", 2, ["--seed", "requires an argument"]),
    ("propagate {map} --seed -1", 2, ["--seed", "'-1'", "greater than or equal to 0"]),
    ("validate {case} {map} --seed -7", 2, ["--seed", "'-7'"]),
    ("validate {case} {map} -n 1", 2, ["--samples", "'1'", "greater than or equal to 2"]),
    ("propagate", 2, ["FILE", "missing argument"]),
    ("validate {case} {map} -n -5", 2, ["--samples", "'-5'"]),
    ("validate {case} {map} --threads 0", 2, ["--threads", "'0'"]),
    ("validate {case}", 2, ["FILE", "missing argument", "ett validate"]),
    ("expand {case}", 2, ["--output", "missing option", "ett expand"]),
    ("expand {case} -o {d}/o.h5 --order 0", 2, ["--order", "'0'"]),
    ("expand {case} -o {d}/o.h5 --order 13", 2, ["--order", "'13'"]),
    ("expand {case} -o {d}/o.h5 --order two", 2, ["--order", "'two'", "integer"]),
    ("train {case} --epochs 0", 2, ["--epochs", "'0'"]),
    ("eval {map}", 2, ["POINTS", "missing argument"]),
    ("eval {map} {d}/ok.csv", 2, ["--output", "missing option"]),
    ("frobnicate", 2, ["frobnicate", "the commands are", "expand", "validate"]),
    ("propagate {map} --uncertainty {d}/adir", 2, ["--uncertainty", "adir", "cannot be read as a YAML text file"]),
    ("propagate {map} --uncertainty {d}/binary.bin", 2, ["--uncertainty", "cannot be read as a YAML text file"]),
    # outputs: checked before any work; an existing file needs --force
    ("expand {case} -o {d}/existing.h5", 2, ["--output", "existing.h5", "exists", "--force"]),
    ("expand {case} -o {d}/afile/o.h5", 2, ["--output", "afile", "is a file, not a directory"]),
    ("expand {case} -o {d}/afile/sub/o.h5", 2, ["--output", "afile", "is a file, not a directory"]),
    ("expand {case} -o {d}/adir", 2, ["--output", "adir", "is a directory"]),
    ("propagate {map} --json-file {d}/existing.json", 2, ["--json-file", "existing.json", "exists", "--force"]),
    ("propagate {map} --json-file {d}/afile/r.json", 2, ["--json-file", "is a file, not a directory"]),
    ("propagate {map} --json-file {d}/adir", 2, ["--json-file", "is a directory"]),
    ("validate {case} {map} -n 20 --json-file {d}/existing.json", 2, ["--json-file", "exists", "--force"]),
    ("validate {case} {map} -n 20 --json-file {d}/afile/r.json", 2, ["--json-file", "is a file"]),
    ("validate {case} {map} -n 20 --plots {d}/afile", 2, ["--plots", "afile", "is a file"]),
    ("validate {case} {map} -n 20 --plots {d}/afile/figs", 2, ["--plots", "is a file, not a directory"]),
    ("validate {case} {map} -n 20 --plots {d}/plots_full", 2, ["--plots", "histograms.png", "exists", "--force"]),
    ("validate {case} {map} -n 20 --save-samples {d}/existing.h5", 2, ["--save-samples", "exists", "--force"]),
    ("validate {case} {map} -n 20 --save-samples {d}/afile/s.h5", 2, ["--save-samples", "is a file"]),
    ("validate {case} {map} -n 20 --save-samples {d}/adir", 2, ["--save-samples", "is a directory"]),
    ("eval {map} {d}/ok.csv -o {d}/existing.h5", 2, ["--output", "exists", "--force"]),
    ("eval {map} {d}/ok.csv -o {d}/out.txt", 2, ["--output", "'.txt'", ".csv, .npy, .h5", "'-'"]),
    ("eval {map} {d}/ok.csv -o {d}/afile/o.csv", 2, ["--output", "is a file, not a directory"]),
    # validate with its arguments swapped
    ("validate {map} {case}", 2, ["CASE", "swapped", "ett validate {case} {map}"]),
    ("validate {map} {map}", 2, ["CASE", "is an HDF5 file, not a case YAML"]),
    # eval: points that are not what the map takes
    ("eval {map} {d}/missing_col.csv -o {d}/o.csv", 2, ["POINTS", "missing_col.csv", "no column for k"]),
    ("eval {map} {d}/unknown_col.csv -o {d}/o.csv", 2, ["'q'", "not a variable", "x, v, k"]),
    ("eval {map} {d}/dup_col.csv -o {d}/o.csv", 2, ["names x more than once"]),
    ("eval {map} {d}/nan.csv -o {d}/o.csv", 2, ["row 1, variable v", "nan", "not finite"]),
    ("eval {map} {d}/inf.csv -o {d}/o.csv", 2, ["row 1, variable k", "inf", "not finite"]),
    ("eval {map} {d}/word.csv -o {d}/o.csv", 2, ["row 1, column v", "'abc'", "not a number"]),
    ("eval {map} {d}/noheader.csv -o {d}/o.csv", 2, ["not a header", "x,v,k"]),
    ("eval {map} {d}/empty.csv -o {d}/o.csv", 2, ["is empty", "header"]),
    ("eval {map} {d}/headeronly.csv -o {d}/o.csv", 2, ["no points"]),
    ("eval {map} {d}/ragged.csv -o {d}/o.csv", 2, ["row 1 has 2 values", "3 columns"]),
    ("eval {map} {d}/flat.npy -o {d}/o.csv", 2, ["flat.npy", "shape (3,)", "2-D", "reshape(-1, 3)"]),
    ("eval {map} {d}/cols.npy -o {d}/o.csv", 2, ["2 columns", "3 variables", "x, v, k"]),
    ("eval {map} {d}/complex.npy -o {d}/o.csv", 2, ["complex", "real numbers"]),
    ("eval {map} {d}/bool.npy -o {d}/o.csv", 2, ["booleans", "real numbers"]),
    ("eval {map} {d}/object.npy -o {d}/o.csv", 2, ["Python objects"]),
    ("eval {map} {d}/nan.npy -o {d}/o.csv", 2, ["row 1, variable v", "not finite"]),
    ("eval {map} {d}/norows.npy -o {d}/o.csv", 2, ["no points"]),
    ("eval {map} {d}/garbage.npy -o {d}/o.csv", 2, ["not a valid .npy file"]),
    ("eval {map} {d}/nopoints.h5 -o {d}/o.csv", 2, ["no dataset 'points'", "pts"]),
    ("eval {map} {d}/cols.h5 -o {d}/o.csv", 2, ["/points", "4 columns", "3 variables"]),
    ("eval {map} {d}/badnames.h5 -o {d}/o.csv", 2, ["'q'", "not a variable"]),
    ("eval {map} {d}/group.h5 -o {d}/o.csv", 2, ["/points is a group, not a dataset"]),
    ("eval {map} {d}/strings.h5 -o {d}/o.csv", 2, ["/points", "strings", "real numbers"]),
    ("eval {map} {d}/points.txt -o {d}/o.csv", 2, ["POINTS", "'.txt'", ".csv, .npy, .h5"]),
    ("eval {map} {d}/nothere.csv -o {d}/o.csv", 2, ["nothere.csv", "not found"]),
    ("eval {map} {d}/case.yaml -o {d}/o.csv", 2, ["POINTS", "'.yaml'"]),
    ("eval {d}/ok.csv {d}/ok.csv -o {d}/o.csv", 2, ["ok.csv", "not an HDF5 file"]),
    # a deviation so large that the polynomial overflows: a numerical error, never 'inf' as a value
    ("eval {map} {d}/huge.csv -o {d}/o.csv", 3, ["huge.csv", "non-finite", "row 1"]),
]


def _snapshot(d: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("args,code,words", ROWS, ids=[r[0].replace("{", "").replace("}", "") for r in ROWS])
def test_bad_cli_input(work, args, code, words):
    sub = {"d": str(work), "case": str(work / "case.yaml"), "map": str(work / "map.h5")}
    argv = [a.format(**sub) for a in shlex.split(args)]
    before = _snapshot(work)
    assert_bad_input(argv, code, [w.format(**sub) for w in words])
    after = _snapshot(work)
    assert after.keys() == before.keys(), f"created or removed: {set(after) ^ set(before)}"
    changed = [p for p in before if before[p] != after[p]]
    assert not changed, f"changed: {changed}"


def test_train_output_under_a_file_is_refused_before_training(tmp_path):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "w.h5"
    learn = Path(__file__).resolve().parents[1] / "cases" / "lotka_volterra" / "learn.yaml"
    assert_bad_input(["train", learn, "-o", out], 2, ["--output", "is a file, not a directory"], [out])


# ---- a review of the CLI: outputs whose name or form cannot hold what is written, repeated or empty items


@pytest.mark.parametrize("args,words", [
    (["generate", "{gen}", "-o", "-"], ["--output", "'-' is stdout", "HDF5"]),  # wrote a file named '-'
    (["generate", "{gen}", "-o", "{d}/g.csv"], ["--output", "not .csv", ".h5"]),
    (["expand", "{lv}", "-o", "{d}/k.yaml"], ["--output", "not .yaml", ".h5"]),
    (["train", "{lv}", "-o", "{d}/w.csv"], ["--output", "not .csv"]),  # blamed networks.N.weights
    (["propagate", "{map}", "--quantiles", "x", "--levels", "0.1,,0.9"], ["--levels", "empty item"]),
    (["expand", "{lv}", "-o", "{d}/m.h5", "--weights", "N={w}", "--weights", "N={w}"], ["--weights", "given twice"]),
    (["expand", "{lv}", "-o", "{d}/m.h5", "--weights", "N="], ["--weights", "no path"]),
])
def test_outputs_and_items_that_cannot_be_what_they_say(tmp_path, args, words):
    from cli_harness import assert_one_line_error, run
    from conftest import CASES

    lv = CASES / "lotka_volterra" / "learn.yaml"
    m = tmp_path / "k.h5"
    assert run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", m, "-q").exit_code == 0
    w = tmp_path / "w.h5"
    w.write_bytes(b"")
    fill = {"lv": str(lv), "d": str(tmp_path), "map": str(m), "w": str(w),
            "gen": str(CASES / "drone_racing" / "case.yaml")}
    r = run(*[a.format(**fill) for a in args])
    assert_one_line_error(r, 2, *words)
    assert not (tmp_path / "-").exists() and not (tmp_path / "g.csv").exists()


@pytest.mark.parametrize("text,words", [
    ("x: {distribution: normal, std: -1}\n", ["--uncertainty", "u.yaml: x.std:", "greater than 0"]),  # was 'u.yaml:.x.std'
    ("", ["--uncertainty", "u.yaml: expected a mapping"]),  # was 'u.yaml::'
    ("q: {distribution: normal, std: 1}\n", ["--uncertainty", "u.yaml: q:", "not an expansion variable"]),  # 'u.yaml:.q'
    ("x: {distribution: moments, raw: [0.0, 1.0e-4]}\n", ["--uncertainty", "u.yaml: x:", "raw moments up to order 2"]),
])
def test_uncertainty_file_locations_read_cleanly(tmp_path, text, words):
    from cli_harness import assert_one_line_error, run
    from conftest import CASES

    m = tmp_path / "k.h5"
    assert run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", m, "-q").exit_code == 0
    (tmp_path / "u.yaml").write_text(text)
    line = assert_one_line_error(run("propagate", m, "--uncertainty", tmp_path / "u.yaml"), 2, *words)
    assert ":." not in line and "::" not in line


def test_an_empty_condition_suggests_a_condition(tmp_path):
    from cli_harness import assert_one_line_error, run
    from conftest import CASES

    m = tmp_path / "k.h5"
    assert run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", m, "-q").exit_code == 0
    assert_one_line_error(run("propagate", m, "--prob", ""), 2, "--prob", "empty condition", "<")


@pytest.mark.parametrize("cmd", ["propagate", "validate"])
def test_more_samples_than_memory_holds_are_refused_before_they_are_drawn(tmp_path, cmd):
    """--samples 2^53 was accepted and ended in an out-of-memory exit 3 (a review)."""
    from cli_harness import assert_one_line_error, run
    from conftest import CASES

    case = CASES / "kepler_sphere" / "case.yaml"
    m = tmp_path / "k.h5"
    assert run("expand", case, "-o", m, "-q").exit_code == 0
    args = ["propagate", m, "--prob", "vx < 0"] if cmd == "propagate" else ["validate", case, m]
    assert_one_line_error(run(*args, "--samples", 2**53), 2, "--samples", "GiB of memory", "give at most")


def test_an_unusable_cache_directory_is_warned_about_once(tmp_path):
    """It was said for every build of the command (three times for one expand)."""
    from cli_harness import run
    from conftest import CASES

    from ettcli.engine.cache import clear_memory

    clear_memory()  # builds kept in this process from other tests would not be stored again
    (tmp_path / "file").write_text("")
    r = run("expand", CASES / "kepler_sphere" / "case.yaml", "-o", tmp_path / "k.h5", "--cache-dir",
            tmp_path / "file")
    assert r.exit_code == 0 and r.stderr.count("could not write the integrator cache") == 1, r.stderr
