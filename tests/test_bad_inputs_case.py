"""Bad case files and expressions, table-driven: every row runs ``ett expand CASE -o out.h5``
and must end in one ``ett: error:`` line naming the YAML path and the value received, exit 2,
and no ``out.h5`` (nor a temporary file) left behind.

A row is ``(id, build, code, words)``: ``build(tmp_path)`` returns the case (a dict written
with YAML, or raw text where YAML itself is the point, e.g. duplicate keys); it starts from
``conftest.harmonic()`` and may write auxiliary files (weights) next to the case.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch
import yaml

from cli_harness import assert_bad_input
from conftest import harmonic

INF, NAN = float("inf"), float("nan")


def mutated(fn):
    """A builder: ``harmonic()`` changed in place by ``fn``."""

    def build(tmp_path):
        c = harmonic()
        fn(c)
        return c

    return build


def dyn(text):
    """A builder with ``dynamics.v`` replaced by ``text``."""
    return mutated(lambda c: c["dynamics"].update(v=text))


def unc(spec, key="x"):
    return mutated(lambda c: c.update(uncertainty={key: spec}))


def settings(s):
    return mutated(lambda c: c.update(settings=s))


def text_with(extra_lines: str, replace: tuple[str, str] | None = None):
    """A builder returning the harmonic case as YAML text, edited as text."""

    def build(tmp_path):
        t = yaml.safe_dump(harmonic(), sort_keys=False)
        if replace is not None:
            assert replace[0] in t
            t = t.replace(*replace)
        return t + extra_lines

    return build


def with_weights(datasets: dict):
    """The harmonic case with a network ``u`` (1 input, 2 hidden, 1 output) whose weights
    file ``w.h5`` holds ``datasets``."""

    def build(tmp_path):
        with h5py.File(tmp_path / "w.h5", "w") as f:
            for k, v in datasets.items():
                f.create_dataset(k, data=v)
        c = harmonic()
        c["networks"] = {"u": {"inputs": ["x"], "hidden": [2], "outputs": 1, "weights": "w.h5"}}
        c["dynamics"]["v"] = "-k*x + u[0]"
        return c

    return build


def with_torch_weights(change: dict):
    """As :func:`with_weights`, from a torch ``state_dict`` file ``w.pt`` with ``change`` applied."""

    def build(tmp_path):
        sd = {"0.weight": torch.ones(2, 1, dtype=torch.float64), "0.bias": torch.zeros(2, dtype=torch.float64),
              "2.weight": torch.ones(1, 2, dtype=torch.float64), "2.bias": torch.zeros(1, dtype=torch.float64)}
        sd.update(change)
        torch.save(sd, tmp_path / "w.pt")
        c = with_weights({})(tmp_path)
        c["networks"]["u"]["weights"] = "w.pt"
        return c

    return build


GOOD_W = {"W0": np.ones((2, 1)), "b0": np.zeros(2), "W1": np.ones((1, 2)), "b1": np.zeros(1)}

ROWS = [
    # ---- expressions: constant folding
    ("div-zero", dyn("-k*x + 1/0"), 2, ["dynamics.v", "'1/0'", "divides by zero"]),
    ("div-const-zero", dyn("-k*x/(2-2)"), 2, ["dynamics.v", "'2-2'", "divides by zero"]),
    ("pow-overflow", dyn("-k*x + 2**10000"), 2, ["dynamics.v", "'2**10000'", "overflows"]),
    ("log-negative", dyn("-k*x + log(-1)"), 2, ["dynamics.v", "'log(-1)'", "undefined"]),
    ("sqrt-negative", mutated(lambda c: c["event"].update(expression="v + sqrt(-1)")), 2,
     ["event.expression", "'sqrt(-1)'", "undefined"]),
    ("exp-overflow-in-definition", mutated(lambda c: c.update(definitions={"big": "exp(1000)"})), 2,
     ["definitions.big", "'exp(1000)'", "overflows"]),
    ("literal-overflow", dyn("-k*x*1e999"), 2, ["dynamics.v", "1e999", "beyond double precision"]),
    ("yaml-inf-as-expression", dyn(INF), 2, ["dynamics.v", "inf", "finite"]),
    # ---- expressions: limits
    ("too-long", dyn("+".join(["x"] * 5001)), 2, ["dynamics.v", "10001 characters", "10,000"]),
    ("too-deep-calls", dyn("sin(" * 101 + "x" + ")" * 101), 2, ["dynamics.v", "100 levels"]),
    ("too-deep-unary", dyn("-" * 500 + "x"), 2, ["dynamics.v", "100 levels"]),
    ("too-deep-parens", dyn("(" * 250 + "x" + ")" * 250), 2, ["dynamics.v", "100 levels"]),
    ("parser-limit", dyn("+".join(["x"] * 4000)), 2, ["dynamics.v", "Python's parser", "definitions"]),
    # ---- expressions: operators
    ("caret", dyn("-k*x^2"), 2, ["dynamics.v", "'^'", "use ** for powers"]),
    ("ampersand-outside-prob", dyn("x & v"), 2, ["dynamics.v", "'&'", "--prob"]),
    ("min-one-argument", dyn("-k*min(x)"), 2, ["dynamics.v", "min()", "2 or more arguments"]),
    # ---- non-finite numbers
    ("t_max-inf", mutated(lambda c: c["event"].update(t_max=INF)), 2, ["event.t_max", "inf", "finite"]),
    ("t_max-nan", mutated(lambda c: c["event"].update(t_max=NAN)), 2, ["event.t_max", "nan", "finite"]),
    ("time-inf", mutated(lambda c: c.update(event={"time": INF})), 2, ["event.time", "inf", "finite"]),
    ("time-nan", mutated(lambda c: c.update(event={"time": NAN})), 2, ["event.time", "nan", "finite"]),
    ("t0-nan", mutated(lambda c: c.update(t0=NAN)), 2, ["t0", "nan", "finite"]),
    ("initial-nan", mutated(lambda c: c["initial_state"].update(x=NAN)), 2, ["initial_state.x", "nan", "finite"]),
    ("initial-inf", mutated(lambda c: c["initial_state"].update(v=-INF)), 2, ["initial_state.v", "-inf", "finite"]),
    ("parameter-inf", mutated(lambda c: c["parameters"].update(k=INF)), 2, ["parameters.k", "inf", "finite"]),
    ("parameter-nan", mutated(lambda c: c["parameters"].update(k=NAN)), 2, ["parameters.k", "nan", "finite"]),
    ("std-inf", unc({"distribution": "normal", "std": INF}), 2, ["uncertainty.x.std", "inf", "finite"]),
    ("mean-nan", unc({"distribution": "normal", "std": 0.1, "mean": NAN}), 2,
     ["uncertainty.x.mean", "nan", "finite"]),
    ("uniform-inf", unc({"distribution": "uniform", "low": -1.0, "high": INF}), 2,
     ["uncertainty.x.high", "inf", "finite"]),
    ("raw-nan", unc({"distribution": "moments", "raw": [0.0, NAN]}), 2, ["uncertainty.x.raw[1]", "nan", "finite"]),
    ("covariance-nan", unc({"distribution": "mvnormal", "variables": ["x", "v"],
                            "covariance": [[1.0, NAN], [0.0, 1.0]]}, key="xv"), 2, ["uncertainty.xv.covariance[0][1]", "nan", "finite"]),
    ("final-time-guess-nan", mutated(lambda c: c.update(boundary_conditions={
        "unknowns": [], "final_time": {"guess": NAN}, "conditions": ["x"]})), 2,
     ["boundary_conditions.final_time.guess", "nan", "finite"]),
    ("final-time-inf", mutated(lambda c: c.update(boundary_conditions={
        "unknowns": [], "final_time": INF, "conditions": ["x"]})), 2,
     ["boundary_conditions.final_time:", "inf", "finite"]),
    # ---- wrong types in distributions, booleans as numbers
    ("std-string", unc({"distribution": "normal", "std": "abc"}), 2, ["uncertainty.x.std", "'abc'", "valid number"]),
    ("std-list", unc({"distribution": "normal", "std": [1]}), 2, ["uncertainty.x.std", "[1]", "valid number"]),
    ("distribution-list", unc({"distribution": ["normal"], "std": 1.0}), 2,
     ["uncertainty.x.distribution", "['normal']", "normal, uniform"]),
    ("std-bool", unc({"distribution": "normal", "std": True}), 2, ["uncertainty.x.std", "true", "a number"]),
    ("raw-bool", unc({"distribution": "moments", "raw": [0.0, True]}), 2, ["uncertainty.x.raw[1]", "true"]),
    ("order-bool", mutated(lambda c: c["expansion"].update(order=True)), 2,
     ["expansion.order", "got true", "an integer"]),
    ("parameter-bool", mutated(lambda c: c["parameters"].update(k=False)), 2, ["parameters.k", "got false"]),
    ("t_max-yes", text_with("", ("t_max: 10.0", "t_max: yes")), 2, ["event.t_max", "got true", "a number"]),
    # ---- distributions that no random variable has
    ("moments-negative-variance", unc({"distribution": "moments", "raw": [0.1, 0.001]}), 2,
     ["uncertainty.x", "[0.1, 0.001]", "negative variance"]),
    ("moments-fourth-below-square", unc({"distribution": "moments", "raw": [0.0, 1.0, 0.0, 0.5]}), 2,
     ["uncertainty.x", "E[d^4] = 0.5", "no distribution"]),
    ("mvnormal-indefinite", unc({"distribution": "mvnormal", "variables": ["x", "v"],
                                 "covariance": [[1.0, 2.0], [2.0, 1.0]]}, key="xv"), 2,
     ["uncertainty.xv", "[[1.0, 2.0], [2.0, 1.0]]", "positive semi-definite"]),
    # ---- settings a command would reject later
    ("seed-negative", settings({"seed": -1}), 2, ["settings.seed", "-1", "greater than or equal to 0"]),
    ("training-seed-negative", mutated(lambda c: c.update(training={"mode": "trajectory", "parameters": ["k"],
                                                                   "data": {"file": "d.csv"}, "seed": -5})), 2,
     ["training.seed", "-5", "greater than or equal to 0"]),
    ("training-bad-data-key", mutated(lambda c: c.update(training={"mode": "trajectory", "parameters": ["k"],
                                                                  "data": {"file": "d.csv", "tim": "t"}})), 2,
     ["training.data.tim", "unknown key"]),
    ("max-moment-1", settings({"propagate": {"max_moment": 1}}), 2,
     ["settings.propagate.max_moment", "got 1", "greater than or equal to 2"]),
    ("plot-axes-unknown", settings({"validate": {"plot_axes": ["x", "q"]}}), 2,
     ["settings.validate.plot_axes[1]", "'q'", "not an output"]),
    ("plot-axes-twice", settings({"validate": {"plot_axes": ["x", "x"]}}), 2,
     ["settings.validate.plot_axes[1]", "'x'", "twice"]),
    # ---- YAML itself
    ("duplicate-top-key", text_with("name: again\n"), 2, ["'name'", "twice", "lines 1 and"]),
    ("duplicate-nested-key", text_with("", ("t_max: 10.0", "t_max: 10.0\n  t_max: 5.0")), 2,
     ["event", "'t_max'", "twice"]),
    # ---- weights files of non-real dtypes
    ("weights-complex", with_weights({**GOOD_W, "W0": np.ones((2, 1)) * (1 + 1j)}), 2,
     ["networks.u.weights", "w.h5", "dataset W0", "complex128"]),
    ("weights-bool", with_weights({**GOOD_W, "b0": np.array([True, False])}), 2,
     ["networks.u.weights", "w.h5", "dataset b0", "bool"]),
    ("weights-strings", with_weights({**GOOD_W, "W1": np.array([[b"a", b"b"]])}), 2,
     ["networks.u.weights", "w.h5", "dataset W1", "strings"]),
    ("weights-group", with_weights({**{k: v for k, v in GOOD_W.items() if k != "b1"}, "b1/x": np.zeros(1)}),
     2,
     ["networks.u.weights", "w.h5", "b1 is a Group", "not a dataset"]),
    ("torch-weights-complex", with_torch_weights({"0.weight": torch.ones(2, 1, dtype=torch.complex128)}), 2,
     ["networks.u.weights", "w.pt", "tensor 0.weight", "complex128"]),
    ("torch-weights-bool", with_torch_weights({"2.bias": torch.zeros(1, dtype=torch.bool)}), 2,
     ["networks.u.weights", "w.pt", "tensor 2.bias", "torch.bool"]),
]


@pytest.mark.parametrize("build,code,words", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_bad_case_input(tmp_path, write_case, build, code, words):
    data = build(tmp_path)
    case = write_case(data)
    out = tmp_path / "out.h5"
    line = assert_bad_input(["expand", case, "-o", out], code, [str(case), *words], [out])
    assert len(line) < 600, line  # one readable line, even for a 10,000-character expression


def test_the_table_covers_each_distinct_input():
    ids = [r[0] for r in ROWS]
    assert len(ids) == len(set(ids))


def test_good_weights_expand(tmp_path, write_case):
    """The weights rows differ from a working case only in the one dataset."""
    from cli_harness import run

    case = write_case(with_weights(GOOD_W)(tmp_path))
    r = run("expand", case, "-o", tmp_path / "out.h5")
    assert r.exit_code == 0, r.output


# --------------------------------------------------------------------------- duplicate keys, unit level
def test_duplicate_keys_are_found_at_any_depth_with_their_path():
    from ettcli.io.case import DuplicateKey, safe_load_unique

    with pytest.raises(DuplicateKey) as ei:
        safe_load_unique("a:\n  - {b: 1}\n  - {c: 2, c: 3}\n")
    assert (ei.value.path, ei.value.key, ei.value.first_line, ei.value.line) == ("a[1]", "c", 3, 3)


def test_merge_keys_may_override_and_aliases_are_fine():
    from ettcli.io.case import safe_load_unique

    text = "base: &b {std: 0.1, mean: 0.0}\nx: {<<: *b, std: 0.2}\ny: *b\n"
    assert safe_load_unique(text) == {"base": {"std": 0.1, "mean": 0.0}, "x": {"std": 0.2, "mean": 0.0},
                                      "y": {"std": 0.1, "mean": 0.0}}
    assert safe_load_unique("") is None
    # 1 (an int) and '1' (a string) are different keys
    assert safe_load_unique("1: a\n'1': b\n") == {1: "a", "1": "b"}


def test_duplicate_key_in_an_uncertainty_file(tmp_path, write_case):
    from cli_harness import run

    out = tmp_path / "h.h5"
    assert run("expand", write_case(harmonic()), "-o", out).exit_code == 0
    u = tmp_path / "u.yaml"
    u.write_text("x: {distribution: normal, std: 0.01}\nx: {distribution: normal, std: 0.5}\n")
    assert_bad_input(["propagate", out, "-u", u], 2, ["--uncertainty", "u.yaml", "'x'", "twice", "lines 1 and 2"])


@pytest.mark.parametrize("edit,words", [
    # both were accepted and ignored (the switch was found at t = 3.55 past a t_max of 1)
    (lambda c: c["event"].update(t_max=1.0), ["event.t_max", "got 1.0", "up to the final time", "remove it"]),
    (lambda c: c["boundary_conditions"].update(t_max=5.0), ["boundary_conditions.t_max", "unknown key"]),
])
def test_a_t_max_that_boundary_conditions_would_ignore_is_refused(tmp_path, edit, words):
    import yaml

    from cli_harness import assert_one_line_error, run
    from conftest import CASES

    c = yaml.safe_load((CASES / "lv_classical" / "case.yaml").read_text())
    edit(c)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(c))
    assert_one_line_error(run("expand", p, "-o", tmp_path / "o.h5"), 2, *words)
    assert not (tmp_path / "o.h5").exists()
