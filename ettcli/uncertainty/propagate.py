"""``ett propagate``: exact moments, sampled probabilities and quantiles, and the trust report.

Expressions of the outputs (of probabilities and quantiles) name outputs directly (``x``,
``t``) and their nominal values as ``nominal.<output>`` (``nominal.x``); a probability takes a
comparison (``sqrt(vx**2 + vy**2) < 0.23``, chained as in ``0 < t < 5``, combined with
``and``/``or``/``not`` or ``&``/``|``).
"""

from __future__ import annotations

import logging

import numpy as np

from ..engine.ettmap import EttMap
from ..errors import InputError, NonFiniteValues, NumericalError
from ..model.expressions import parse
from .distributions import InputModel, input_model
from .moments import moments
from .statistics import binomial_interval, check_sample_memory, quantiles_with_ci, samples_to_bound
from .trust import trust_estimate

__all__ = ["propagate", "OutputExpressions", "sample_outputs", "summarize_samples", "point_results"]

log = logging.getLogger("ett")


class OutputExpressions:
    """Resolve output names and ``nominal.<output>`` for expressions evaluated on samples."""

    def __init__(self, ett: EttMap, values: np.ndarray):
        self.table = {o: values[:, i] for i, o in enumerate(ett.outputs)}
        self.table.update({f"nominal.{o}": float(v) for o, v in zip(ett.outputs, ett.nominal_outputs)})
        self.known = list(ett.outputs) + [f"nominal.{o}" for o in ett.outputs]

    def __call__(self, name):
        return self.table[name]

    def evaluate(self, text: str, where: str, boolean: bool) -> np.ndarray:
        expr = parse(text, where, logic=boolean, dotted=True)  # without logic, it refuses conditions
        if boolean and not expr.is_condition:
            raise InputError(where, f"{text!r} is not a condition; write a comparison such as 'x < 0.2'")
        val = np.asarray(expr.evaluate(self, backend="numpy"))
        n = len(next(iter(self.table.values())))
        return np.broadcast_to(np.asarray(val, dtype=bool) if boolean else val, (n,))


def _expression_at(where: tuple[str, str], k: int, i: int, indexed: bool) -> str:
    """Where item ``i`` of the conditions (``k = 0``) or quantile expressions (``k = 1``) is named in
    errors: ``conditions[1]`` for the Python API (``indexed``), the CLI's neutral flag name alone."""
    return f"{where[k]}[{i}]" if indexed else where[k]


def check_expressions(ett: EttMap, probs, quants, where: tuple[str, str] = ("prob", "quantiles"),
                      indexed: bool = False) -> None:
    """Parse and resolve every expression on a dummy sample before any expensive work. Errors
    name ``where`` (the conditions', the quantile expressions'), with the item's index if
    ``indexed`` (the Python API's ``conditions[1]``; the CLI's flags are named alone)."""
    resolver = OutputExpressions(ett, np.zeros((1, len(ett.outputs))))

    def at(k, i):
        return _expression_at(where, k, i, indexed)

    with np.errstate(all="ignore"):
        for i, p in enumerate(probs):
            if not str(p).strip():  # the parser's own hint is an expression, not a condition
                raise InputError(at(0, i), "empty condition; write one, e.g. 'sqrt(x**2 + y**2) < 0.1'")
            resolver.evaluate(p, at(0, i), True)
        for i, q in enumerate(quants):
            resolver.evaluate(q, at(1, i), False)


def point_results(ett: EttMap, points: list[np.ndarray]) -> list[dict]:
    res = []
    for d in points:
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused just below
            v = ett.evaluate(d[None])[0]
        if not np.all(np.isfinite(v)):
            raise NonFiniteValues(f"`at` {','.join(f'{k}={x:g}' for k, x in zip(ett.variables, d))}: the map is not "
                                  "finite there (overflow far from the nominal point); give a smaller deviation")
        res.append({"deviation": dict(zip(ett.variables, d.tolist())), "outputs": v.tolist(),
                    "change": (v - ett.nominal_outputs).tolist()})
    return res


