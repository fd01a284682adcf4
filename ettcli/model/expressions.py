"""Safe expressions: parsed with :mod:`ast`, never ``eval``-ed.

The grammar is Python's, restricted to: numbers; names; ``net[i]`` (output ``i`` of a
network); ``+ - * / **`` and unary ``-``/``+``; calls of the functions in
:data:`FUNCTIONS`. For probability expressions (probabilities of ``ett propagate``) comparisons
(``< <= > >=``, chained as in ``0 < x < 1``), ``and``, ``or``, ``not`` and the element-wise
``&`` and ``|`` are allowed too.

An expression is parsed once into an :class:`Expression` and then *evaluated* with a
backend: ``"heyoka"`` builds a heyoka expression (for dynamics, events, network inputs),
``"numpy"`` computes on arrays (for probabilities and quantiles of outputs), ``"torch"`` on
torch tensors, differentiably (the closed loop of ``ett train``'s closed-loop mode).

Parsing also *folds constants*: every subexpression without names (``sqrt(2)``, ``2*pi``,
``exp(0)``) is computed once, in double precision, and an undefined or overflowing one
(``1/0``, ``2**10000``, ``log(-1)``, ``sqrt(-1)``) is an :class:`InputError` naming where the
text came from. A division by a constant zero (``x/0``) is one too.

Limits (so that no input reaches Python's recursion limit): an expression has at most
:data:`MAX_LENGTH` characters and at most :data:`MAX_DEPTH` levels of nesting, where each
function call, unary sign, power, comparison or parenthesised operation is a level and a flat
run of ``+``/``-`` (or of ``*``/``/``) is one level however many terms it has. Python's parser
itself stops at about 3,000 operations in a row (``x+x+...``); that too is an InputError.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import InputError

__all__ = ["Expression", "parse", "FUNCTIONS", "MAX_LENGTH", "MAX_DEPTH", "RESERVED", "RESERVED_FOR_MAPS", "name_problem"]

MAX_LENGTH = 10_000
"""The longest expression accepted, in characters."""

MAX_DEPTH = 100
"""The deepest nesting accepted (see the module docstring for what a level is)."""


def _hy():
    import heyoka as hy

    return hy


def _hx(v):
    """``v`` as a heyoka expression (numbers become constants)."""
    hy = _hy()
    return v if isinstance(v, hy.expression) else hy.expression(float(v))


#: Integer powers up to this exponent become products (beyond it, heyoka's pow: an exponent
#: that large only overflows anyway)
MAX_PRODUCT_POWER = 1024


def _hy_pow(base, exponent):
    """Powers for heyoka: integer exponents become products.

    heyoka's Taylor recurrence for ``pow`` divides by the base, which gives NaN where the
    base is zero (e.g. ``x**3`` at ``x = 0``); products have no such singularity.
    """
    hy = _hy()
    if isinstance(exponent, (int, float)) and float(exponent).is_integer() and abs(exponent) <= MAX_PRODUCT_POWER:
        n = int(exponent)
        if n == 0:
            return hy.expression(1.0)
        if abs(n) <= 16:  # a chain of products (as since the first release: the same bits)
            prod = base
            for _ in range(abs(n) - 1):
                prod = prod * base
        else:  # by squaring: x**17 stayed heyoka's pow and its Taylor recurrence divided by x = 0 (a review)
            prod, sq, k = None, base, abs(n)
            while k:
                if k & 1:
                    prod = sq if prod is None else prod * sq
                k >>= 1
                if k:
                    sq = sq * sq
        return prod if n > 0 else 1.0 / prod
    if isinstance(exponent, (int, float)) and exponent == 0.5:
        return hy.sqrt(base)
    return base**exponent


def _hy_abs(a):
    """``|a|`` as ``select(a < 0, -a, a)``: exact, and +0 at 0 (heyoka has no abs)."""
    hy = _hy()
    a = _hx(a)
    return hy.select(hy.lt(a, 0.0), -a, a)


def _hy_min(*args):
    """``min`` as nested ``select(b < a, b, a)``: exact (no rounding, unlike ``(a+b-|a-b|)/2``),
    the first argument at ties."""
    hy = _hy()
    out = _hx(args[0])
    for b in args[1:]:
        b = _hx(b)
        out = hy.select(hy.lt(b, out), b, out)
    return out


def _hy_max(*args):
    """``max`` as nested ``select(b > a, b, a)``; see :func:`_hy_min`."""
    hy = _hy()
    out = _hx(args[0])
    for b in args[1:]:
        b = _hx(b)
        out = hy.select(hy.gt(b, out), b, out)
    return out


def _np_sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _np_min(*args):
    out = args[0]
    for b in args[1:]:
        out = np.minimum(out, b)
    return out


def _np_max(*args):
    out = args[0]
    for b in args[1:]:
        out = np.maximum(out, b)
    return out


VARIADIC = (2, None)
"""The arity of ``min`` and ``max``: two arguments or more."""

# name -> (number of arguments, heyoka builder, numpy function); the number of arguments is
# an int, or (least, None) for "least or more"
FUNCTIONS: dict[str, tuple[int | tuple, Callable, Callable]] = {
    "sin": (1, lambda a: _hy().sin(a), np.sin),
    "cos": (1, lambda a: _hy().cos(a), np.cos),
    "tan": (1, lambda a: _hy().tan(a), np.tan),
    "asin": (1, lambda a: _hy().asin(a), np.arcsin),
    "acos": (1, lambda a: _hy().acos(a), np.arccos),
    "atan": (1, lambda a: _hy().atan(a), np.arctan),
    "atan2": (2, lambda a, b: _hy().atan2(a, b), np.arctan2),
    "sinh": (1, lambda a: _hy().sinh(a), np.sinh),
    "cosh": (1, lambda a: _hy().cosh(a), np.cosh),
    "tanh": (1, lambda a: _hy().tanh(a), np.tanh),
    "asinh": (1, lambda a: _hy().asinh(a), np.arcsinh),
    "acosh": (1, lambda a: _hy().acosh(a), np.arccosh),
    "atanh": (1, lambda a: _hy().atanh(a), np.arctanh),
    "exp": (1, lambda a: _hy().exp(a), np.exp),
    "log": (1, lambda a: _hy().log(a), np.log),
    "sqrt": (1, lambda a: _hy().sqrt(a), np.sqrt),
    "sigmoid": (1, lambda a: _hy().sigmoid(a), _np_sigmoid),
    "erf": (1, lambda a: _hy().erf(a), lambda a: _np_erf(a)),
    "abs": (1, _hy_abs, np.abs),
    "min": (VARIADIC, _hy_min, _np_min),
    "max": (VARIADIC, _hy_max, _np_max),
}


def _torch_function(name: str):
    """The torch function of :data:`FUNCTIONS`' ``name`` (torch is imported only when used)."""
    import torch

    if name == "min":
        return lambda *a: _reduce_pairs(torch.minimum, a)
    if name == "max":
        return lambda *a: _reduce_pairs(torch.maximum, a)
    if name == "atan2":
        return lambda a, b: torch.atan2(*_tensors(a, b))
    fn = {"asin": torch.asin, "acos": torch.acos, "atan": torch.atan, "asinh": torch.asinh, "acosh": torch.acosh,
          "atanh": torch.atanh, "abs": torch.abs, "erf": torch.special.erf}.get(name) or getattr(torch, name)
    return lambda a: fn(_tensors(a)[0])


