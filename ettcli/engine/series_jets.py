"""The directional jets' ODE by truncated Taylor arithmetic in the curve variable ``s``.

Along one direction the flow ``x(t; s) = sum_j x_j(t) s^j`` (``x_j`` the *normalised* jet,
``(1/j!) d^j x / ds^j`` at ``s = 0``) obeys ``x_j' = [f(x(t; s), p + s w)]_j``: the order-``j``
Taylor coefficient in ``s`` of the right-hand side evaluated on truncated power series. heyoka's
``var_ode_sys`` gets the same equations by differentiating ``f`` ``k`` times symbolically, and
its expressions grow faster than ``k^2`` per elementary function (each differentiation
multiplies the terms of a composite function: ``d^k sin(z(s))`` has as many terms as ``k`` has
partitions). Here every elementary function costs what its Taylor recurrence costs: a sum or a
product by a parameter ``k + 1`` nodes, a product of two series, ``sin``/``cos``, ``tanh``,
``exp``, a quotient ``O(k^2 / 2)``: the same rules heyoka applies in time (Jorba & Zou 2005,
*A software package for the numerical integration of ODEs by means of high-order Taylor
methods*, Exp. Math. 14; Griewank & Walther, *Evaluating derivatives*, ch. 13).

The right-hand side's expression graph is read from heyoka's own Taylor decomposition of the
plain system (``taylor_adaptive(...).decomposition``, built at ``opt_level=0``): a list of
elementary operations on earlier entries (``u_i``), parameters (``p_i``), time and constants,
printed with 17 significant digits (round-trip exact) and parsed here with :mod:`ast`, never
evaluated. An operation outside the supported set (below) raises :class:`Unsupported`, and the
caller falls back to ``var_ode_sys``: the formulation is a function of the structure alone.

Supported: ``+ - * /`` (and heyoka's ``sub``, ``div``), unary ``-``, powers with a constant
exponent (small positive integers as products, others by the power recurrence), ``sin``,
``cos`` (heyoka's ``combined_sin``/``combined_cos``), ``tanh``, ``exp``, ``log``, ``sigmoid``.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass

import numpy as np

__all__ = ["Unsupported", "taylor_jet_ode", "staged_jet_ode", "StagedJetOde", "choose_cut"]


class Unsupported(Exception):
    """The right-hand side uses an operation this formulation does not implement."""


def _sum(terms):
    import heyoka as hy

    terms = [t for t in terms if t is not None]
    if not terms:
        return None
    return terms[0] if len(terms) == 1 else hy.sum(terms)


class _Series:
    """A truncated power series in ``s``: ``c[j]`` heyoka expressions, None for an exact zero."""

    __slots__ = ("c",)

    def __init__(self, c):
        self.c = c

    @property
    def const(self) -> bool:
        return all(x is None for x in self.c[1:])


class _Lifter:
    def __init__(self, k: int):
        import heyoka as hy

        self.hy = hy
        self.k = k
        self._sincos: dict[int, tuple] = {}

    def const(self, e) -> _Series:
        return _Series([e] + [None] * self.k)

    def add(self, args, signs) -> _Series:
        out = []
        for j in range(self.k + 1):
            terms = []
            for a, sg in zip(args, signs):
                x = a.c[j]
                if x is not None:
                    terms.append(x if sg > 0 else -x)
            out.append(_sum(terms))
        if out[0] is None:
            out[0] = self.hy.expression(0.0)
        return _Series(out)

    def scale(self, a: _Series, e) -> _Series:
        return _Series([None if x is None else e * x for x in a.c])

    def mul(self, a: _Series, b: _Series) -> _Series:
        if a.const:
            return self.scale(b, a.c[0])
        if b.const:
            return self.scale(a, b.c[0])
        return _Series([_sum(a.c[i] * b.c[j - i] for i in range(j + 1)
                             if a.c[i] is not None and b.c[j - i] is not None) for j in range(self.k + 1)])

    def div(self, a: _Series, b: _Series) -> _Series:
        if b.const:
            return _Series([None if x is None else x / b.c[0] for x in a.c])
        q = [None] * (self.k + 1)
        for j in range(self.k + 1):
            conv = _sum(b.c[i] * q[j - i] for i in range(1, j + 1) if b.c[i] is not None and q[j - i] is not None)
            num = a.c[j] if conv is None else (conv * -1.0 if a.c[j] is None else a.c[j] - conv)
            q[j] = None if num is None else num / b.c[0]
        return _Series(q)

    def _weighted(self, a: _Series) -> list:
        """``i a_i`` (the series of ``s a'(s)``), shared by every recurrence on ``a``."""
        return [None] + [None if a.c[i] is None else float(i) * a.c[i] for i in range(1, self.k + 1)]

    def _recur(self, ia: list, d: list, j: int, sign: float = 1.0):
        """``(sign/j) sum_{i=1..j} i a_i d_{j-i}``: the coefficient ``j`` of ``y`` with ``y' = sign d a'``."""
        t = _sum(ia[i] * d[j - i] for i in range(1, j + 1) if ia[i] is not None and d[j - i] is not None)
        return None if t is None else (t if sign / j == 1.0 else t * (sign / j))

    def sincos(self, key: int, a: _Series) -> tuple:
        if key in self._sincos:
            return self._sincos[key]
        hy = self.hy
        s = [hy.sin(a.c[0])] + [None] * self.k
        c = [hy.cos(a.c[0])] + [None] * self.k
        if not a.const:
            ia = self._weighted(a)
            for j in range(1, self.k + 1):
                s[j] = self._recur(ia, c, j)
                c[j] = self._recur(ia, s, j, -1.0)  # cos' = -sin a'; the sign folded into 1/j
        self._sincos[key] = (_Series(s), _Series(c))
        return self._sincos[key]

    def tanh(self, a: _Series) -> _Series:
        t = [self.hy.tanh(a.c[0])] + [None] * self.k
        if a.const:
            return _Series(t)
        d = [1.0 - t[0] * t[0]] + [None] * self.k  # 1 - tanh^2
        ia = self._weighted(a)
        for j in range(1, self.k + 1):
            t[j] = self._recur(ia, d, j)
            sq = _sum(t[i] * t[j - i] for i in range(j + 1) if t[i] is not None and t[j - i] is not None)
            d[j] = None if sq is None else -sq
        return _Series(t)

    def sigmoid(self, a: _Series) -> _Series:
        g = [self.hy.sigmoid(a.c[0])] + [None] * self.k
        if a.const:
            return _Series(g)
        d = [g[0] * (1.0 - g[0])] + [None] * self.k  # sigma - sigma^2
        ia = self._weighted(a)
        for j in range(1, self.k + 1):
            g[j] = self._recur(ia, d, j)
            sq = _sum(g[i] * g[j - i] for i in range(j + 1) if g[i] is not None and g[j - i] is not None)
            d[j] = g[j] if sq is None else (sq * -1.0 if g[j] is None else g[j] - sq)
        return _Series(g)

    def exp(self, a: _Series) -> _Series:
        e = [self.hy.exp(a.c[0])] + [None] * self.k
        if not a.const:
            ia = self._weighted(a)
            for j in range(1, self.k + 1):
                e[j] = self._recur(ia, e, j)
        return _Series(e)

    def log(self, a: _Series) -> _Series:
        l = [self.hy.log(a.c[0])] + [None] * self.k  # noqa: E741
        if a.const:
            return _Series(l)
        for j in range(1, self.k + 1):
            conv = _sum(float(i) * l[i] * a.c[j - i] for i in range(1, j) if l[i] is not None and a.c[j - i] is not None)
            num = a.c[j] if conv is None else (conv * (-1.0 / j) if a.c[j] is None else a.c[j] - conv * (1.0 / j))
            l[j] = None if num is None else num / a.c[0]
        return _Series(l)

    def power(self, a: _Series, p: float) -> _Series:
        if a.const:
            return self.const(a.c[0] ** p)
        if p == 0.0:
            return self.const(self.hy.expression(1.0))
        if float(p).is_integer() and 1 <= p <= 4:  # products: no division by a_0 (x**2 at x = 0 is fine)
            r = a
            for _ in range(int(p) - 1):
                r = self.mul(r, a)
            return r
        if p == -1.0:
            return self.div(self.const(self.hy.expression(1.0)), a)
        out = [a.c[0] ** p] + [None] * self.k
        for j in range(1, self.k + 1):
            t = _sum((((p + 1.0) * i - j) / j) * a.c[i] * out[j - i] for i in range(1, j + 1)
                     if a.c[i] is not None and out[j - i] is not None)
            out[j] = None if t is None else t / a.c[0]
        return _Series(out)


def _number(node) -> float | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        v = _number(node.operand)
        return None if v is None else -v
    return None


def taylor_jet_ode(system, decomposition, order: int, par_series: dict[int, int]) -> list[tuple]:
    """The jets' ODE ``[(x_{i,j}, [f_i]_j)]`` ordered by order ``j``, then state ``i``.

    ``decomposition``: heyoka's Taylor decomposition of ``system.ode`` (``ta.decomposition``);
    ``par_series``: ``{parameter index: index of its direction component}`` for the expanded
    parameters (the dynamics see ``p + s w``). Order-0 variables are the system's own; order
    ``j >= 1`` of state ``i`` is a new variable. Raises :class:`Unsupported` for an operation
    outside the supported set.
    """
    return _lift(system, decomposition, order, par_series)[0]


@dataclass
class StagedJetOde:
    """The jets' right-hand side in two stages, cut at entry ``cut`` of the plain decomposition.

    ``first``: the interface, expressions of the jets' variables (the series coefficients of
    the decomposition's entries before the cut that entries after it use); ``second``: the
    right-hand sides (in :func:`taylor_jet_ode`'s order), expressions of the jets' variables
    and of ``interface`` (one variable per expression of ``first``). Substituting ``first`` for
    ``interface`` in ``second`` gives :func:`taylor_jet_ode`'s right-hand sides: the stages
    perform the same operations on the same operands, split in two.
    """

    variables: list
    first: list
    interface: list
    second: list
    cut: int


def staged_jet_ode(system, decomposition, order: int, par_series: dict[int, int],
                   cut: int | None = None) -> StagedJetOde | None:
    """:func:`taylor_jet_ode` in two stages (:class:`StagedJetOde`), cut where the plain
    decomposition is narrowest (:func:`choose_cut`) or at ``cut``; None where no cut is worth
    it (a small right-hand side, or none narrow enough)."""
    dec = [str(e) for e, _ in decomposition]
    if any(str(v).startswith("ett_stage_u") for v in system.state_vars):
        return None  # the interface's variable names are taken: one stage
    if cut is None:
        cut = choose_cut(dec, system.n_states)
        if cut is None:
            return None
    ode, first, interface = _lift(system, decomposition, order, par_series, cut=cut, dec=dec)
    if not interface:  # nothing before the cut that the rest needs: no first stage
        return None
    return StagedJetOde(variables=[x for x, _ in ode], first=first, interface=interface,
                        second=[f for _, f in ode], cut=cut)


#: A right-hand side is compiled in two stages (:func:`staged_jet_ode`) when its plain
#: decomposition has at least this many entries: below it the compilation is short and a second
#: compiled function costs more than it saves (siren_lander3d has 3,014 entries; the cases'
#: analytic dynamics a few dozen).
STAGE_MIN_ENTRIES = 400
#: The cut is sought where this fraction of the decomposition's used entries precede it, so
#: that each stage has a comparable share of the compilation.
STAGE_WINDOW = (0.35, 0.65)
#: The widest interface accepted, as a fraction of the used entries: each interface value is a
#: store and a load per evaluation, and a wide cut (in the middle of a layer's sums) makes the
#: second stage repeat what the first computed. On siren_lander3d the cut falls between two
#: hidden layers: 36 values of 2,900 (1.2%).
STAGE_MAX_WIDTH = 0.05


def _refs(dec: list[str], n: int) -> tuple[list[set], list[bool]]:
    """Each entry's references (``u_i``) and whether the outputs (the last ``n``) need it."""
    refs: list[set] = [set() for _ in dec]
    for idx in range(n, len(dec)):
        refs[idx] = {int(m) for m in _U.findall(dec[idx])}
    need = [False] * len(dec)
    for idx in range(len(dec) - n, len(dec)):
        need[idx] = True
    for idx in range(len(dec) - 1, n - 1, -1):
        if need[idx]:
            for r in refs[idx]:
                if r >= idx:
                    raise Unsupported("decomposition not in topological order")
                need[r] = True
    return refs, need


def _live(refs: list[set], need: list[bool], n: int, cut: int) -> list[int]:
    """The entries in ``[n, cut)`` that a needed entry at or after ``cut`` references."""
    used = set()
    for idx in range(cut, len(refs)):
        if need[idx]:
            used.update(r for r in refs[idx] if n <= r < cut)
    return sorted(used)


def choose_cut(dec: list[str], n: int) -> int | None:
    """The entry of the plain decomposition ``dec`` (``n`` states) before which the jets'
    right-hand side is cut in two (:func:`staged_jet_ode`): within :data:`STAGE_WINDOW` of the
    used entries, where the fewest earlier entries are still needed after it; None below
    :data:`STAGE_MIN_ENTRIES` entries or above :data:`STAGE_MAX_WIDTH`."""
    N = len(dec)
    if N < max(STAGE_MIN_ENTRIES, 2 * n + 2):
        return None
    refs, need = _refs(dec, n)
    order = [i for i in range(n, N - n) if need[i]]
    if len(order) < STAGE_MIN_ENTRIES:
        return None
    # the live count at every cut, by a sweep: entry a is live on (a, last use of a]
    last = {}
    for idx in range(n, N):
        if need[idx]:
            for r in refs[idx]:
                if r >= n:
                    last[r] = max(last.get(r, -1), idx)
    delta = np.zeros(N + 1, dtype=np.int64)
    for a, b in last.items():
        delta[a + 1] += 1
        delta[b + 1] -= 1
    live = np.cumsum(delta)  # live[c]: entries a < c with a use at or after c
    lo, hi = (order[int(f * (len(order) - 1))] for f in STAGE_WINDOW)
    cands = [c for c in order if lo <= c <= hi]
    mid = order[len(order) // 2]
    best = min(cands, key=lambda c: (int(live[c]), abs(c - mid)))
    if live[best] > STAGE_MAX_WIDTH * len(order):
        return None
    return best


_U = re.compile(r"\bu_(\d+)\b")


def _lift(system, decomposition, order: int, par_series: dict[int, int], cut: int | None = None,
          dec: list[str] | None = None) -> tuple[list[tuple], list, list]:
    """The lifting of the plain decomposition to truncated series: ``(ode, first, interface)``;
    with ``cut``, the entries live across it become the interface (:class:`StagedJetOde`)."""
    import heyoka as hy

    n, k = system.n_states, order
    dec = [str(e) for e, _ in decomposition] if dec is None else dec
    names = [str(v) for v in system.state_vars]
    if len(dec) < 2 * n or dec[:n] != names:
        raise Unsupported("unexpected decomposition layout")
    jet_names = [f"ett_jet{j}_{i}" for j in range(1, k + 1) for i in range(n)]
    if set(jet_names) & set(names):
        raise Unsupported("state names collide with the jet variables")
    jet_vars = hy.make_vars(*jet_names) if jet_names else []
    if not isinstance(jet_vars, list):
        jet_vars = [jet_vars]
    L = _Lifter(k)
    trees = [None] * n + [ast.parse(s, mode="eval").body for s in dec[n:]]
    # entries reachable from the outputs (the last n): heyoka's hidden dependencies are not
    refs, need = _refs(dec, n)
    values: list = [None] * len(dec)
    for i in range(n):
        values[i] = _Series([system.state_vars[i]] + [jet_vars[(j - 1) * n + i] for j in range(1, k + 1)])
    pars: dict[int, _Series] = {}

    def par(i: int) -> _Series:
        if i not in pars:
            pars[i] = _Series([hy.par[i], hy.par[par_series[i]]] + [None] * (k - 1)) if i in par_series and k >= 1 \
                else L.const(hy.par[i])
        return pars[i]

    def go(node, idx: int) -> _Series:
        v = _number(node)
        if v is not None:
            return L.const(hy.expression(v))
        if isinstance(node, ast.Name):
            nm = node.id
            if nm.startswith("u_") and nm[2:].isdigit():
                return values[int(nm[2:])]
            if nm.startswith("p") and nm[1:].isdigit():
                return par(int(nm[1:]))
            if nm == "t":
                return L.const(hy.time)
            raise Unsupported(f"name {nm!r}")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            a = go(node.operand, idx)
            return _Series([None if x is None else -x for x in a.c])
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, (ast.Add, ast.Sub)):
                terms, signs = [], []

                def flat(nd, sg):
                    if isinstance(nd, ast.BinOp) and isinstance(nd.op, (ast.Add, ast.Sub)):
                        flat(nd.left, sg)
                        flat(nd.right, sg if isinstance(nd.op, ast.Add) else -sg)
                    else:
                        terms.append(go(nd, idx))
                        signs.append(sg)

                flat(node, 1)
                return L.add(terms, signs)
            if isinstance(node.op, ast.Mult):
                return L.mul(go(node.left, idx), go(node.right, idx))
            if isinstance(node.op, ast.Div):
                return L.div(go(node.left, idx), go(node.right, idx))
            if isinstance(node.op, ast.Pow):
                p = _number(node.right)
                if p is None:
                    raise Unsupported("a power with a non-constant exponent")
                return L.power(go(node.left, idx), p)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords:
            f, args = node.func.id, node.args
            if f == "sub" and len(args) == 2:
                return L.add([go(args[0], idx), go(args[1], idx)], [1, -1])
            if f == "div" and len(args) == 2:
                return L.div(go(args[0], idx), go(args[1], idx))
            if len(args) == 1:
                a = go(args[0], idx)
                if f in ("combined_sin", "sin", "combined_cos", "cos"):
                    arg = args[0]
                    key = int(arg.id[2:]) if isinstance(arg, ast.Name) and arg.id.startswith("u_") else -1 - idx
                    sc = L.sincos(key, a)
                    return sc[0] if f.endswith("sin") else sc[1]
                if f == "tanh":
                    return L.tanh(a)
                if f == "exp":
                    return L.exp(a)
                if f == "log":
                    return L.log(a)
                if f == "sigmoid":
                    return L.sigmoid(a)
            raise Unsupported(f"function {f!r}")
        raise Unsupported(f"operation {ast.dump(node)[:60]}")

    first, interface = [], []
    for idx in range(n, len(dec)):
        if idx == cut:
            # the second stage starts here: each live series coefficient becomes a variable
            for i in _live(refs, need, n, cut):
                c = list(values[i].c)
                for j, e in enumerate(c):
                    if e is not None:
                        v = hy.expression(f"ett_stage_u{i}_{j}")
                        first.append(e)
                        interface.append(v)
                        c[j] = v
                values[i] = _Series(c)
            L._sincos.clear()  # a sine or cosine after the cut is of the interface's series
        if need[idx]:
            values[idx] = go(trees[idx], idx)
    outs = values[len(dec) - n:]
    zero = hy.expression(0.0)
    ode = []
    for j in range(k + 1):
        for i in range(n):
            var = system.state_vars[i] if j == 0 else jet_vars[(j - 1) * n + i]
            rhs = outs[i].c[j]
            ode.append((var, zero if rhs is None else rhs))
    return ode, first, interface


def decomposition(system, kwargs: dict, ode: list | None = None):
    """heyoka's Taylor decomposition of the plain system, or of ``ode`` (``[(variable, rhs)]``)
    under the system's options (built at ``opt_level=0``: only the decomposition is used, so the
    JIT need not optimise)."""
    import heyoka as hy

    ode = system.ode if ode is None else ode
    kw = {key: v for key, v in kwargs.items() if key in ("compact_mode", "tol")}
    ta = hy.taylor_adaptive(ode, np.zeros(len(ode)), opt_level=0, **kw)
    return ta.decomposition
