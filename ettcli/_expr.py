"""Safe expressions: parsed with :mod:`ast`, never ``eval``-ed.

The grammar is Python's, restricted to: numbers; names; ``net[i]`` (output ``i`` of a
network); ``+ - * / **`` and unary ``-``/``+``; calls of the functions in
:data:`FUNCTIONS`. For probability expressions (``ett propagate --prob``) comparisons
(``< <= > >=``), ``and``, ``or`` and ``not`` are allowed too.

An expression is parsed once into an :class:`Expression` and then *evaluated* with a
backend: ``"heyoka"`` builds a heyoka expression (for dynamics, events, network inputs),
``"numpy"`` computes on arrays (for probabilities and quantiles of outputs).
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ._errors import InputError

__all__ = ["Expression", "parse", "FUNCTIONS"]


def _hy():
    import heyoka as hy

    return hy


def _hy_pow(base, exponent):
    """Powers for heyoka: integer exponents become products.

    heyoka's Taylor recurrence for ``pow`` divides by the base, which gives NaN where the
    base is zero (e.g. ``x**3`` at ``x = 0``); products have no such singularity.
    """
    hy = _hy()
    if isinstance(exponent, (int, float)) and float(exponent).is_integer() and abs(exponent) <= 16:
        n = int(exponent)
        if n == 0:
            return hy.expression(1.0)
        prod = base
        for _ in range(abs(n) - 1):
            prod = prod * base
        return prod if n > 0 else 1.0 / prod
    if isinstance(exponent, (int, float)) and exponent == 0.5:
        return hy.sqrt(base)
    return base**exponent


def _np_sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


# name -> (number of arguments, heyoka builder, numpy function)
FUNCTIONS: dict[str, tuple[int, Callable, Callable]] = {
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
    "erf": (1, lambda a: _hy().erf(a), None),
}

CONSTANTS = {"pi": math.pi}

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

    def evaluate(self, resolve: Callable[[str], object], network: Callable[[str, int], object] | None = None,
                 backend: str = "heyoka"):
        """Evaluate with ``resolve(name)`` and ``network(name, index)`` supplying values.

        ``resolve`` raises :class:`KeyError` for names it does not know; the error then
        lists ``known`` (if ``resolve`` has a ``known`` attribute).
        """
        return _Evaluator(self, resolve, network, backend).visit(self.tree.body)


def parse(text, where: str, *, logic: bool = False, dotted: bool = False) -> Expression:
    """Parse ``text`` (a string or a number) into an :class:`Expression`.

    ``where`` is the YAML path or flag the text came from; every error names it. With
    ``logic`` comparisons and ``and``/``or``/``not`` are allowed; with ``dotted`` names of
    the form ``a.b`` (e.g. ``nominal.x``) are.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise InputError(where, f"expected an expression (a string or a number), got {type(text).__name__} {text!r}")
    src = str(text).strip()
    if not src:
        raise InputError(where, "empty expression; write e.g. 'x*sin(y)'")
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        raise InputError(where, f"cannot parse {src!r} ({exc.msg}); write an arithmetic expression such as '-k*x + sin(v)'") from None
    _validate(tree.body, src, where, logic, dotted)
    return Expression(src, tree, where, logic, dotted)