def _tensors(*args):
    """``args`` as torch tensors (a folded constant is a Python float; it takes the others' dtype)."""
    import torch

    ref = next((a for a in args if isinstance(a, torch.Tensor)), None)
    dtype = ref.dtype if ref is not None else torch.float64
    return [a if isinstance(a, torch.Tensor) else torch.as_tensor(a, dtype=dtype) for a in args]


def _reduce_pairs(fn, args):
    ts = _tensors(*args)
    out = ts[0]
    for b in ts[1:]:
        out = fn(out, b)
    return out


def _fold_sigmoid(x):
    """``1/(1+exp(-x))`` without overflow for very negative ``x``."""
    if x >= 0:
        return 1.0 / (1.0 + np.exp(-x))
    e = np.exp(x)
    return e / (1.0 + e)


def _np_erf(a):
    """erf on arrays (numpy has none; math.erf element by element, exact to its last bit)."""
    arr = np.asarray(a, dtype=np.float64)
    return np.frompyfunc(math.erf, 1, 1)(arr).astype(np.float64) if arr.ndim else math.erf(float(arr))


# constant folding uses the numpy functions, except where those are missing or overflow
# on the way to a finite value
_FOLD = {"erf": lambda a: math.erf(a), "sigmoid": _fold_sigmoid}

