"""Bad inputs of the security area, as a table: (input, exit code, words of the one-line error,
no output left behind). A case file that names an integrator cache directory is refused before
any work: the directory is chosen only by --cache-dir or $ETT_CACHE_DIR."""

from __future__ import annotations

import pytest
import yaml

from cli_harness import assert_bad_input
from conftest import harmonic

FIX = ["--cache-dir", "ETT_CACHE_DIR"]

# (case settings, command, exit code, words)
ROWS = [
    # an absolute directory a case file might choose (never created: the key is refused first)
    ({"cache": {"directory": "/srv/untrusted-cache"}}, "expand", 2, ["settings.cache.directory", "'/srv/untrusted-cache'", *FIX]),
    ({"cache": {"directory": "cache"}}, "expand", 2, ["settings.cache.directory", "'cache'", *FIX]),
    ({"cache": {"directory": "~/.cache/ett"}}, "expand", 2, ["settings.cache.directory", *FIX]),
    ({"cache": {"directory": 5}}, "expand", 2, ["settings.cache.directory", "5", *FIX]),
    ({"cache": {"directory": ["a"]}}, "expand", 2, ["settings.cache.directory", "['a']", *FIX]),
    ({"cache": {"enabled": True, "directory": "x"}}, "validate", 2, ["settings.cache.directory", *FIX]),
    ({"cache": {"directory": "x"}}, "train", 2, ["settings.cache.directory", *FIX]),
    ({"cache": {"enabled": "sometimes"}}, "expand", 2, ["settings.cache.enabled", "'sometimes'"]),
]


@pytest.mark.parametrize("settings,command,code,words", ROWS, ids=[f"{r[1]}-{i}" for i, r in enumerate(ROWS)])
def test_bad_security_input(tmp_path, settings, command, code, words):
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(harmonic(settings=settings)))
    out = tmp_path / "out.h5"
    if command == "expand":
        args = ["expand", case, "-o", out]
    elif command == "validate":
        (tmp_path / "some.h5").write_bytes(b"")
        args = ["validate", case, tmp_path / "some.h5", "--json-file", out]
    else:
        args = ["train", case]
    assert_bad_input(args, code, words, [out])


# --------------------------------------------------------------------------- YAML and expression hazards
# found by a review: each was minutes and gigabytes, a hang, or an internal error (exit 70)
BOMB = "\n".join(["la: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
                 + [f"l{c}: &{c} [{', '.join(['*' + p] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")])


def _hazard(tmp_path, kind):
    import os

    case = harmonic()
    p = tmp_path / "case.yaml"
    if kind == "billion laughs":
        p.write_text(BOMB + "\n" + yaml.safe_dump({**case, "description": "x"}).replace("description: x",
                                                                                        "description: *i"))
    elif kind == "recursive alias":
        p.write_text("d: &r [1, *r]\n" + yaml.safe_dump(case))
    elif kind == "deep nesting":
        p.write_text(yaml.safe_dump(case) + "description: " + "[" * 3000 + "]" * 3000 + "\n")
    elif kind == "fifo":
        p = tmp_path / "fifo.yaml"
        os.mkfifo(p)
    elif kind == "definition chain":
        case["definitions"] = {"d0": "x", **{f"d{i}": f"d{i - 1} + 1" for i in range(1, 400)}}
        case["dynamics"] = {"x": "v", "v": "-k*d399"}
        p.write_text(yaml.safe_dump(case))
    elif kind == "huge exponent":
        case["dynamics"] = {"x": "v", "v": "-k*x**1e20"}
        p.write_text(yaml.safe_dump(case))
    return p


