"""``ett propagate``: exact moments, sampled probabilities and quantiles, and the trust report.

Expressions of the outputs (``--prob``, ``--quantiles``) name outputs directly (``x``,
``t``) and their nominal values as ``nominal.<output>`` (``nominal.x``); ``--prob`` takes a
comparison (``sqrt(vx**2 + vy**2) < 0.23``, combined with ``and``/``or``/``not``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import yaml

from ._config import validate_uncertainty
from ._distributions import InputModel, input_model
from ._errors import InputError
from ._ettmap import EttMap
from ._expr import parse
from ._moments import moments
from ._statistics import quantiles_with_ci, wilson_interval
from ._trust import trust_estimate

__all__ = ["load_uncertainty", "propagate", "OutputExpressions", "sample_outputs"]

log = logging.getLogger("ett")


def load_uncertainty(ett: EttMap, path: str | None) -> tuple[dict, str]:
    """The uncertainty to use: ``path`` (a YAML mapping) or the file's ``/uncertainty``."""
    if path is not None:
        p = Path(path)
        where = f"--uncertainty {p}:"
        try:
            data = yaml.safe_load(p.read_text())
        except FileNotFoundError:
            raise InputError("--uncertainty", f"file {str(p)!r} not found") from None
        except (IsADirectoryError, UnicodeDecodeError, PermissionError) as exc:
            raise InputError("--uncertainty", f"{str(p)!r} cannot be read as a YAML text file ({type(exc).__name__}); "
                                              "give a YAML file mapping variables to distributions") from None
        except yaml.YAMLError as exc:
            raise InputError(where.rstrip(":"), f"not valid YAML ({getattr(exc, 'problem', exc)}); fix the syntax") from None
        unc = validate_uncertainty(data, where)
        return unc, where
    if not ett.uncertainty:
        raise InputError("--uncertainty", "the ETT file carries no uncertainty (its case has no 'uncertainty:'); "
                                          "pass --uncertainty U.yaml, e.g. '{x: {distribution: normal, std: 0.01}}'")
    return ett.uncertainty, "/uncertainty"


class OutputExpressions:
    """Resolve output names and ``nominal.<output>`` for expressions evaluated on samples."""

    def __init__(self, ett: EttMap, values: np.ndarray):
        self.table = {o: values[:, i] for i, o in enumerate(ett.outputs)}
        self.table.update({f"nominal.{o}": float(v) for o, v in zip(ett.outputs, ett.nominal_outputs)})
        self.known = list(ett.outputs) + [f"nominal.{o}" for o in ett.outputs]

    def __call__(self, name):
        return self.table[name]

    def evaluate(self, text: str, where: str, boolean: bool) -> np.ndarray:
        expr = parse(text, where, logic=boolean, dotted=True)
        val = np.asarray(expr.evaluate(self, backend="numpy"))
        n = len(next(iter(self.table.values())))
        if boolean and val.dtype != bool:
            raise InputError(where, f"{text!r} is not a condition; write a comparison such as 'x < 0.2'")
        if not boolean and val.dtype == bool:
            raise InputError(where, f"{text!r} is a condition; --quantiles takes a numeric expression")
        return np.broadcast_to(val, (n,))


def check_expressions(ett: EttMap, probs, quants) -> None:
    """Parse and resolve every expression on a dummy sample before any expensive work."""
    resolver = OutputExpressions(ett, np.zeros((1, len(ett.outputs))))
    with np.errstate(all="ignore"):
        for p in probs:
            resolver.evaluate(p, "--prob", True)
        for q in quants:
            resolver.evaluate(q, "--quantiles", False)


def parse_at(items, variables: list[str]) -> list[np.ndarray]:
    """``--at "x=0.05,y=0.08"`` items -> deviation vectors (unnamed variables stay at 0)."""
    out = []
    for item in items or []:
        d = np.zeros(len(variables))
        for part in item.split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise InputError("--at", f"got {item!r}; write NAME=DEVIATION pairs, e.g. --at x=0.05,y=0.08")
            name, val = (p.strip() for p in part.split("=", 1))
            if name not in variables:
                raise InputError("--at", f"{name!r} is not a variable of the map ({', '.join(variables)})")
            try:
                d[variables.index(name)] = float(val)
            except ValueError:
                raise InputError("--at", f"{name}={val!r}: not a number") from None
        out.append(d)
    return out