CONSTANTS = {"pi": math.pi}
#: names a state, parameter or definition may not take: time, the constants, the functions
RESERVED = frozenset({"t", *CONSTANTS, *FUNCTIONS})
#: the names a map's inputs and outputs may not take ('t' is the event time's output)
RESERVED_FOR_MAPS = RESERVED - {"t"}


def name_problem(name) -> str | None:
    """What is wrong with ``name`` as the name of a state, parameter, definition or network
    (None if nothing): expressions read names as Python identifiers in Unicode NFKC form, so a
    name that is not one, is a keyword, folds to another, or is reserved would be read as
    something else (``pi`` as the constant, ``ｋ`` as ``k``)."""
    import keyword
    import unicodedata

    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        return (f"{name!r} is not a valid name; use letters, digits and '_', not starting with a digit, "
                "and not a Python keyword")
    folded = unicodedata.normalize("NFKC", name)
    if folded != name:
        return (f"{name!r} is not in the form expressions read names in (Unicode NFKC: fullwidth, mathematical, "
                f"the micro sign or a decomposed letter), they read it as {folded!r}; name it {folded!r}")
    if name in RESERVED:
        return f"{name!r} is reserved (time 't', constants and function names); rename it"
    return None

_ARITH = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
}
_CMP = {
    ast.Lt: np.less,
    ast.LtE: np.less_equal,
    ast.Gt: np.greater,
    ast.GtE: np.greater_equal,
}
_LOGIC_BIN = {ast.BitAnd: np.logical_and, ast.BitOr: np.logical_or}
_SYMBOL = {ast.Mod: "%", ast.FloorDiv: "//", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>",
           ast.BitAnd: "&", ast.BitOr: "|", ast.BitXor: "^", ast.Invert: "~", ast.Eq: "==", ast.NotEq: "!=",
           ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in"}


def _arity_ok(arity, n: int) -> bool:
    if isinstance(arity, tuple):
        least, most = arity
        return n >= least and (most is None or n <= most)
    return n == arity


def _arity_text(arity) -> str:
    if isinstance(arity, tuple):
        least, most = arity
        return f"{least} or more arguments" if most is None else f"{least} to {most} arguments"
    return f"{arity} argument" + ("" if arity == 1 else "s")


def _show(text: str, limit: int = 100) -> str:
    """``repr(text)``, shortened in the middle for very long expressions."""
    r = repr(text)
    return r if len(r) <= limit else f"{r[: limit // 2]}...{r[-limit // 2:]} ({len(text)} characters)"


def _snippet(node, src: str) -> str:
    """The source text of ``node`` (no recursion, unlike :func:`ast.unparse`), shortened."""
    seg = ast.get_source_segment(src, node) or type(node).__name__
    return seg if len(seg) <= 60 else seg[:57] + "..."


@dataclass(frozen=True)
class Expression:
    """A parsed, validated expression. ``where`` names its origin for error messages."""

    text: str
    tree: ast.AST
    where: str
    logic: bool = False
    dotted: bool = False

    @property
    def names(self) -> set[str]:
        """Plain names used (excluding function names and network names)."""
        out = set()
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Name) and not getattr(node, "_ett_role", None):
                out.add(node.id)
            elif isinstance(node, ast.Attribute):
                out.add(f"{node.value.id}.{node.attr}")
        return out

    @property
    def networks(self) -> set[str]:
        return {n.id for n in ast.walk(self.tree) if getattr(n, "_ett_role", None) == "network"}

    @property
    def is_condition(self) -> bool:
        """Whether the expression is a condition (a comparison, and/or/not, or ``&``/``|`` of
        conditions) rather than a number: the one rule for every key and flag that takes a
        condition (``x - 3`` as a condition would hold wherever x != 3)."""
        return _is_condition(self.tree.body)

    def evaluate(self, resolve: Callable[[str], object], network: Callable[[str, int], object] | None = None,
                 backend: str = "heyoka"):
        """Evaluate with ``resolve(name)`` and ``network(name, index)`` supplying values.

        ``resolve`` raises :class:`KeyError` for names it does not know; the error then
        lists ``known`` (if ``resolve`` has a ``known`` attribute). Constant subexpressions
        were folded when parsing and come back as Python floats.
        """
        return _Evaluator(self, resolve, network, backend).visit(self.tree.body)


