"""Bad inputs of domain splitting (``ett expand --split``, ``settings.splitting``) and of the
piecewise files it writes: one line naming the flag or YAML path, the value and the fix; exit 2
for input, 3 for a split that cannot meet its tolerance (depth or count limit) or a sub-domain
whose centre misses the event; never an output file left behind."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from cli_harness import assert_bad_input, run

BASE = yaml.safe_load((Path(__file__).resolve().parents[1] / "cases" / "pendulum_wide" / "case.yaml").read_text())


def _case(**changes):
    """The pendulum_wide case with ``changes`` (dotted keys; None deletes the key)."""
    c = copy.deepcopy(BASE)
    for key, value in changes.items():
        *head, last = key.split(".")
        node = c
        for h in head:
            node = node.setdefault(h, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    return c


ROWS = [  # (case changes, extra flags, exit code, words)
    ({}, ["--split", "nan"], 2, ["--split", "nan", "positive finite tolerance"]),
    ({}, ["--split", "-0.5"], 2, ["--split", "-0.5", "positive"]),
    ({}, ["--split", "0"], 2, ["--split", "0.0", "positive"]),
    ({}, ["--split", "abc"], 2, ["--split", "'abc'"]),
    ({}, ["--split", "0.01", "--no-split"], 2, ["--no-split", "--split"]),
    ({}, ["--split", "0.01", "--formulation", "rescaled"], 2, ["--formulation", "'rescaled' does not split"]),
    ({"settings.splitting.max_depth": 0}, [], 2, ["settings.splitting.max_depth", "0"]),
    ({"settings.splitting.max_boxes": "many"}, [], 2, ["settings.splitting.max_boxes", "'many'"]),
    ({"settings.splitting.mode": "sideways"}, [], 2, ["settings.splitting.mode", "sideways"]),
    ({"settings.splitting.tolerance": -1}, [], 2, ["settings.splitting.tolerance", "-1"]),
    ({"settings.splitting.k_sigma": 0}, [], 2, ["settings.splitting.k_sigma", "0"]),
    ({"settings.splitting.depth": 3}, [], 2, ["settings.splitting.depth"]),
    ({"uncertainty": None, "settings": None}, ["--split", "0.01"], 2, ["--split", "needs the case's 'uncertainty:'"]),
    ({"uncertainty.theta": {"distribution": "moments", "raw": [0.0, 0.01]}}, [], 2,
     ["uncertainty.theta", "raw moments", "no domain to split"]),
    # the tolerance cannot be met: depth limit, count limit (exit 3, the box and its error named)
    ({"settings.splitting.max_depth": 2}, [], 3,
     ["settings.splitting.tolerance", "reached max_depth 2", "box 00 (depth 2)", "deviation of theta in [-0.8, 0]",
      "estimated error of", "output 't'", "above the tolerance"]),
    ({}, ["--split", "1e-9"], 3, ["--split", "more than max_boxes 128", "estimated error"]),
    # a box corner whose trajectory misses the event (the period grows with the amplitude)
    ({"event.t_max": 1.85}, [], 3, ["at a corner of the sub-domain box r (depth 0)", "theta = 0.6, omega = 0.65", "misses the event",
                                    "raise event.t_max"]),
    # the centre itself misses it
    ({"event.t_max": 1.5}, [], 3, ["sub-domain box r (depth 0)", "cannot be expanded at its centre",
                                   "theta = 1.4, omega = 0", "does not cross zero", "shrink it"]),
]


@pytest.mark.parametrize("changes,flags,code,words", ROWS, ids=[f"{r[0]}{r[1]}" for r in ROWS])
def test_bad_splitting_inputs(tmp_path, changes, flags, code, words):
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(_case(**changes)))
    out = tmp_path / "out.ett"
    assert_bad_input(["expand", case, "-o", out, "-q", *flags], code, words, outputs=[out])


@pytest.fixture(scope="module")
def split_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("split")
    (d / "case.yaml").write_text(yaml.safe_dump(BASE))
    r = run("expand", d / "case.yaml", "-o", d / "s.ett", "-q")
    assert r.exit_code == 0, r.output
    (d / "other.yaml").write_text(yaml.safe_dump({"theta": {"distribution": "uniform", "half_width": 0.3},
                                                  "omega": {"distribution": "normal", "std": 0.1}}))
    (d / "pts.csv").write_text("theta,omega\n0.1,0.0\n")
    return d


FILE_ROWS = [  # (command, exit code, words): commands that read single maps, a mismatched uncertainty
    (["info", "{f}"], 2, ["{f}", "piecewise map", "use 'ett propagate'"]),
    (["eval", "{f}", "{pts}", "-o", "{out}"], 2, ["piecewise map", "single maps only"]),
    (["propagate", "{f}", "--uncertainty", "{other}", "--json-file", "{out}"], 2,
     ["--uncertainty", "differs from the uncertainty this piecewise map was split for", "drop --uncertainty"]),
]


@pytest.mark.parametrize("args,code,words", FILE_ROWS, ids=[r[0][0] for r in FILE_ROWS])
def test_bad_uses_of_a_piecewise_file(split_file, args, code, words):
    names = {"f": split_file / "s.ett", "case": split_file / "case.yaml", "other": split_file / "other.yaml",
             "pts": split_file / "pts.csv", "out": split_file / "out.csv"}
    fill = [a.format(**names) for a in args]
    assert_bad_input(fill, code, [w.format(**names) for w in words], outputs=[names["out"]])
