"""The safe expression parser."""

import heyoka as hy
import numpy as np
import pytest

from ettcli._errors import InputError
from ettcli._expr import parse


def resolver(table):
    def r(name):
        return table[name]

    r.known = sorted(table)
    return r


def test_heyoka_and_numpy_backends_agree():
    x, y = hy.make_vars("x", "y")
    e = parse("atan2(y, x) + sqrt(x**2 + y**2)*exp(-x/2) - 3**2 + tanh(y)**3 - sigmoid(x)/pi", "test")
    hexpr = e.evaluate(resolver({"x": x, "y": y}), backend="heyoka")
    cf = hy.cfunc([hexpr], [x, y])
    pts = np.random.default_rng(0).normal(size=(2, 50))
    got = cf(pts)[0]
    ref = e.evaluate(resolver({"x": pts[0], "y": pts[1]}), backend="numpy")
    np.testing.assert_allclose(got, ref, rtol=1e-14)


def test_integer_powers_are_products_so_zero_is_safe():
    # heyoka's pow recurrence divides by the base; x**3 at x = 0 must not give NaN
    x = hy.make_vars("x")
    e = parse("x**3 + x**-2*0 + x**0", "test").evaluate(resolver({"x": x}))
    assert "pow" not in str(parse("x**3", "t").evaluate(resolver({"x": x})))
    ta = hy.taylor_adaptive([(x, parse("x**3", "t").evaluate(resolver({"x": x})))], [0.0])
    ta.propagate_until(1.0)
    assert ta.state[0] == 0.0
    del e


def test_unknown_name_lists_known_names():
    with pytest.raises(InputError) as ei:
        parse("kk*x", "case.yaml: dynamics.v").evaluate(resolver({"x": 1.0, "k": 2.0}), backend="numpy")
    msg = str(ei.value)
    assert "case.yaml: dynamics.v" in msg and "'kk'" in msg and "known names: k, x" in msg


@pytest.mark.parametrize("text,fragment", [
    ("__import__('os')", "unknown function"),
    ("x.real", "is not allowed"),
    ("lambda: 1", "is not allowed"),
    ("x if y else 2", "is not allowed"),
    ("'a'", "literal"),
    ("x @ y", "operator"),
    ("sin(x, y)", "takes 1 argument"),
    ("x[1]", None),  # a subscript is only allowed on networks; resolution fails later
    ("x <", "cannot parse"),
    ("", "empty expression"),
    ("x < 1", "is not allowed"),
])
def test_rejected_constructs(text, fragment):
    if fragment is None:
        e = parse(text, "w")
        assert e.networks == {"x"}
        return
    with pytest.raises(InputError, match=fragment):
        parse(text, "w")


def test_logic_expressions_only_where_allowed():
    e = parse("(x < 1) and not (y >= 2) or x > 5", "--prob", logic=True)
    r = e.evaluate(resolver({"x": np.array([0.0, 3.0, 6.0]), "y": np.array([1.0, 1.0, 3.0])}), backend="numpy")
    assert r.tolist() == [True, False, True]


def test_names_and_networks():
    e = parse("u[0]*x + sin(y) + pi", "w")
    assert e.names == {"x", "y", "pi"} and e.networks == {"u"}