def parse(text, where: str, *, logic: bool = False, dotted: bool = False) -> Expression:
    """Parse ``text`` (a string or a number) into an :class:`Expression`.

    ``where`` is the YAML path or flag the text came from; every error names it. With
    ``logic`` comparisons, ``and``/``or``/``not`` and ``&``/``|`` are allowed; with
    ``dotted`` names of the form ``a.b`` (e.g. ``nominal.x``) are. Constant subexpressions
    are folded (an undefined or overflowing one is an :class:`InputError`), and the limits
    :data:`MAX_LENGTH` and :data:`MAX_DEPTH` are enforced.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise InputError(where, f"expected an expression (a string or a number), got {type(text).__name__} {text!r}")
    src = str(text).strip()
    if not src:
        raise InputError(where, "empty expression; write e.g. 'x*sin(y)'")
    if len(src) > MAX_LENGTH:
        raise InputError(where, f"the expression {_show(src)} is longer than the limit of {MAX_LENGTH:,} characters; "
                                "split it into named parts under 'definitions:' and combine those")
    too_deep = (f"the expression {_show(src)} is nested more than {MAX_DEPTH} levels deep (the limit); split it "
                "into named parts under 'definitions:' and combine those")
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        if "too many nested" in str(exc.msg):
            raise InputError(where, too_deep) from None
        raise InputError(where, f"cannot parse {_show(src)} ({exc.msg}); write an arithmetic expression such as "
                                "'-k*x + sin(v)'") from None
    except (RecursionError, MemoryError):  # the parser's own stack limit, on thousands of operations in a row
        raise InputError(where, f"the expression {_show(src)} chains or nests more operations than Python's parser "
                                "takes (about 3,000 in a row); split it into named parts under 'definitions:' and "
                                "combine those") from None
    except ValueError as exc:  # e.g. an integer literal of more than 4300 digits
        raise InputError(where, f"cannot parse {_show(src)} ({exc}); write an arithmetic expression such as "
                                "'-k*x + sin(v)'") from None
    if _depth(tree.body) > MAX_DEPTH:
        raise InputError(where, too_deep)
    _validate(tree.body, src, where, logic, dotted)
    _fold(tree.body, src, where)
    return Expression(src, tree, where, logic, dotted)


def _op_class(node):
    """``"add"`` for ``+``/``-``, ``"mul"`` for ``*``/``/``, else None: the left-associative chains."""
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, (ast.Add, ast.Sub)):
            return "add"
        if isinstance(node.op, (ast.Mult, ast.Div)):
            return "mul"
    return None


def _spine(node):
    """A chain ``a + b - c + ...`` as ``(a, [(Add, b), (Sub, c), ...])``, without recursion.

    The chain stops at an operand of another kind, or at a folded constant.
    """
    cls = _op_class(node)
    rest = []
    while cls is not None and _op_class(node) == cls and not hasattr(node, "_ett_const"):
        rest.append((node.op, node.right))
        node = node.left
    rest.reverse()
    return node, rest


def _children(node) -> list:
    """The operand subexpressions of ``node`` (a chain's operands for a chain)."""
    if _op_class(node):
        first, rest = _spine(node)
        return [first] + [r for _, r in rest]
    if isinstance(node, ast.Call):
        return list(node.args) + [k.value for k in node.keywords]
    return [c for c in ast.iter_child_nodes(node) if isinstance(c, ast.expr)]


def _depth(root) -> int:
    """The nesting depth of ``root`` (leaves count 0; a chain is one level), iteratively."""
    deepest = 0
    stack = [(root, 0)]
    while stack:
        node, d = stack.pop()
        kids = _children(node)
        if kids:
            deepest = max(deepest, d + 1)
            stack.extend((k, d + 1) for k in kids)
    return deepest


def _is_condition(node) -> bool:
    return (isinstance(node, (ast.Compare, ast.BoolOp))
            or isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not)
            or isinstance(node, ast.BinOp) and type(node.op) in _LOGIC_BIN)


