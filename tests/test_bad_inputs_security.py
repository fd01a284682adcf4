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