def sample_outputs(ett: EttMap, model: InputModel, n: int, seed: int, where: str = "samples"):
    """Draw ``n`` inputs (seeded) and evaluate the map: ``(z, d, outputs)``."""
    model.require_sampling("`prob`/`quantiles` (exact moments need no samples: drop them)")
    # z, d, the outputs, and the expressions' values and sorts over them (about twice the outputs)
    check_sample_memory(n, len(model.latents) + len(ett.variables) + 3 * len(ett.outputs) + 2, where)
    rng = np.random.default_rng(seed)
    z, d = model.sample(rng, n)
    return z, d, ett.evaluate(d)


def _numeric_parts(node) -> list:
    """The numeric operands of a condition's AST (what its comparisons compare), or the node itself."""
    import ast

    if isinstance(node, ast.Compare):
        return [node.left, *node.comparators]
    if isinstance(node, ast.BoolOp):
        return [p for v in node.values for p in _numeric_parts(v)]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        return _numeric_parts(node.operand)
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.BitAnd, ast.BitOr, ast.BitXor)):
        return _numeric_parts(node.left) + _numeric_parts(node.right)
    return [node]


def invalid_samples(res: "OutputExpressions", text: str, where: str, boolean: bool) -> np.ndarray:
    """Mask of the samples where ``text`` (or, for a condition, any quantity it compares) is NaN or inf.

    A comparison with NaN is False, so without this a sqrt of a negative would count silently
    as "condition not met"; a NaN would also poison a quantile.
    """
    import ast

    from ..model.expressions import Expression

    expr = parse(text, where, logic=boolean, dotted=True)
    n = len(next(iter(res.table.values())))

    def value(node) -> np.ndarray:
        sub = Expression(ast.unparse(node), ast.Expression(body=node), where, False, True)
        return np.broadcast_to(np.asarray(sub.evaluate(res, backend="numpy")), (n,))

    def undefined(node) -> np.ndarray:
        # a conjunction (and, &) is defined where an operand is defined and False, whatever the
        # others (a disjunction: defined and True): 'y > 0 and sqrt(y) < 0.2' is defined everywhere
        conj = isinstance(node, ast.BoolOp) and isinstance(node.op, ast.And) or (
            isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitAnd))
        disj = isinstance(node, ast.BoolOp) and isinstance(node.op, ast.Or) or (
            isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr))
        if conj or disj:
            parts = node.values if isinstance(node, ast.BoolOp) else [node.left, node.right]
            bad, decided = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
            for part in parts:
                b = undefined(part)
                v = value(part).astype(bool)
                bad |= b
                decided |= ~b & (~v if conj else v)
            return bad & ~decided
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return undefined(node.operand)
        bad = np.zeros(n, dtype=bool)
        for part in _numeric_parts(node):
            val = value(part)
            if val.dtype != bool:
                bad |= ~np.isfinite(val)
        return bad

    return undefined(expr.tree.body)


def _refuse_invalid(bad: np.ndarray, text: str, flag: str, what: str) -> None:
    k = int(np.count_nonzero(bad))
    if k:
        raise NonFiniteValues(f"{flag} {text!r}: the expression is NaN or inf at {k} of {len(bad)} samples "
                              f"({_share(k, len(bad))}; e.g. sqrt or log of a negative, a division by zero), "
                              f"so {what} over the samples would be wrong; restrict it to where it is defined "
                              "(e.g. 'y > 0 and sqrt(y) < 0.2', or sqrt(x**2) for |x|) or shrink the uncertainty")