def _validate(root, src, where, logic, dotted=False):
    """Reject every construct outside the grammar; mark function, network and namespace names."""
    shown = _show(src)

    def bad(what):
        raise InputError(where, f"{what} is not allowed in {shown}; use numbers, names, + - * / **, and functions "
                                f"({', '.join(sorted(FUNCTIONS))})")

    def xor():
        raise InputError(where, f"'^' is not supported in {shown}: use ** for powers (x**2)"
                                + ("; combine conditions with &, |, and, or, not" if logic else ""))

    stack = [root]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                bad(f"the literal {node.value!r}")
            try:
                finite = math.isfinite(float(node.value))
            except OverflowError:
                finite = False
            if not finite:
                raise InputError(where, f"the number {_snippet(node, src)} in {shown} is beyond double precision "
                                        "(about 1.8e308); use a finite number")
            continue
        if isinstance(node, ast.Name):
            continue
        if dotted and isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            node.value._ett_role = "namespace"
            continue
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.BitXor):
                xor()
            if type(node.op) in _LOGIC_BIN:
                sym = _SYMBOL[type(node.op)]
                if not logic:
                    bad(f"the operator '{sym}' (only a condition such as `prob` takes one)")
                for side in (node.left, node.right):
                    if not _is_condition(side):
                        raise InputError(where, f"'{sym}' combines conditions, but {_snippet(side, src)!r} in {shown} "
                                                f"is not one: '{sym}' binds tighter than comparisons, so put each "
                                                f"comparison in parentheses, e.g. '(x < 1) {sym} (y > 2)', or use "
                                                f"'{'and' if sym == '&' else 'or'}'")
            elif type(node.op) not in _ARITH and not isinstance(node.op, ast.Pow):
                bad(f"the operator '{_SYMBOL.get(type(node.op), type(node.op).__name__)}'")
            stack.extend((node.right, node.left))
            continue
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, (ast.USub, ast.UAdd)) or isinstance(node.op, ast.Not) and logic:
                stack.append(node.operand)
                continue
            bad(f"the unary operator '{_SYMBOL.get(type(node.op), type(node.op).__name__)}'")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
                name = node.func.id if isinstance(node.func, ast.Name) else _snippet(node.func, src)
                raise InputError(where, f"unknown function {name!r} in {shown}; known functions: "
                                        f"{', '.join(sorted(FUNCTIONS))}")
            if node.keywords:
                bad("a keyword argument")
            arity = FUNCTIONS[node.func.id][0]
            if not _arity_ok(arity, len(node.args)):
                raise InputError(where, f"{node.func.id}() takes {_arity_text(arity)}, got {len(node.args)} in {shown}")
            node.func._ett_role = "function"
            stack.extend(reversed(node.args))
            continue
        if isinstance(node, ast.Subscript):
            idx = node.slice
            if not isinstance(node.value, ast.Name) or not (isinstance(idx, ast.Constant) and isinstance(idx.value, int)
                                                             and not isinstance(idx.value, bool)):
                bad(f"the subscript {_snippet(node, src)!r} (only net[i] with an integer i)")
            node.value._ett_role = "network"
            continue
        if logic and isinstance(node, ast.Compare):
            for op in node.ops:
                if type(op) not in _CMP:
                    bad(f"the comparison '{_SYMBOL.get(type(op), type(op).__name__)}' (use < <= > >=, chained as "
                        "in '0 < x < 1')")
            stack.extend(reversed([node.left, *node.comparators]))
            continue
        if logic and isinstance(node, ast.BoolOp):
            stack.extend(reversed(node.values))
            continue
        if isinstance(node, (ast.Compare, ast.BoolOp)):
            bad("a comparison (only a condition such as `prob` takes one)")
        bad(f"'{_snippet(node, src)}'")


