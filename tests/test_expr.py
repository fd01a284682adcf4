"""The safe expression parser."""

import math

import heyoka as hy
import numpy as np
import pytest

from ettcli.errors import InputError
from ettcli.model.expressions import MAX_DEPTH, MAX_LENGTH, parse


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


# --------------------------------------------------------------------------- constant folding
@pytest.mark.parametrize("text,ref", [
    ("sqrt(2)", np.sqrt(2.0)),
    ("exp(0)", 1.0),
    ("2*pi", 2 * np.pi),
    ("atan2(1, 2) - log(3)/7", np.arctan2(1.0, 2.0) - np.log(3.0) / 7.0),
    ("2**-10000", 0.0),  # underflow to zero is a number, not an error
    ("sigmoid(-1000)", 0.0),  # the stable form: no overflow on the way to 0
    ("sigmoid(3)", 1.0 / (1.0 + np.exp(-3.0))),
    ("-abs(-2.5) + min(3, 1, 2) + max(-1, -4)", -2.5 + 1.0 - 1.0),
    ("erf(0.5)", math.erf(0.5)),  # numpy has no erf: folded with math.erf
])
def test_constants_fold_to_numpy_values(text, ref):
    # the same numpy double-precision operations, in the same order: equality, not a tolerance
    e = parse(text, "case.yaml: dynamics.v")
    assert e.tree.body._ett_const == ref
    assert e.evaluate(resolver({}), backend="numpy") == ref


def test_functions_of_constants_build_heyoka_expressions():
    # sqrt(2) used to fail (heyoka's sqrt takes no float); folded, it is one multiplication
    x = hy.make_vars("x")
    e = parse("sqrt(2)*x + exp(0) - x**(1+2) + x**-(4/2)", "t").evaluate(resolver({"x": x}))
    assert "pow" not in str(e)  # folded exponents are still integers, so still products
    pts = np.array([[0.5, 1.5, -2.0]])
    got = hy.cfunc([e], [x])(pts)[0]
    ref = np.sqrt(2.0) * pts[0] + 1.0 - pts[0] ** 3 + 1.0 / pts[0] ** 2
    np.testing.assert_allclose(got, ref, rtol=4e-16)  # a few roundings apart (heyoka orders sums its own way)


def test_folding_keeps_pythons_left_to_right_order():
    # x + 1 + 2 is (x + 1) + 2, not x + 3: at x = 1e16 the two differ in the last bit
    x = np.array([1e16, 3.0])
    got = parse("x + 1 + 2", "t").evaluate(resolver({"x": x}), backend="numpy")
    np.testing.assert_array_equal(got, (x + 1.0) + 2.0)
    assert ((x + 1.0) + 2.0)[0] != (x + 3.0)[0]


@pytest.mark.parametrize("text,fragment", [
    ("1/0", "'1/0' divides by zero"),
    ("x/(3-3)", "the divisor '3-3' is 0"),
    ("x/0*y", "divides by zero"),
    ("2**10000", "'2**10000' overflows"),
    ("10**400*x", "'10**400' overflows"),
    ("exp(1000)", "'exp(1000)' overflows"),
    ("log(-1)", "'log(-1)' is undefined"),
    ("log(0)", "'log(0)' divides by zero"),
    ("sqrt(-1)", "'sqrt(-1)' is undefined"),
    ("asin(2)", "'asin(2)' is undefined"),
    ("(-8)**(1/3)", "is undefined"),
    ("0**-1", "divides by zero"),
    ("1e999", "beyond double precision"),
    ("x + sqrt(1/0)", "'1/0' divides by zero"),  # the innermost failing part is named
])
def test_constant_folding_errors_name_where_and_text(text, fragment):
    with pytest.raises(InputError) as ei:
        parse(text, "case.yaml: dynamics.v")
    msg = str(ei.value)
    assert msg.startswith("case.yaml: dynamics.v: ") and fragment in msg and repr(text) in msg, msg


# --------------------------------------------------------------------------- limits
def test_length_limit_is_10000_characters():
    parse("x" * MAX_LENGTH, "w")  # one long name: at the limit
    with pytest.raises(InputError, match="longer than the limit of 10,000 characters"):
        parse("x" * (MAX_LENGTH + 1), "w")


def test_depth_limit_is_100_levels():
    parse("sin(" * MAX_DEPTH + "x" + ")" * MAX_DEPTH, "w")
    with pytest.raises(InputError, match="nested more than 100 levels deep"):
        parse("sin(" * (MAX_DEPTH + 1) + "x" + ")" * (MAX_DEPTH + 1), "w")
    parse("-" * MAX_DEPTH + "x", "w")
    with pytest.raises(InputError, match="nested more than 100 levels deep"):
        parse("-" * (MAX_DEPTH + 1) + "x", "w")