def _validate(node, src, where, logic, dotted=False):
    def bad(what):
        raise InputError(where, f"{what} is not allowed in {src!r}; use numbers, names, + - * / **, and functions "
                                f"({', '.join(sorted(FUNCTIONS))})")

    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            bad(f"the literal {node.value!r}")
        return
    if isinstance(node, ast.Name):
        return
    if dotted and isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
        node.value._ett_role = "namespace"
        return
    if isinstance(node, ast.BinOp):
        if type(node.op) not in _ARITH and not isinstance(node.op, ast.Pow):
            bad(f"the operator '{type(node.op).__name__}'")
        _validate(node.left, src, where, logic, dotted)
        _validate(node.right, src, where, logic, dotted)
        return
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, (ast.USub, ast.UAdd)):
            _validate(node.operand, src, where, logic, dotted)
            return
        if isinstance(node.op, ast.Not) and logic:
            _validate(node.operand, src, where, logic, dotted)
            return
        bad(f"the unary operator '{type(node.op).__name__}'")
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            name = node.func.id if isinstance(node.func, ast.Name) else ast.unparse(node.func)
            raise InputError(where, f"unknown function {name!r} in {src!r}; known functions: {', '.join(sorted(FUNCTIONS))}")
        if node.keywords:
            bad("a keyword argument")
        arity = FUNCTIONS[node.func.id][0]
        if len(node.args) != arity:
            raise InputError(where, f"{node.func.id}() takes {arity} argument(s), got {len(node.args)} in {src!r}")
        node.func._ett_role = "function"
        for a in node.args:
            _validate(a, src, where, logic, dotted)
        return
    if isinstance(node, ast.Subscript):
        idx = node.slice
        if not isinstance(node.value, ast.Name) or not (isinstance(idx, ast.Constant) and isinstance(idx.value, int)
                                                         and not isinstance(idx.value, bool)):
            bad(f"the subscript {ast.unparse(node)!r} (only net[i] with an integer i)")
        node.value._ett_role = "network"
        return
    if logic and isinstance(node, ast.Compare):
        if len(node.ops) != 1 or type(node.ops[0]) not in _CMP:
            bad("a comparison other than a single < <= > >=")
        _validate(node.left, src, where, logic, dotted)
        _validate(node.comparators[0], src, where, logic, dotted)
        return
    if logic and isinstance(node, ast.BoolOp):
        for v in node.values:
            _validate(v, src, where, logic, dotted)
        return
    if isinstance(node, (ast.Compare, ast.BoolOp)):
        bad("a comparison (only a condition such as --prob takes one)")
    bad(f"'{ast.unparse(node)}'")


class _Evaluator:
    def __init__(self, expr: Expression, resolve, network, backend):
        self.expr = expr
        self.resolve = resolve
        self.network = network
        self.backend = backend
        if backend not in ("heyoka", "numpy"):
            raise ValueError(f"unknown backend {backend!r}")

    def error(self, msg):
        raise InputError(self.expr.where, f"{msg} in {self.expr.text!r}")

    def visit(self, node):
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
                raise InputError(self.expr.where, f"unknown name {name!r} in {self.expr.text!r}{hint}") from None
        if isinstance(node, ast.BinOp):
            a = self.visit(node.left)
            b = self.visit(node.right)
            if isinstance(node.op, ast.Pow):
                if self.backend == "heyoka":
                    if isinstance(b, float):
                        return _hy_pow(a, b)
                    return a**b
                return np.power(a, b)
            return _ARITH[type(node.op)](a, b)
        if isinstance(node, ast.UnaryOp):
            v = self.visit(node.operand)
            if isinstance(node.op, ast.USub):
                return -v
            if isinstance(node.op, ast.UAdd):
                return v
            return np.logical_not(v)
        if isinstance(node, ast.Call):
            _, hyf, npf = FUNCTIONS[node.func.id]
            args = [self.visit(a) for a in node.args]
            if self.backend == "heyoka":
                return hyf(*args)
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
                raise InputError(self.expr.where, f"unknown name {name!r} in {self.expr.text!r} (used as a "
                                                  f"network){hint}") from None
        if isinstance(node, ast.Compare):
            return _CMP[type(node.ops[0])](self.visit(node.left), self.visit(node.comparators[0]))
        if isinstance(node, ast.BoolOp):
            vals = [self.visit(v) for v in node.values]
            op = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
            out = vals[0]
            for v in vals[1:]:
                out = op(out, v)
            return out
        raise AssertionError(f"unvalidated node {ast.dump(node)}")  # pragma: no cover