def _fold(root, src, where) -> None:
    """Compute every constant subexpression once (``node._ett_const``), innermost first.

    Arithmetic is numpy's double precision with floating-point errors raised, so ``1/0``,
    ``2**10000``, ``log(-1)`` and ``sqrt(-1)`` are errors rather than inf or NaN; underflow
    to zero (``2**-10000``) is fine. A division by a constant zero is an error too.
    """
    order, stack = [], [root]
    while stack:  # pre-order; reversed, every node comes after its operands
        node = stack.pop()
        order.append(node)
        stack.extend(_children(node))
    for node in reversed(order):
        if _op_class(node) == "mul":
            for op, operand in _spine(node)[1]:
                if isinstance(op, ast.Div) and getattr(operand, "_ett_const", None) == 0.0:
                    which = ("" if isinstance(operand, ast.Constant)
                             else f" (the divisor {_snippet(operand, src)!r} is 0)")
                    raise InputError(where, f"{_snippet(node, src)!r} divides by zero{which} in {_show(src)}; fix the "
                                            "divisor")
        value = _const_of(node)
        if value is None:
            continue
        try:
            with np.errstate(divide="raise", over="raise", invalid="raise", under="ignore"):
                result = float(value())
        except (FloatingPointError, ZeroDivisionError, OverflowError, ValueError) as exc:
            text = str(exc)
            why = ("divides by zero" if "divide" in text or "division" in text else
                   "overflows double precision (beyond about 1.8e308)" if "overflow" in text or "range" in text else
                   "is undefined (an argument outside the function's domain)")
            raise InputError(where, f"{_snippet(node, src)!r} {why} in {_show(src)}; fix the constant") from None
        if not math.isfinite(result):
            raise InputError(where, f"{_snippet(node, src)!r} is not a finite number in {_show(src)}; fix the "
                                    "constant")
        node._ett_const = result


def _const_of(node):
    """A thunk computing ``node`` from its folded operands, or None if it is not constant."""
    if isinstance(node, ast.Constant):
        return lambda: np.float64(node.value)
    if isinstance(node, ast.Name) and node.id in CONSTANTS:
        return lambda: np.float64(CONSTANTS[node.id])
    kids = _children(node)
    if not kids or not all(hasattr(k, "_ett_const") for k in kids):
        return None
    vals = [np.float64(k._ett_const) for k in kids]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        return lambda: -vals[0] if isinstance(node.op, ast.USub) else vals[0]
    if isinstance(node, ast.BinOp) and _op_class(node):
        _, rest = _spine(node)

        def chain():
            acc = vals[0]
            for (op, _), v in zip(rest, vals[1:]):
                acc = _ARITH[type(op)](acc, v)
            return acc

        return chain
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
        return lambda: np.power(vals[0], vals[1])
    if isinstance(node, ast.Call):
        name = node.func.id
        fn = _FOLD.get(name) or FUNCTIONS[name][2]
        return lambda: fn(*vals)
    return None  # comparisons and logic stay unfolded