def test_a_long_flat_sum_is_one_level_and_evaluates_without_recursion():
    # 1200 terms: beyond Python's recursion limit (1000) if each term were a recursive call
    n = 1200
    text = "+".join(f"{i}*x" for i in range(1, n + 1))
    assert len(text) <= MAX_LENGTH
    e = parse(text, "w")
    x = np.array([1.0, 2.0, -3.0])
    got = e.evaluate(resolver({"x": x}), backend="numpy")
    ref = np.zeros(3)
    for i in range(1, n + 1):  # integers below 2**53: every partial sum is exact
        ref = ref + i * x
    np.testing.assert_array_equal(got, ref)
    hx = hy.make_vars("x")
    h = e.evaluate(resolver({"x": hx}))  # the heyoka backend walks the chain with a loop too
    assert isinstance(h, hy.expression)


@pytest.mark.parametrize("text", ["+".join(["x"] * 4000), "-" * 4000 + "x", "**".join(["x"] * 3000)])
def test_beyond_the_parsers_limit_is_an_input_error(text):
    assert len(text) <= MAX_LENGTH
    with pytest.raises(InputError, match="Python's parser|100 levels"):
        parse(text, "w")


# --------------------------------------------------------------------------- abs, min, max
def _heyoka_and_numpy(text, pts):
    x, y = hy.make_vars("x", "y")
    e = parse(text, "t")
    got = hy.cfunc([e.evaluate(resolver({"x": x, "y": y}))], [x, y])(pts)[0]
    return got, e.evaluate(resolver({"x": pts[0], "y": pts[1]}), backend="numpy")


ABS_MIN_MAX_POINTS = np.array([[-2.0, 0.0, -0.0, 1.5, 3.0, 3.0, -1e-300, 7.0],
                               [1.0, 0.0, 2.0, -1.5, 3.0, -3.0, 1e-300, 7.0]])


@pytest.mark.parametrize("text,ref", [
    ("abs(x)", lambda x, y: np.abs(x)),
    ("min(x, y)", lambda x, y: np.minimum(x, y)),
    ("max(x, y)", lambda x, y: np.maximum(x, y)),
    ("min(x, y, 0.5)", lambda x, y: np.minimum(np.minimum(x, y), 0.5)),
    ("max(abs(x), y, -1)", lambda x, y: np.maximum(np.maximum(np.abs(x), y), -1.0)),
    ("min(x, 1e-300)", lambda x, y: np.minimum(x, 1e-300)),  # exact where (a+b-|a-b|)/2 would round to 0
])
def test_abs_min_max_are_exact_in_heyoka_and_numpy(text, ref):
    # select() returns one of its arguments unchanged: equality with numpy, at ties and zeros too
    got, via_numpy = _heyoka_and_numpy(text, ABS_MIN_MAX_POINTS)
    want = ref(*ABS_MIN_MAX_POINTS)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(via_numpy, want)


def test_abs_and_max_integrate_in_taylor_mode():
    # x' = max(x, -x) = |x|: x0 e^t for x0 > 0 and x0 e^-t for x0 < 0 (select in Taylor mode)
    x = hy.make_vars("x")
    for x0, rate in ((0.3, 1.0), (-0.3, -1.0)):
        for text in ("max(x, -x)", "abs(x)"):
            ta = hy.taylor_adaptive([(x, parse(text, "t").evaluate(resolver({"x": x})))], [x0])
            ta.propagate_until(2.0)
            # the integrator's tolerance is eps per step; 2 time units of exponential growth
            assert ta.state[0] == pytest.approx(x0 * np.exp(rate * 2.0), rel=1e-14)


# --------------------------------------------------------------------------- conditions for --prob
COND_PTS = {"x": np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 0.7]), "y": np.array([1.0, -1.0, 2.0, 0.0, 3.0, -2.0])}


@pytest.mark.parametrize("text,ref", [
    ("0 < x < 1", lambda x, y: (0 < x) & (x < 1)),
    ("0 <= x <= 1 < y", lambda x, y: (0 <= x) & (x <= 1) & (1 < y)),
    ("-1 < x <= y", lambda x, y: (-1 < x) & (x <= y)),
    ("(x < 0.6) & (y > 0)", lambda x, y: (x < 0.6) & (y > 0)),
    ("(x < 0) | (y < 0)", lambda x, y: (x < 0) | (y < 0)),
    # Python's precedence: & binds tighter than |
    ("(x < 0) & (y > 0) | (x > 1)", lambda x, y: ((x < 0) & (y > 0)) | (x > 1)),
    ("(x > 0) & (not (y > 0)) | (0 < y < 1)", lambda x, y: ((x > 0) & ~(y > 0)) | ((0 < y) & (y < 1))),
    ("(0 < x < 1) & (abs(y) >= 2)", lambda x, y: (0 < x) & (x < 1) & (np.abs(y) >= 2)),
])
def test_chained_comparisons_and_bitwise_logic_match_numpy(text, ref):
    got = parse(text, "--prob", logic=True).evaluate(resolver(COND_PTS), backend="numpy")
    np.testing.assert_array_equal(got, ref(COND_PTS["x"], COND_PTS["y"]))