def summarize_samples(ett: EttMap, values: np.ndarray, probs, quants, levels,
                      warn_unbounded: bool = True, where: tuple[str, str] = ("prob", "quantiles"),
                      indexed: bool = False) -> tuple[list, list]:
    """Probabilities (Clopper-Pearson 95% intervals) and quantiles (exact order-statistic 95% intervals) of
    the expressions over the sampled outputs ``values``; a quantile interval that the sample cannot
    bound on one side (an extreme level, too few samples) is warned about unless ``warn_unbounded``
    is false.

    An expression that is NaN or inf at any sample is an error (:class:`NonFiniteValues`,
    exit 3) naming the count: no number is reported from samples where it is undefined.
    ``where`` and ``indexed`` name the expressions in errors as in :func:`check_expressions`.
    """
    def at(k, i):
        return _expression_at(where, k, i, indexed)

    def label(k, i):
        return at(k, i) if indexed else f"`{where[k]}`"

    res = OutputExpressions(ett, values)
    n = len(values)
    out_p, out_q = [], []
    with np.errstate(all="ignore"):
        for i, text in enumerate(probs):
            mask = res.evaluate(text, at(0, i), True)
            _refuse_invalid(invalid_samples(res, text, at(0, i), True), text, label(0, i), "a probability")
            k = int(np.count_nonzero(mask))
            out_p.append({"expr": text, "p": k / n, "ci95": list(binomial_interval(k, n)), "samples": n})
        for i, text in enumerate(quants):
            vals = res.evaluate(text, at(1, i), False)
            _refuse_invalid(~np.isfinite(vals), text, label(1, i), "a quantile")
            qs, cis = quantiles_with_ci(vals, levels)
            for lev, ci in zip(levels, cis):
                if warn_unbounded and not all(np.isfinite(ci)):
                    lo, hi = not np.isfinite(ci[0]), not np.isfinite(ci[1])
                    log.warning("quantile %s of %s: %d samples cannot bound its 95%% interval on the %s (reported "
                                "as %s); at least %d samples can (`samples`)", lev, text, n,
                                "lower and upper sides" if lo and hi else "lower side" if lo else "upper side",
                                "[-inf, inf]" if lo and hi else "-inf" if lo else "inf", samples_to_bound(lev))
            out_q.append({"expr": text, "levels": list(levels), "values": qs, "ci95": cis, "samples": n})
    return out_p, out_q


def check_moments(ett: EttMap, mom: dict) -> None:
    """Every computed moment must be finite (:class:`NonFiniteValues`, exit 3, naming the output).

    Skewness and kurtosis are undefined (reported as null / '-') where the std is 0: a
    constant output; that is not an error.
    """
    std = np.asarray(mom["std"])
    checks = [("mean", mom["mean"]), ("std", std), ("covariance", np.diagonal(mom["covariance"])),
              ("covariance", np.max(np.abs(mom["covariance"]), axis=1))]
    checks += [(f"central moment {r}", mom["central"][:, r]) for r in range(mom["central"].shape[1])]
    checks += [(f"raw moment {r}", mom["raw"][:, r]) for r in range(mom["raw"].shape[1])]
    # skewness needs moments up to 3, kurtosis up to 4 (else they are not computed: NaN)
    checks += [(k, np.where(std > 0, mom[k], 0.0)) for k, r in (("skewness", 3), ("kurtosis", 4))
               if mom["central"].shape[1] > r]
    coeffs = getattr(ett, "coefficients", None)
    if coeffs is not None and not np.all(np.isfinite(coeffs)):  # an in-memory map (files are checked on reading)
        o = ett.outputs[int(np.flatnonzero(~np.isfinite(coeffs).all(axis=1))[0])]
        raise NonFiniteValues(f"output {o}: the map's coefficients are not all finite; no moment is computed from "
                              "NaN or inf: expand the map again")
    for what, vals in checks:
        bad = np.flatnonzero(~np.isfinite(np.asarray(vals, dtype=np.float64)))
        if bad.size:
            o = ett.outputs[int(bad[0])]
            raise NonFiniteValues(f"output {o}: the {what} of the map came out {float(np.asarray(vals)[bad[0]])!r} "
                                  "(overflow: coefficients or uncertainty too large for double precision); "
                                  "shrink the uncertainty or lower `max_moment`")
    # no distribution has a kurtosis below 1 + skewness^2: such figures are rounding, not moments
    # (uncentred inputs far from zero gave kurtosis -1416 before the latents were centred)
    if mom["central"].shape[1] > 4:
        sk, ku = np.asarray(mom["skewness"]), np.asarray(mom["kurtosis"])
        off = np.flatnonzero((std > 0) & (ku < (1.0 + sk**2) * (1.0 - 1e-6)))
        if off.size:
            i = int(off[0])
            raise NumericalError(f"output {ett.outputs[i]}: kurtosis {ku[i]:.6g} with skewness {sk[i]:.6g} is below "
                                 "1 + skewness^2, which no distribution has: the moments lost their precision in "
                                 "rounding; lower `max_moment` or give the uncertainty about a nearer centre")


