"""Bad inputs and numerical faults of the numerics layer, as one table.

Each row: the command (built in ``tmp_path``), the exit code (2: a given input is wrong,
3: a computed value is not usable), the words its one error line must contain, and the
output file that must not be left behind. Broken ETT and weights files are made here with
h5py from a small valid map, one defect each.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_bad_input
from conftest import CASES, harmonic
from ettcli.io.ettfile import write_ett
from ettcli.engine.ettmap import EttMap
from ettcli.algebra.polynomial import basis


def _base_map() -> EttMap:
    """A valid order-2 event map in (x, v) with outputs x, v, t and a normal uncertainty."""
    from ettcli.io.config import validate_uncertainty

    b = basis(2, 2)
    rng = np.random.default_rng(1)
    coeffs = rng.normal(size=(3, b.n_terms)) * 0.1
    coeffs[:, 0] = [0.5, 0.9, 0.2]
    unc = validate_uncertainty({"x": {"distribution": "normal", "std": 0.01},
                                "v": {"distribution": "normal", "std": 0.01}}, "test")
    return EttMap("event", 2, ["x", "v"], ["x", "v", "t"], np.array([0.3, 1.1]), coeffs[:, 0].copy(), coeffs, unc,
                  {"case_name": "table"})


def _ett(tmp_path, name: str, edit=None) -> str:
    """Write the base map to ``name`` and apply ``edit(h5py.File)`` to it."""
    p = tmp_path / name
    write_ett(_base_map(), p)
    if edit is not None:
        with h5py.File(p, "r+") as f:
            edit(f)
    return str(p)


def _set(dataset: str, fn):
    def edit(f):
        data = f[dataset][()]
        del f[dataset]
        f.create_dataset(dataset, data=fn(data))
    return edit


def _nan_at(i, j=None):
    def fn(a):
        a = a.astype(np.float64)
        if j is None:
            a[i] = np.nan
        else:
            a[i, j] = np.nan
        return a
    return fn


def _dup_rows(a):
    a = a[::-1].copy()  # a writer's own order, then one row repeated in place of another
    a[1] = a[2]
    return a


def _case(tmp_path, name: str, **over) -> str:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(harmonic(**over), sort_keys=False))
    return str(p)


AMPLITUDE = math.hypot(0.3, 1.1 / math.sqrt(2.5))  # of the harmonic case: x(t) touches it


def _nan_weights(tmp_path) -> str:
    """A SIREN weights file of the right shapes with one NaN."""
    p = tmp_path / "u_nan.h5"
    with h5py.File(CASES / "siren_lander" / "weights" / "u.h5", "r") as src, h5py.File(p, "w") as dst:
        for k in src:
            dst[k] = src[k][()]
        w = dst["W1"][()]
        w[0, 0] = np.nan
        del dst["W1"]
        dst["W1"] = w
    return str(p)


# (id, argv builder (tmp_path -> (args, outputs)), exit code, words)
ROWS = [
    # --- non-finite values in files that are read
    ("nan coefficient", lambda t: (["propagate", _ett(t, "a.h5", _set("coefficients", _nan_at(1, 3))),
                                    "--json-file", t / "o.json"], [t / "o.json"]),
     2, ["/coefficients", "non-finite", "nan", "output 'v'"]),
    ("inf coefficient", lambda t: (["propagate", _ett(t, "a.h5", _set("coefficients",
                                                                        lambda a: a * np.r_[1, np.inf, 1][:, None]))],
                                   []), 2, ["/coefficients", "inf"]),
    ("nan nominal output", lambda t: (["propagate", _ett(t, "a.h5", _set("nominal/outputs", _nan_at(2)))], []),
     2, ["/nominal/outputs", "'t'", "nan"]),
    ("inf nominal input", lambda t: (["propagate", _ett(t, "a.h5", _set("nominal/inputs",
                                                                          lambda a: a * np.inf))], []),
     2, ["/nominal/inputs", "inf"]),
    ("duplicate exponent rows", lambda t: (["propagate", _ett(t, "a.h5", _set("exponents", _dup_rows))], []),
     2, ["/exponents rows", "same monomial", "a.h5"]),
    ("nan exponent", lambda t: (["propagate", _ett(t, "a.h5", _set("exponents", lambda a: _nan_at(1, 0)(a)))], []),
     2, ["/exponents must hold integers", "float64"]),
    ("negative exponent", lambda t: (["propagate", _ett(t, "a.h5", _set("exponents", lambda a: a[::-1] * -1))], []),
     2, ["/exponents row", "not a monomial"]),
    ("bad pinned_outputs", lambda t: (["propagate", _ett(t, "a.h5", lambda f: f["metadata"].attrs.__setitem__(
        "pinned_outputs", '["nope"]'))], []), 2, ["pinned_outputs", "nope"]),
    ("nan weights", lambda t: (["expand", CASES / "siren_lander" / "case.yaml", "-o", t / "o.h5",
                                "--weights", f"u={_nan_weights(t)}"], [t / "o.h5"]),
     2, ["weights", "non-finite", "layer 1", "u_nan.h5", "W1", "1 non-finite value(s)"]),
    # --- malformed root attributes: one-line format errors, not internal errors
    ("order not an integer", lambda t: (["propagate", _ett(t, "a.h5", lambda f: f.attrs.__setitem__("order", "four"))],
                                        []), 2, ["a.h5", "root attribute order = 'four'", "not an integer"]),
    ("order fractional", lambda t: (["propagate", _ett(t, "a.h5", lambda f: f.attrs.__setitem__("order", 3.5))], []),
     2, ["root attribute order = 3.5", "not an integer"]),
    ("order boolean", lambda t: (["propagate", _ett(t, "a.h5", lambda f: f.attrs.__setitem__("order", True))], []),
     2, ["root attribute order = True", "not an integer"]),
    ("order zero", lambda t: (["propagate", _ett(t, "a.h5", lambda f: f.attrs.__setitem__("order", 0))], []),
     2, ["root attribute order = 0", "not an expansion order"]),
    ("format_version text", lambda t: (["propagate", _ett(t, "a.h5", lambda f: f.attrs.__setitem__(
        "format_version", "x"))], []), 2, ["root attribute format_version = 'x'"]),
    ("coefficients of strings", lambda t: (["propagate", _ett(t, "a.h5", _set("coefficients", lambda a: a.astype(
        "S8")))], []), 2, ["a.h5", "/coefficients must hold real numbers", "|S8"]),
    # --- non-finite values in a case or an uncertainty file
    ("inf initial state", lambda t: (["expand", _case(t, "c.yaml", initial_state={"x": math.inf, "v": 1.1}),
                                      "-o", t / "o.h5"], [t / "o.h5"]), 2, ["initial_state.x", "inf", "finite"]),
    ("nan parameter", lambda t: (["expand", _case(t, "c.yaml", parameters={"k": math.nan}), "-o", t / "o.h5"],
                                 [t / "o.h5"]), 2, ["parameters.k", "nan", "finite"]),
    ("nan t0", lambda t: (["expand", _case(t, "c.yaml", t0=math.nan), "-o", t / "o.h5"], [t / "o.h5"]),
     2, ["t0", "nan"]),
    ("inf std in case", lambda t: (["expand", _case(t, "c.yaml", uncertainty={"x": {"distribution": "normal",
                                                                                     "std": math.inf}}),
                                    "-o", t / "o.h5"], [t / "o.h5"]), 2, ["uncertainty.x.std", "inf"]),
    ("nan mean in --uncertainty", lambda t: (["propagate", _ett(t, "a.h5"), "-u", _unc(t, {
        "x": {"distribution": "normal", "std": 0.1, "mean": math.nan}})], []), 2, ["--uncertainty", "x.mean", "nan"]),
    ("inf uniform bound", lambda t: (["propagate", _ett(t, "a.h5"), "-u", _unc(t, {
        "v": {"distribution": "uniform", "low": -1.0, "high": math.inf}})], []), 2, ["v.high", "inf"]),
    ("nan raw moment", lambda t: (["propagate", _ett(t, "a.h5"), "-u", _unc(t, {
        "v": {"distribution": "moments", "raw": [0.0, math.nan]}})], []), 2, ["v.raw[1]", "nan"]),
    ("nan covariance", lambda t: (["propagate", _ett(t, "a.h5"), "-u", _unc(t, {
        "xv": {"distribution": "mvnormal", "variables": ["x", "v"], "covariance": [[1e-4, 0], [0, math.nan]]}})],
                                  []), 2, ["xv.covariance[1][1]", "nan"]),
    # --- flags
    ("nan --at", lambda t: (["propagate", _ett(t, "a.h5"), "--at", "x=nan", "--json-file", t / "o.json"],
                            [t / "o.json"]), 2, ["--at", "x='nan'", "finite"]),
    ("inf --at", lambda t: (["propagate", _ett(t, "a.h5"), "--at", "v=-inf"], []), 2, ["--at", "v='-inf'"]),
    # --- computed values that are not numbers
    ("prob of sqrt of a negative", lambda t: (["propagate", _ett(t, "a.h5"), "--samples", 2000, "--prob",
                                               "sqrt(v - 0.9) < 0.1", "--json-file", t / "o.json"], [t / "o.json"]),
     3, ["--prob", "'sqrt(v - 0.9) < 0.1'", "NaN or inf at", "of 2000 samples"]),
    ("prob with a division by zero", lambda t: (["propagate", _ett(t, "a.h5"), "--samples", 100, "--prob",
                                                 "x < 1 and 1/(t - t) > 0"], []), 3, ["NaN or inf at 100 of 100"]),
    ("quantile of a log of a negative", lambda t: (["propagate", _ett(t, "a.h5"), "--samples", 500, "--quantiles",
                                                    "log(x - nominal.x)"], []), 3, ["--quantiles", "NaN or inf at"]),
    ("moments overflow", lambda t: (["propagate", _ett(t, "a.h5", lambda f: (_set("coefficients", lambda a: a * 1e300)(f),
                                                                               _set("nominal/outputs", lambda a: a * 1e300)(f))),
                                     "--max-moment", 4], []), 3, ["output", "overflow"]),
    ("--at overflows the map", lambda t: (["propagate", _ett(t, "a.h5"), "--at", "x=1e200"], []),
     3, ["--at x=1e+200", "not finite"]),
    # (validate prints and writes its results, then fails: tests/test_validate_misses.py checks the outputs)
    ("Monte Carlo misses the event", lambda t: (["validate", *_missing(t), "-n", 64], []),
     3, ["of 64 Monte Carlo samples", "missed the event", "settings.validate.max_miss_fraction = 0.001"]),
    # --- degenerate events
    ("double-root event", lambda t: (["expand", _case(t, "c.yaml", event={"expression": "(x - 0.5)**2",
                                                                           "direction": "any", "t_max": 10.0}),
                                      "-o", t / "o.h5"], [t / "o.h5"]),
     3, ["event.expression", "double root", "(x - 0.5)**2", "changes sign"]),
    ("event at t0", lambda t: (["expand", _case(t, "c.yaml", event={"expression": "x - 0.3", "direction": "any",
                                                                     "t_max": 10.0}), "-o", t / "o.h5"],
                               [t / "o.h5"]), 3, ["event.expression", "already zero at t0", "initial_state"]),
    ("trajectory tangent to the event", lambda t: (["expand", _case(t, "c.yaml", event={
        "expression": f"x - {AMPLITUDE!r}", "direction": "any", "t_max": 10.0}), "-o", t / "o.h5"], [t / "o.h5"]),
     3, ["event.expression", "grazes"]),
]


MISSING = dict(event={"expression": "x - 0.757", "direction": "increasing", "t_max": 3.0},
               expansion={"variables": ["x", "v"], "order": 3},
               uncertainty={"x": {"distribution": "normal", "std": 0.01}, "v": {"distribution": "normal", "std": 0.01}})


def _missing(tmp_path, **settings) -> list:
    """A case whose event (x = 0.757, amplitude 0.7576) many samples miss, and its ETT file."""
    case = _case(tmp_path, "miss.yaml", **MISSING, **({"settings": settings} if settings else {}))
    from cli_harness import run

    assert run("expand", case, "-o", tmp_path / "miss.h5", "-q", "-f").exit_code == 0
    return [case, tmp_path / "miss.h5"]


def _unc(tmp_path, data) -> str:
    p = tmp_path / "u.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


@pytest.mark.parametrize("build, code, words", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_bad_input(tmp_path, build, code, words):
    args, outputs = build(tmp_path)
    assert_bad_input(args, code, words, outputs)


def test_the_base_file_of_the_table_is_valid(tmp_path):
    """Every row breaks one thing: the unbroken file must propagate (else the rows test nothing)."""
    from cli_harness import run

    r = run("propagate", _ett(tmp_path, "a.h5"), "--samples", 100, "--prob", "v > 0.9", "--at", "x=0.01", "-q")
    assert r.exit_code == 0, r.output
    r = run("propagate", _ett(tmp_path, "b.h5", lambda f: (_set("exponents", lambda a: a[::-1])(f),
                                                           _set("coefficients", lambda a: a[:, ::-1])(f))), "-q")
    assert r.exit_code == 0, r.output  # a writer's own term order is fine; only repeats are refused


def test_validate_accepts_misses_up_to_the_stated_fraction(tmp_path):
    """The same misses pass once the case states it accepts them, and are counted."""
    import json

    from cli_harness import run

    r = run("validate", *_missing(tmp_path, validate={"max_miss_fraction": 1.0}), "-n", 64, "--json", "-q")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["missed"] > 0.01 * 64 and out["missed"] + out["triggered"] == 64


def test_a_level_below_double_resolution_of_one_is_computed(tmp_path):
    """--levels 1e-20: 1 - 1e-20 rounds to 1, and the samples needed to bound the quantile were
    log(alpha/2) / log(1 - q) = x / 0, an internal error. It is computed; its interval's lower
    side is unbounded and said to be, with the samples it would need (~3.7e20)."""
    from cli_harness import run

    r = run("propagate", _ett(tmp_path, "a.h5"), "--samples", 1000, "--quantiles", "x", "--levels", "1e-20", "--json")
    assert r.exit_code == 0, r.output
    import json

    q = json.loads(r.stdout)["quantiles"][0]
    assert q["ci95"][0][0] is None and "quantile 1e-20 of x" in r.stderr and "lower side" in r.stderr
    assert "at least 3688879454113936" in r.stderr  # log(40) / 1e-20 = 3.6888794541139363e20
