"""Bad inputs of ``ett generate`` (the collocation data generator of the drone-racing case):
one line naming the YAML path or flag, the value and the fix, exit 2, before any problem is
solved, and no output file left."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from cli_harness import assert_bad_input

pytest.importorskip("casadi")

CASE = yaml.safe_load((Path(__file__).resolve().parents[1] / "cases" / "drone_racing" / "case.yaml").read_text())
G = "training.data.generator"


def _set(path: str, value):
    """A copy of the drone case with ``path`` (dotted, from the root) set to ``value``;
    ``value=KeyError`` deletes it."""
    data = copy.deepcopy(CASE)
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node[p]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return data


g = f"{G}."
def _renamed():
    """A case written before the rename: ``training.data.generate`` (no kind)."""
    data = copy.deepcopy(CASE)
    block = data["training"]["data"].pop("generator")
    block.pop("kind")
    data["training"]["data"]["generate"] = block
    return data


ROWS = [  # (case edit, extra flags, exit code, words)
    ((g + "controls", ["u9", "u2", "u3", "u4"]), [], 2, [f"{G}.controls[0]", "'u9'", "not a parameter"]),
    ((g + "controls", ["u1", "u1"]), [], 2, [f"{G}.controls", "twice"]),
    ((g + "control_bounds", {"u1": [-1, 1], "u2": [-1, 1], "u3": [-1, 1]}), [], 2,
     [f"{G}.control_bounds", "'u4'", "every control"]),
    ((g + "control_bounds", {"u1": [1, -1], "u2": [-1, 1], "u3": [-1, 1], "u4": [-1, 1]}), [], 2,
     [f"{G}.control_bounds", "u1", "[1, -1]", "low < high"]),
    ((g + "control_bounds", {"u1": [-1, 1], "u2": [-1, 1], "u3": [-1, 1], "u4": [-1, 1], "g": [0, 1]}), [], 2,
     [f"{G}.control_bounds.g", "not a control"]),
    ((g + "initial", {"x": [-4, -2], "altitude": [0, 1]}), [], 2, [f"{G}.initial.altitude", "not a state"]),
    ((g + "initial", {"x": ["a", "b"]}), [], 2, [f"{G}.initial", "x", "two numbers"]),
    ((g + "initial", {"theta": [-2.0, 2.0]}), [], 2, [f"{G}.initial.theta", "state_bounds", "inside"]),
    ((g + "final", {"vx": "fast"}), [], 2, [f"{G}.final.vx", "'fast'", "valid number"]),
    ((g + "final", {"theta": 1.5}), [], 2, [f"{G}.final.theta", "1.5", "outside state_bounds"]),
    ((g + "final", {}), [], 2, [f"{G}.final", "at least 1"]),
    ((g + "method", "lgr"), [], 2, [f"{G}.method", "'lgr'", "hermite-simpson"]),
    ((g + "final_time", {"guess": 10.0, "min": 0.3, "max": 8.0}), [], 2,
     [f"{G}.final_time", "min <= guess <= max", "guess=10.0"]),
    ((g + "final_time", {"guess": 2.0, "max": 8.0}), [], 2, [f"{G}.final_time.min", "missing"]),
    ((g + "intervals", 1), [], 2, [f"{G}.intervals", "greater than or equal to 2", "1"]),
    ((g + "time_weight", -0.5), [], 2, [f"{G}.time_weight", "-0.5"]),
    ((g + "tolerance", float("nan")), [], 2, [f"{G}.tolerance", "finite"]),
    ((g + "scales", {"w1": 0.0}), [], 2, [f"{G}.scales", "w1", "positive"]),
    ((g + "ipopt", {"tol": 1e-3}), [], 2, [f"{G}.ipopt", "unknown key"]),
    (("training.data.generator", KeyError), [], 2, [G, "missing", "ett generate"]),
    ((g + "kind", "shooting"), [], 2, [f"{G}.kind", "'shooting'", "collocation", "bgoe"]),
    ((g + "kind", KeyError), [], 2, [f"{G}.kind", "missing", "collocation", "bgoe"]),
    (("dynamics.x", "vx + 0*t"), [], 2, ["dynamics.x", "'vx + 0*t'", "depends on t"]),
    (("definitions.dw1", "(wc1 - w1)/tau*t"), [], 2, ["definitions.dw1", "depends on t"]),
    (None, ["-n", "0"], 2, ["--trajectories", "got 0", "positive"]),
    (None, ["-n", "-3"], 2, ["--trajectories", "got -3"]),
    (None, ["--threads", "2"], 2, ["--threads", "got 2", "holds Python's lock", "--workers"]),
    (None, ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], 2, ["--scheduler", "--workers", "give one"]),
]


@pytest.mark.parametrize("edit,flags,code,words", ROWS, ids=[f"{r[0][0] if r[0] else r[1]}-{i}"
                                                              for i, r in enumerate(ROWS)])
def test_bad_generate_inputs(tmp_path, edit, flags, code, words):
    data = _set(*edit) if edit else CASE
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(data))
    out = tmp_path / "out.h5"
    assert_bad_input(["generate", case, "-o", out, "-q", "-n", 1, *flags], code, words, outputs=[out])


def test_existing_output_is_kept(tmp_path):
    """An existing output file without --force: exit 2 naming --force, the file untouched."""
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(CASE))
    out = tmp_path / "out.h5"
    out.write_bytes(b"keep me")
    assert_bad_input(["generate", case, "-o", out, "-q", "-n", 1], 2, [str(out), "exists", "--force"])
    assert out.read_bytes() == b"keep me"


@pytest.mark.parametrize("command", ["generate", "train"])
def test_the_old_generate_key_names_its_new_name(tmp_path, command):
    """``training.data.generate`` (before the two generators shared one key) is refused by both
    commands with the new spelling, before any work."""
    data = _renamed()
    if command == "train":  # the closed loop (it has the network to train), cloning with the old block
        gate = yaml.safe_load((Path(__file__).resolve().parents[1] / "cases" / "drone_racing" / "gate.yaml").read_text())
        gate["training"] = {"mode": "cloning", "network": "N",
                            "data": {"file": "data/optimal.h5", "generate": data["training"]["data"]["generate"]}}
        data = gate
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump(data))
    out = tmp_path / "out.h5"
    args = ["generate", case, "-o", out, "-q", "-n", 1] if command == "generate" else ["train", case, "-o", out, "-q"]
    assert_bad_input(args, 2, ["training.data", "'generate' is now 'generator'", "kind: collocation"], outputs=[out])