def propagate(ett: EttMap, uncertainty: dict, where: str, *, max_moment: int = 4, probs=(), quants=(),
              levels=(0.1, 0.5, 0.9), samples: int = 1_000_000, seed: int = 0, trust_warn: float = 1e-2,
              progress=None, at=(), samples_where: str = "samples") -> dict:
    """Everything ``ett propagate`` reports, as a JSON-able dict, for a single map (a piecewise
    map: :func:`ettcli.splitting.split.propagate_piecewise`, which builds on this module).
    ``samples_where`` names where ``samples`` came from, for errors (a flag or a setting)."""
    import contextlib

    model = input_model(uncertainty, list(ett.variables), where)
    check_expressions(ett, probs, quants)
    stage = progress.stage if progress is not None else (lambda text: contextlib.nullcontext())
    import dataclasses

    pinned = ett.pinned
    coeffs = ett.with_pinned_exact()  # a pinned output is a constant: value, 0 variance, exactly
    if pinned:
        ett = dataclasses.replace(ett, coefficients=coeffs)
    with stage("exact moments"), np.errstate(over="ignore", invalid="ignore"):  # overflow: check_moments
        mom = moments(coeffs, ett.basis, model, max_moment=max_moment)
        check_moments(ett, mom)
        trust = trust_estimate(coeffs, ett.basis, model, mom["std"])
    if ett.order < 2 and len(pinned) < len(ett.outputs):
        log.warning("the map is of order %d: the trust estimate compares the sizes of its orders and needs order "
                    ">= 2, so there is none (its column shows '-'); validate with 'ett validate' or expand to a "
                    "higher order (docs/trust.md)", ett.order)
    for o, rel, conv in zip(ett.outputs, trust["relative_to_std"], trust["converging"]):
        if o in pinned:
            continue
        if conv is False:
            log.warning("output %s: the map's orders do not decrease over this uncertainty (rate >= 1): the "
                        "truncated map is not trustworthy here; shrink the uncertainty or raise the order (docs/trust.md)", o)
        elif rel is not None and np.isfinite(rel) and rel > trust_warn:
            log.warning("output %s: estimated truncation error is %.2g of its std (above %.2g); validate with "
                        "'ett validate' or raise the order (docs/trust.md)", o, rel, trust_warn)
    result = {
        "kind": ett.kind,
        "order": ett.order,
        "case_name": ett.attrs.get("case_name", ""),
        "variables": list(ett.variables),
        "outputs": list(ett.outputs),
        "uncertainty": {k: v.model_dump(exclude_none=True) for k, v in uncertainty.items()},
        "nominal": ett.nominal_outputs.tolist(),
        "pinned": dict(pinned),
        "mean": mom["mean"].tolist(),
        "std": mom["std"].tolist(),
        "covariance": mom["covariance"].tolist(),
        "skewness": mom["skewness"].tolist(),
        "kurtosis": mom["kurtosis"].tolist(),
        "central_moments": {str(r): mom["central"][:, r].tolist() for r in range(2, max_moment + 1)},
        "raw_moments": {str(r): mom["raw"][:, r].tolist() for r in range(1, max_moment + 1)},
        "trust": trust,
        "probabilities": [],
        "quantiles": [],
        "at": point_results(ett, list(at)),
    }
    if probs or quants:
        with stage(f"sampling the map ({samples} samples)"):
            _, _, values = sample_outputs(ett, model, samples, seed, samples_where)
            result["probabilities"], result["quantiles"] = summarize_samples(ett, values, probs, quants, levels)
        result["samples"] = samples
        result["seed"] = seed
    return result


def _share(k: int, n: int) -> str:
    """``k`` of ``n`` as a percentage that says 100% (or 0%) only when it is: 99.9913%."""
    pct = 100.0 * k / n
    text = f"{pct:.3g}%"
    if (text == "100%" and k < n) or (text == "0%" and k > 0):
        text = f"{pct:.6g}%"
    return text