def point_results(ett: EttMap, points: list[np.ndarray]) -> list[dict]:
    res = []
    for d in points:
        v = ett.evaluate(d[None])[0]
        res.append({"deviation": dict(zip(ett.variables, d.tolist())), "outputs": v.tolist(),
                    "change": (v - ett.nominal_outputs).tolist()})
    return res


def parse_levels(text: str | None) -> list[float]:
    if text is None:
        return [0.1, 0.5, 0.9]
    try:
        levels = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError("--levels", f"got {text!r}; give comma-separated probabilities, e.g. 0.1,0.75,0.9") from None
    if not levels or any(not 0.0 < q < 1.0 for q in levels):
        raise InputError("--levels", f"got {text!r}; every level must lie strictly between 0 and 1")
    return levels


def sample_outputs(ett: EttMap, model: InputModel, n: int, seed: int, where: str = "--samples"):
    """Draw ``n`` inputs (seeded) and evaluate the map: ``(z, d, outputs)``."""
    model.require_sampling("--prob/--quantiles (exact moments need no samples: drop them)")
    rng = np.random.default_rng(seed)
    z, d = model.sample(rng, n)
    return z, d, ett.evaluate(d)


def summarize_samples(ett: EttMap, values: np.ndarray, probs, quants, levels) -> tuple[list, list]:
    res = OutputExpressions(ett, values)
    n = len(values)
    out_p, out_q = [], []
    with np.errstate(all="ignore"):
        for text in probs:
            mask = res.evaluate(text, "--prob", True)
            k = int(np.count_nonzero(mask))
            out_p.append({"expr": text, "p": k / n, "ci95": list(wilson_interval(k, n)), "samples": n})
        for text in quants:
            vals = res.evaluate(text, "--quantiles", False)
            qs, cis = quantiles_with_ci(vals, levels)
            out_q.append({"expr": text, "levels": list(levels), "values": qs, "ci95": cis, "samples": n})
    return out_p, out_q


def propagate(ett: EttMap, uncertainty: dict, where: str, *, max_moment: int = 4, probs=(), quants=(),
              levels=(0.1, 0.5, 0.9), samples: int = 1_000_000, seed: int = 0, trust_warn: float = 1e-2,
              progress=None, at=()) -> dict:
    """Everything ``ett propagate`` reports, as a JSON-able dict."""
    import contextlib

    model = input_model(uncertainty, list(ett.variables), where)
    check_expressions(ett, probs, quants)
    stage = progress.stage if progress is not None else (lambda text: contextlib.nullcontext())
    with stage("exact moments"):
        mom = moments(ett.coefficients, ett.basis, model, max_moment=max_moment)
        trust = trust_estimate(ett.coefficients, ett.basis, model, mom["std"])
    for o, rel, conv in zip(ett.outputs, trust["relative_to_std"], trust["converging"]):
        if conv is False:
            log.warning("output %s: the map's orders do not decrease over this uncertainty (rate >= 1): the "
                        "truncated map is not trustworthy here; shrink the uncertainty or raise the order", o)
        elif rel is not None and np.isfinite(rel) and rel > trust_warn:
            log.warning("output %s: estimated truncation error is %.2g of its std (above %.2g); validate with "
                        "'ett validate' or raise the order", o, rel, trust_warn)
    result = {
        "kind": ett.kind,
        "order": ett.order,
        "case_name": ett.attrs.get("case_name", ""),
        "variables": list(ett.variables),
        "outputs": list(ett.outputs),
        "uncertainty": {k: v.model_dump(exclude_none=True) for k, v in uncertainty.items()},
        "nominal": ett.nominal_outputs.tolist(),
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
            _, _, values = sample_outputs(ett, model, samples, seed)
            result["probabilities"], result["quantiles"] = summarize_samples(ett, values, probs, quants, levels)
        result["samples"] = samples
        result["seed"] = seed
    return result