@pytest.mark.parametrize("kind,words", [
    ("billion laughs", ["case.yaml", "aliases expand it to more than 100,000 values"]),
    ("recursive alias", ["case.yaml", "contains itself"]),
    ("deep nesting", ["case.yaml", "nested too deeply to parse"]),
    ("fifo", ["fifo.yaml", "not a regular file"]),
    ("definition chain", ["definitions.d399", "nest too deeply"]),
    ("huge exponent", ["dynamics.v", "a power heyoka cannot form", "x**1e20"]),
])
def test_yaml_and_expression_hazards_are_one_line_errors_at_once(tmp_path, kind, words):
    import time

    p = _hazard(tmp_path, kind)
    t = time.perf_counter()
    assert_bad_input(["expand", p, "-o", tmp_path / "out.h5"], 2, words, [tmp_path / "out.h5"])
    assert time.perf_counter() - t < 20.0  # the bomb took 40 s and 3 GB; the FIFO waited forever


def test_an_echoed_value_is_bounded_however_large_the_value():
    """fmt_value echoes a value in an error message: a nested value of 9^8 items (what the
    bomb's aliases make) must not be repr'd in full."""
    from ettcli.errors import fmt_value

    v = ["lol"] * 9
    for _ in range(8):
        v = [v] * 9
    assert len(fmt_value(v)) <= 80 and fmt_value([1, 2]) == "[1, 2]" and fmt_value({"b": 1, "a": 2}) == "{'b': 1, 'a': 2}"


def test_two_outputs_of_one_command_cannot_share_a_path(tmp_path):
    """validate --save-samples s.h5 --json-file s.h5 kept only the JSON, exit 0."""
    from cli_harness import run

    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01}})))
    assert run("expand", case, "-o", tmp_path / "m.h5", "-q").exit_code == 0
    assert_bad_input(["validate", case, tmp_path / "m.h5", "-n", 20, "--save-samples", tmp_path / "s.h5",
                      "--json-file", tmp_path / "s.h5"], 2, ["--json-file", "is also --save-samples"],
                     [tmp_path / "s.h5"])


def test_an_unwritable_cache_directory_warns_and_the_command_goes_on(tmp_path):
    """--cache-dir /proc/self: the expansion was done, then the command failed without its output.
    (A process of its own: in this one the integrator may come from the in-memory cache.)"""
    import subprocess
    import sys

    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(harmonic()))
    r = subprocess.run([sys.executable, "-m", "ettcli", "expand", str(case), "-o", str(tmp_path / "m.h5"),
                        "--cache-dir", "/proc/self", "-q"], capture_output=True, text=True)
    assert r.returncode == 0 and (tmp_path / "m.h5").is_file(), r.stderr
    assert "could not write the integrator cache" in r.stderr


def test_a_case_cannot_start_more_worker_processes_than_cores(tmp_path):
    import os

    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(harmonic(settings={"executor": {"workers": 100000}})))
    (tmp_path / "m.h5").write_bytes(b"")
    from cli_harness import run

    c2 = tmp_path / "c2.yaml"
    c2.write_text(yaml.safe_dump(harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01}})))
    assert run("expand", c2, "-o", tmp_path / "m.h5", "-q", "--force").exit_code == 0
    assert_bad_input(["validate", case, tmp_path / "m.h5", "-n", 20], 2,
                     ["settings.executor.workers", "100000", f"{os.cpu_count()} core"])


def test_input_bounds_of_an_overflowing_width_are_refused(tmp_path):
    case = harmonic()
    case["networks"] = {"u": {"inputs": ["x"], "hidden": [4], "outputs": 1, "activation": "tanh",
                              "input_bounds": [[-1e308, 1e308]], "weights": "u.h5"}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    assert_bad_input(["expand", p, "-o", tmp_path / "o.h5"], 2, ["input_bounds[0]", "width overflows"])


def test_train_does_not_replace_an_interrupted_runs_checkpoint_without_force(tmp_path):
    import sys
    from pathlib import Path

    from cli_harness import run

    sys.path.insert(0, str(Path(__file__).parent))
    from test_train import fit_case

    p = fit_case(tmp_path, epochs=2)
    ckpt = tmp_path / "fit.parameters.ckpt.h5"
    ckpt.write_bytes(b"PRECIOUS")
    assert_bad_input(["train", p, "-q"], 2, ["--resume", "--force", "interrupted run"])
    assert ckpt.read_bytes() == b"PRECIOUS"
    assert run("train", p, "-q", "--force").exit_code == 0