class _Evaluator:
    def __init__(self, expr: Expression, resolve, network, backend):
        self.expr = expr
        self.resolve = resolve
        self.network = network
        self.backend = backend
        if backend not in ("heyoka", "numpy", "torch"):
            raise ValueError(f"unknown backend {backend!r}")

    def error(self, msg):
        raise InputError(self.expr.where, f"{msg} in {_show(self.expr.text)}")

    def visit(self, node):
        const = getattr(node, "_ett_const", None)
        if const is not None:
            return const
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, (ast.Name, ast.Attribute)):
            name = node.id if isinstance(node, ast.Name) else f"{node.value.id}.{node.attr}"
            if name in CONSTANTS:
                return CONSTANTS[name]
            try:
                return self.resolve(name)
            except KeyError:
                known = getattr(self.resolve, "known", None)
                hint = f"; known names: {', '.join(known)}" if known else "; check the spelling"
                raise InputError(self.expr.where, f"unknown name {name!r} in {_show(self.expr.text)}{hint}") from None
        if _op_class(node):  # a flat chain: a loop, not a recursion per term
            first, rest = _spine(node)
            acc = self.visit(first)
            for op, right in rest:
                acc = _ARITH[type(op)](acc, self.visit(right))
            return acc
        if isinstance(node, ast.BinOp):
            a = self.visit(node.left)
            b = self.visit(node.right)
            if isinstance(node.op, ast.Pow):
                if self.backend == "heyoka":
                    try:
                        # a number to the power of an expression: heyoka's ** needs an expression base
                        return _hy_pow(a, b) if isinstance(b, float) else _hx(a) ** b
                    except (RuntimeError, OverflowError) as exc:  # e.g. x**1e20: heyoka's numeric conversion
                        self.error(f"a power heyoka cannot form ({' '.join(str(exc).split())}: an exponent out of "
                                   "range?); use a smaller exponent")
                if self.backend == "torch":
                    return a**b  # a tensor or a float on either side (float ** tensor is torch's rpow)
                return np.power(a, b)
            if self.backend == "torch":
                import torch

                return (torch.logical_and if isinstance(node.op, ast.BitAnd) else torch.logical_or)(*_tensors(a, b))
            return _LOGIC_BIN[type(node.op)](a, b)
        if isinstance(node, ast.UnaryOp):
            v = self.visit(node.operand)
            if isinstance(node.op, ast.USub):
                return -v
            if isinstance(node.op, ast.UAdd):
                return v
            if self.backend == "torch":
                import torch

                return torch.logical_not(_tensors(v)[0])
            return np.logical_not(v)
        if isinstance(node, ast.Call):
            _, hyf, npf = FUNCTIONS[node.func.id]
            args = [self.visit(a) for a in node.args]
            if self.backend == "heyoka":
                return hyf(*[_hx(a) for a in args])
            if self.backend == "torch":
                return _torch_function(node.func.id)(*args)
            if npf is None:
                self.error(f"{node.func.id}() is not available here")
            return npf(*args)
        if isinstance(node, ast.Subscript):
            name, idx = node.value.id, node.slice.value
            if self.network is None:
                self.error(f"{name}[{idx}]: networks are not available here")
            try:
                return self.network(name, idx)
            except KeyError:
                known = getattr(self.network, "known", None) or getattr(self.resolve, "networks", None)
                hint = f"; networks: {', '.join(known)}" if known else "; define it under 'networks:'"
                raise InputError(self.expr.where, f"unknown name {name!r} in {_show(self.expr.text)} (used as a "
                                                  f"network){hint}") from None
        if isinstance(node, ast.Compare):  # chained as in Python: 0 < x < 1 is (0 < x) & (x < 1)
            vals = [self.visit(node.left)] + [self.visit(c) for c in node.comparators]
            out = None
            torch_ = self.backend == "torch"
            for op, a, b in zip(node.ops, vals, vals[1:]):
                if torch_:
                    import torch

                    r = getattr(torch, _CMP[type(op)].__name__)(*_tensors(a, b))  # less, less_equal, ...
                    out = r if out is None else torch.logical_and(out, r)
                else:
                    r = _CMP[type(op)](a, b)
                    out = r if out is None else np.logical_and(out, r)
            return out
        if isinstance(node, ast.BoolOp):
            vals = [self.visit(v) for v in node.values]
            if self.backend == "torch":
                import torch

                op = torch.logical_and if isinstance(node.op, ast.And) else torch.logical_or
                out = _tensors(vals[0])[0]
                for v in vals[1:]:
                    out = op(out, _tensors(v)[0])
                return out
            op = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
            out = vals[0]
            for v in vals[1:]:
                out = op(out, v)
            return out
        raise AssertionError(f"unvalidated node {ast.dump(node)}")  # pragma: no cover