@pytest.mark.parametrize("text,fragment", [
    ("x < 1 & y > 2", "binds tighter than comparisons"),
    ("x | (y < 1)", "'x'"),
    ("(x < 1) ^ (y < 1)", "use ** for powers"),
    ("x == 1", "'=='"),
])
def test_condition_mistakes_have_hints(text, fragment):
    with pytest.raises(InputError, match=None) as ei:
        parse(text, "--prob", logic=True)
    assert str(ei.value).startswith("--prob: ") and fragment in str(ei.value), str(ei.value)


def test_caret_outside_conditions_hints_at_powers():
    with pytest.raises(InputError, match=r"'\^' is not supported in 'x\^2': use \*\* for powers"):
        parse("x^2", "case.yaml: dynamics.v")


# --------------------------------------------------------------------------- through the CLI
def test_expand_with_functions_of_constants_gives_the_same_map(tmp_path, write_case):
    """exp(0) = 1 and sqrt(4)/2 = 1 exactly, and multiplying by 1, 2 and halving are exact:
    the coefficients must be identical to those of the plain case."""
    from cli_harness import run
    from conftest import harmonic
    from ettcli.io.ettfile import read_ett

    plain, folded = tmp_path / "plain.h5", tmp_path / "folded.h5"
    assert run("expand", write_case(harmonic(), "a.yaml"), "-o", plain).exit_code == 0
    c = harmonic()
    c["dynamics"]["v"] = "-k*x*exp(0)*sqrt(4)/2"
    r = run("expand", write_case(c, "b.yaml"), "-o", folded)
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(read_ett(folded).coefficients, read_ett(plain).coefficients)


def test_prob_with_ampersand_and_chains_equals_the_and_form(tmp_path, write_case):
    """The same samples (same seed): '&' and a chained comparison count exactly the samples
    that 'and' counts."""
    import json

    from cli_harness import run
    from conftest import harmonic

    c = harmonic(uncertainty={"x": {"distribution": "normal", "std": 0.01},
                              "v": {"distribution": "normal", "std": 0.02}})
    out = tmp_path / "h.h5"
    assert run("expand", write_case(c), "-o", out).exit_code == 0
    forms = ["(x < nominal.x) & (t > nominal.t) | (x > nominal.x + 0.01)",
             "x < nominal.x and t > nominal.t or x > nominal.x + 0.01",
             "nominal.t - 0.01 < t < nominal.t + 0.01",
             "t > nominal.t - 0.01 and t < nominal.t + 0.01"]
    args = ["propagate", out, "--samples", "4000", "--seed", "3", "--json"]
    for f in forms:
        args += ["--prob", f]
    r = run(*args)
    assert r.exit_code == 0, r.output
    p = [q["p"] for q in json.loads(r.stdout)["probabilities"]]
    assert p[0] == p[1] and p[2] == p[3]
    assert 0.0 < p[0] < 1.0 and 0.0 < p[2] < 1.0  # not trivially equal


def test_integer_powers_above_16_are_products_too():
    """x**17 stayed heyoka's pow, whose Taylor recurrence divides by the base: x' = 1 + x**17
    from 0 stopped with non-finite values (a review); by squaring it is products, and the
    value is x's power to rounding."""
    x = hy.make_vars("x")
    for n in (17, 33, -20, 100):
        ex = parse(f"x**{n}", "t").evaluate(resolver({"x": x}))
        assert "pow" not in str(ex), n
        v = hy.cfunc([ex], [x])(np.array([[1.03]]))[0, 0]
        assert abs(v - 1.03**n) <= 1e-14 * abs(1.03**n), (n, v)
    ta = hy.taylor_adaptive([(x, 1.0 + parse("x**17", "t").evaluate(resolver({"x": x})))], [0.0])
    ta.propagate_until(0.5)
    # x = t + t**18 / 18 + O(t**35): the next term is ~1e-11 at t = 0.5
    assert abs(ta.state[0] - (0.5 + 0.5**18 / 18)) < 1e-10


@pytest.mark.parametrize("text,ref", [("2**x", 2.0**0.7), ("pi**x", math.pi**0.7), ("(1+1)**(x*0.5)", 2.0**0.35),
                                      ("x**2**x", 0.7**(2.0**0.7))])
def test_a_number_to_the_power_of_an_expression(text, ref):
    """It was an internal error (a float ** a heyoka expression; found by a review)."""
    x = hy.make_vars("x")
    ex = parse(text, "t").evaluate(resolver({"x": x}))
    assert abs(hy.cfunc([ex], [x])(np.array([[0.7]]))[0, 0] - ref) <= 1e-15 * abs(ref)


@pytest.mark.parametrize("text, condition", [
    ("x < 1", True), ("1 < 2", True), ("(x < 1) & (y > 2)", True), ("not x < 1", True),
    ("abs(x) < 1 or y > 2", True), ("x - 3", False), ("sqrt(x**2 + y**2)", False), ("2", False)])
def test_is_condition_is_the_one_rule_of_every_condition_key(text, condition):
    """``Expression.is_condition``: what a `prob`, a monitor's success and a stop condition
    accept (one rule, read from the tree; propagate checked the evaluated dtype before)."""
    from ettcli.model.expressions import parse

    assert parse(text, "prob", logic=True).is_condition is condition
