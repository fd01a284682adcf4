"""``ett validate``: the ETT polynomial against Monte Carlo runs of the full nonlinear system."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from ..engine.cache import IntegratorCache
from ..engine.ettmap import EttMap
from ..errors import InputError, NonFiniteValues, NumericalError
from ..io.case import LoadedCase
from ..io.config import FixedTimeSpec
from ..model.problem import problem_from_case
from ..model.system import System
from ..progress import bar
from ..uncertainty.distributions import input_model
from ..uncertainty.moments import moments
from ..uncertainty.propagate import check_expressions, check_moments, summarize_samples
from ..uncertainty.statistics import check_sample_memory, mean_std_se
from ..uncertainty.trust import trust_estimate
from .executor import LocalExecutor, chunk_bounds, chunk_seed
from .simulate import simulate

__all__ = ["check_compatible", "check_misses", "check_same_system", "compare_samples", "disagreements",
           "independent_draw", "map_on_independent_draw", "moment_figures", "provenance", "report_disagreements",
           "standard_errors", "validate", "z_scores"]

log = logging.getLogger("ett")

#: The map's sampled figures (probabilities, quantiles, sampled moments, histograms) come from
#: its own draw of at least this many samples, independent of the Monte Carlo's: a comparison
#: on the Monte Carlo's own draws shares their sampling error (common random numbers), so two
#: figures agree far more closely than the Monte Carlo's interval says they can be known. The
#: map is cheap to evaluate, so its draw is large and its figures nearly exact next to the
#: Monte Carlo's interval. Pointwise errors (max / rms error, the error plot) stay paired.
ETT_SAMPLES = 200_000

#: The spawn key of that draw: ``SeedSequence(seed, spawn_key=(ETT_STREAM,))``, a stream the
#: Monte Carlo's chunks (keys ``(k,)`` for chunk ``k``) never reach.
ETT_STREAM = 2**63 - 1


def independent_draw(model, seed: int, n: int):
    """``(z, d)``: ``n`` samples of ``model`` independent of the Monte Carlo's draws of ``seed``."""
    return model.sample(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(ETT_STREAM,))), n)


def map_on_independent_draw(evaluate, model, seed: int, samples: int, what: str) -> np.ndarray:
    """The map's outputs ``evaluate(z, d)`` on its own draw of ``max(samples, ETT_SAMPLES)``
    (:func:`independent_draw`), which must be finite (:class:`NonFiniteValues` naming ``what``)."""
    z, d = independent_draw(model, seed, max(samples, ETT_SAMPLES))
    vals = evaluate(z, d)
    bad = int(np.count_nonzero(~np.isfinite(vals).all(axis=1)))
    if bad:
        raise NonFiniteValues(f"{what} outputs are NaN or inf at {bad} of its {len(vals)} independent samples "
                              "(overflow far from the nominal point); shrink the uncertainty")
    return vals


def check_compatible(case: LoadedCase, ett: EttMap, file_label: str) -> None:
    """The ETT file must describe this case's system; a changed case file is only a warning."""
    c = case.model
    axes = case.settings.validate_.plot_axes
    if axes is not None:
        for i, a in enumerate(axes):
            if a not in ett.outputs:
                raise InputError(case.at(f"settings.validate.plot_axes[{i}]"),
                                 f"{a!r} is not an output of {file_label} ({', '.join(ett.outputs)})")
    kind = "event" if c.is_event else "time"
    if ett.kind != kind:
        raise InputError(file_label, f"is a {ett.kind} map but the case {case.path} defines a {kind} map; give the "
                                     "ETT file expanded from this case")
    expandable = list(c.state) + list(c.parameters)
    for v in ett.variables:
        if v not in expandable:
            raise InputError(file_label, f"expansion variable {v!r} is not a state or parameter of case {case.path}")
    for o in ett.outputs:
        if o != "t" and o not in c.state:
            raise InputError(file_label, f"output {o!r} is not a state of case {case.path}")
    sha = ett.attrs.get("case_sha256")
    if sha and sha != case.sha256:
        log.warning("%s was expanded from a different version of %s (case_sha256 differs); comparing anyway",
                    file_label, case.path)


def _recorded(ett, key: str) -> dict | None:
    """A ``{name: sha256}`` attribute of the map (a JSON string in files, a dict in memory), or
    None when the file predates it or it is malformed."""
    import json

    v = ett.attrs.get(key)
    if isinstance(v, str):
        try:
            v = json.loads(v)
        except json.JSONDecodeError:
            return None
    return v if isinstance(v, dict) and all(isinstance(x, str) for x in v.values()) else None


def check_same_system(system: System, ett: EttMap, file_label: str, case: LoadedCase) -> None:
    """The map must have been expanded with the networks' weights and the data files that this
    case (with its weights overrides) builds: against another network the Monte Carlo compares two
    different systems, and the z-scores only measure how different (a review: a map of weights
    x 1.01 'validated' with z = -16 and exit 0). Files that predate the record are not checked."""
    for key, what, fix in (("weights_sha256", "weights of network", "pass `weights` {name}=FILE as for 'ett expand', "
                                                                    "or re-expand the case"),
                           ("data_sha256", "data file", "re-expand the case with this file")):
        rec = _recorded(ett, key)
        if rec is None:
            continue
        now = getattr(system, key)
        for name in sorted(set(rec) | set(now)):
            a, b = rec.get(name), now.get(name)
            if a is None or b is None or a == b:
                continue  # a network given as arrays (no file) has no recorded hash
            where = case.at(f"networks.{name}.weights") if key == "weights_sha256" else case.at(name)
            raise InputError(file_label, f"was expanded with other {what} {name!r} (SHA-256 {a[:12]}... in the file, "
                                         f"{b[:12]}... from {where}): a Monte Carlo of this case would check another "
                                         f"system; " + fix.format(name=name))


def provenance(case: LoadedCase | None, ett, file) -> dict:
    """What a JSON result records of its inputs: versions, the map's case hash and, for
    ``validate``, the case file's (they differ when the case changed after the expansion)."""
    import hashlib
    import platform

    from ..version import software_versions

    out = {**software_versions(), "python_version": platform.python_version(), "ett_file": None if file == "-" else str(file),
           "ett_file_sha256": None, "map_case_sha256": ett.attrs.get("case_sha256") or None}
    if file != "-":
        h = hashlib.sha256()
        with open(file, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        out["ett_file_sha256"] = h.hexdigest()
    if case is not None:
        out["case_file"] = str(case.path)
        out["case_sha256"] = case.sha256
        out["case_matches_map"] = out["map_case_sha256"] in (None, case.sha256)
    return out


#: A figure of the map and the Monte Carlo's "disagree" when they differ by more than this many
#: standard errors (the Monte Carlo's; for a probability, the two-sample one). Under a map whose
#: error is below the Monte Carlo's resolution a |z| this large has probability ~6e-7 per figure,
#: so a warning is a finding: the map differs from the full system by more than sampling
#: explains (at 10^6 samples even a truncation error of a few per cent of a std does).
Z_LIMIT = 5.0
#: ... and the measured RMS error "exceeds" the trust estimate when it is more than this many
#: times the estimate (docs/trust.md measured estimates down to 0.03 of the true error on valid
#: maps near their radius of convergence: 33x) and above ERROR_FLOOR of the Monte Carlo's std
#: (errors that small are the integrations' own, not the map's).
TRUST_LIMIT = 50.0
ERROR_FLOOR = 1e-6
#: ... and above this fraction of ``1 + |mean|``: on an output the same for every sample (the
#: event's time when the event is ``t - T``) the Monte Carlo's std is itself rounding (3.6e-17
#: measured), so ERROR_FLOOR times it floors nothing; double rounding of the map's and the
#: integrations' values is ~1e-16 of the value, and 1e-13 leaves a factor of 1000 for it.
ROUNDING_FLOOR = 1e-13


def fourth_central(compute) -> np.ndarray | None:
    """The map's exact 4th central moments per output (``compute()`` gives moments to order 4),
    or None where they overflow or round to less than the 2nd's square (then
    :func:`standard_errors` takes the Monte Carlo's own)."""
    try:
        with np.errstate(all="ignore"):
            m = compute()
    except (ArithmeticError, ValueError, NumericalError):
        return None
    mu4, var = np.asarray(m["central"])[:, 4], np.asarray(m["central"])[:, 2]
    return np.where(np.isfinite(mu4) & (mu4 >= var * var * (1 - 1e-9)), mu4, np.nan)


def standard_errors(mom: dict, mc_stats: list[dict], mu4=None, converging=None) -> tuple[list[float], list[float]]:
    """``(mean_se, std_se)``: the standard errors of the Monte Carlo's mean and std, per output,
    *under the hypothesis that the map is right* (what :func:`z_scores` divides by):
    the mean's ``sigma / sqrt(n)`` and the std's delta-method ``sqrt((mu4 - sigma^4 (n - 3) /
    (n - 1)) / n) / (2 sigma)`` from the map's exact std and 4th central moment ``mu4`` (per
    output; None or NaN: the sample's alone), or the Monte Carlo's own (from its sample),
    whichever is larger. An output whose trust figure says the map diverges (``converging``
    false) gets the sample's alone: a diverging series has heavy polynomial tails, and its
    inflated std and 4th moment would hide the disagreement they are part of (the comet's vx,
    its map's std 22% wide and its kurtosis 6.7: z 4.7 with them, 13.8 without).

    The sample's own standard errors alone (as before) are too small for skewed or heavy-tailed
    outputs, with the sample's std and 4th moment low together: a review drew the Monte Carlo
    from exactly the map's distribution (lognormal) and saw |z| > 5 in 35% of runs at n = 10 and
    1% at n = 1000, where a normal statistic gives 6e-7."""
    mean_out, std_out = [], []
    for i, s in enumerate(mc_stats):
        n, sigma = s.get("n", 0), float(mom["std"][i])
        mean_se, std_se = s["mean_se"], s["std_se"]
        trusted = converging is None or converging[i] is not False  # None: no estimate (order 1), no sign of divergence
        if trusted and n >= 2 and np.isfinite(sigma) and sigma > 0:
            mean_se = max(mean_se, sigma / np.sqrt(n))
            m4 = float(mu4[i]) if mu4 is not None else np.nan
            if np.isfinite(m4):
                var_s2 = max(m4 - (n - 3) / (n - 1) * sigma**4, 0.0) / n
                std_se = max(std_se, np.sqrt(var_s2) / (2.0 * sigma))
        mean_out.append(float(mean_se))
        std_out.append(float(std_se))
    return mean_out, std_out


def z_scores(mom: dict, mc_stats: list[dict], mu4=None, converging=None) -> tuple[list[float], list[float]]:
    """``(mean_z, std_z)``: the map's exact mean and std minus the Monte Carlo's, in the standard
    errors of :func:`standard_errors`, per output. NaN for an output constant on the event (the
    event coordinate itself): its Monte Carlo spread is rounding, and a z-score there would
    compare rounding with rounding."""
    return _z(mom, mc_stats, *standard_errors(mom, mc_stats, mu4, converging))


def _z(mom: dict, mc_stats: list[dict], mean_se: list, std_se: list) -> tuple[list[float], list[float]]:
    mean_z, std_z = [], []
    for i, s in enumerate(mc_stats):
        spread = s["std"] > 1e-14 * (1.0 + abs(s["mean"]))
        mean_z.append((float(mom["mean"][i]) - s["mean"]) / mean_se[i] if spread else float("nan"))
        std_z.append((float(mom["std"][i]) - s["std"]) / std_se[i] if spread and std_se[i] > 0 else float("nan"))
    return mean_z, std_z


def moment_figures(mom: dict, mc_stats: list[dict], mu4, converging) -> tuple[dict, list[float], list[float]]:
    """What validate reports of the moments (single or piecewise map): the Monte Carlo's block
    (means, stds, the standard errors the z-scores divide by and the sample's own) and the
    z-scores, from one :func:`standard_errors`."""
    mean_se, std_se = standard_errors(mom, mc_stats, mu4, converging)
    mc = {"mean": [s["mean"] for s in mc_stats], "std": [s["std"] for s in mc_stats],
          "mean_se": mean_se, "std_se": std_se,
          "mean_se_sample": [s["mean_se"] for s in mc_stats], "std_se_sample": [s["std_se"] for s in mc_stats]}
    return (mc, *_z(mom, mc_stats, mean_se, std_se))


#: Fisher's exact test's p-value below which a probability of the map and the Monte Carlo's
#: "disagree": the two-sided normal tail of :data:`Z_LIMIT` (5.7e-7), the same level as the moments'.
P_LIMIT = math.erfc(Z_LIMIT / math.sqrt(2.0))


def probability_p_value(k: int, n: int, j: int, m: int, missed: int = 0) -> float:
    """The p-value of the map's ``j`` hits of ``m`` (its independent draw) against the Monte
    Carlo's ``k`` of the ``n`` samples that reached the event, ``missed`` others not: those could
    count either way, so the Monte Carlo's count over all its ``n + missed`` samples lies in
    ``[k, k + missed]`` and the test is made at the end of that range nearest the map's
    proportion (1 where the map's proportion is inside it). Without misses, Fisher's exact test
    of ``k`` of ``n`` against ``j`` of ``m`` (:func:`~ettcli.uncertainty.statistics.two_sample_p_value`)."""
    from ..uncertainty.statistics import two_sample_p_value

    if missed <= 0:
        return two_sample_p_value(k, n, j, m)
    total = n + missed
    if j / m < k / total:
        return two_sample_p_value(k, total, j, m)
    if j / m > (k + missed) / total:
        return two_sample_p_value(k + missed, total, j, m)
    return 1.0


def disagreements(r: dict) -> list[str]:
    """One line per figure where the map and the Monte Carlo of ``validate``'s result ``r``
    disagree (see :data:`Z_LIMIT`, :data:`P_LIMIT`, :data:`TRUST_LIMIT`): the numbers and what they
    mean. A quantile of the map is tested as the probability of lying at or below it: the
    Monte Carlo's count there against the map's (its own level, by construction). When samples
    missed the event, the Monte Carlo's moments are over those that reached it and the map's over
    the whole uncertainty: a moment's line says so (the misses alone can make it), and a
    probability or quantile is tested with the misses counted both ways."""
    out = []
    missed = int(r.get("missed") or 0)
    for i, o in enumerate(r["outputs"]):
        if o in r.get("pinned", {}):
            continue
        mc_std, std, se = r["mc"]["std"][i], r["ett"]["std"][i], r["mc"]["std_se"][i]
        found = []
        z = r["mean_z"][i]
        if np.isfinite(z) and abs(z) > Z_LIMIT:
            found.append(f"its mean {r['ett']['mean'][i]:.6g} is {abs(z):.3g} standard errors from the Monte Carlo's "
                         f"{r['mc']['mean'][i]:.6g}")
        zs = r["std_z"][i]
        if np.isfinite(zs) and abs(zs) > Z_LIMIT:
            found.append(f"its std {std:.6g} is {abs(zs):.3g} standard errors from the Monte Carlo's {mc_std:.6g}")
        if found and missed:
            found[-1] += (f" (the Monte Carlo's moments leave out the {missed} samples that missed the event, the "
                          "map's do not: the misses alone can make this difference)")
        rms, est = r["rms_error"][i], r["trust"]["estimated_truncation_rms"][i]
        floor = max(ERROR_FLOOR * mc_std, ROUNDING_FLOOR * (1.0 + abs(r["mc"]["mean"][i])))
        if np.isfinite(rms) and rms > floor and np.isfinite(est) and rms > TRUST_LIMIT * est:
            found.append(f"its measured RMS error {rms:.3g} is {rms / est if est > 0 else np.inf:.3g} times its trust "
                         f"estimate {est:.3g}" + (f" ({rms / mc_std:.2%} of the output's std)" if mc_std > 0 else ""))
        if found:
            out.append(f"output {o}: the map disagrees with the Monte Carlo: " + "; ".join(found))
    counted = f"; the {missed} samples that missed the event counted either way" if missed else ""
    for p in r.get("probabilities", []):
        a, b, n, m = p["mc"]["p"], p["ett"]["p"], p["samples"], p["ett_samples"]
        k, j = int(round(a * n)), int(round(b * m))
        pv = probability_p_value(k, n, j, m, missed)
        if pv < P_LIMIT:
            out.append(f"P[{p['expr']}]: the map's {b:.6g} ({j} of {m} samples) and the Monte Carlo's {a:.6g} "
                       f"({k} of {n}{counted}) differ beyond sampling: Fisher's exact test p = {pv:.2g}, "
                       f"below {P_LIMIT:.2g} (|z| > {Z_LIMIT:g})")
    for q in r.get("quantiles", []):
        if "mc_at_or_below_ett" not in q:  # a result written before the test existed
            continue
        n, m = q["samples"], q["ett_samples"]
        for lev, v, k, j in zip(q["levels"], q["ett"], q["mc_at_or_below_ett"], q["ett_at_or_below_ett"]):
            pv = probability_p_value(k, n, j, m, missed)
            if pv < P_LIMIT:
                out.append(f"quantile {lev:g} of {q['expr']}: the map's {v:.6g} has {k} of the Monte Carlo's {n} "
                           f"samples at or below it ({k / n:.4g}{counted}), against {j} of the map's {m} "
                           f"({j / m:.4g}): Fisher's exact test p = {pv:.2g}, below {P_LIMIT:.2g}")
    return out


def report_disagreements(result: dict) -> None:
    """Store :func:`disagreements` in ``result`` and warn once on the log when there are any."""
    result["disagreements"] = disagreements(result)
    if result["disagreements"]:
        log.warning("the map disagrees with the Monte Carlo in %d figure(s) (listed with the results): "
                    "it is not confirmed over this uncertainty", len(result["disagreements"]))


def compare_samples(m, mc_vals: np.ndarray, ett_vals: np.ndarray, probs, quants, levels) -> dict:
    """``probabilities`` and ``quantiles`` of the expressions over the Monte Carlo's outputs (the
    samples that reached the event) and the map's outputs ``ett_vals`` on its *own, independent*
    draw (:func:`independent_draw`), side by side; ``samples`` and ``ett_samples`` count each."""
    from ..uncertainty.propagate import OutputExpressions

    n, n_ett = len(mc_vals), len(ett_vals)
    p_mc, q_mc = summarize_samples(m, mc_vals, probs, quants, levels)
    p_ett, q_ett = summarize_samples(m, ett_vals, probs, quants, levels, warn_unbounded=False)
    mc_expr, ett_expr = OutputExpressions(m, mc_vals), OutputExpressions(m, ett_vals)
    below = []  # per quantile expression and level: how many of each sample lie at or below the map's quantile
    for q in q_ett:
        with np.errstate(all="ignore"):  # finite on both samples: summarize_samples refused anything else
            a = np.sort(np.asarray(mc_expr.evaluate(q["expr"], "quantiles", False), dtype=float))
            b = np.sort(np.asarray(ett_expr.evaluate(q["expr"], "quantiles", False), dtype=float))
        below.append(([int(np.searchsorted(a, v, side="right")) for v in q["values"]],
                      [int(np.searchsorted(b, v, side="right")) for v in q["values"]]))
    return {"probabilities": [{"expr": a["expr"], "mc": {"p": a["p"], "ci95": a["ci95"]},
                               "ett": {"p": b["p"], "ci95": b["ci95"]}, "samples": n, "ett_samples": n_ett}
                              for a, b in zip(p_mc, p_ett)],
            "quantiles": [{"expr": a["expr"], "levels": a["levels"], "mc": a["values"], "ett": b["values"],
                           "mc_ci95": a["ci95"], "ett_ci95": b["ci95"], "samples": n, "ett_samples": n_ett,
                           "mc_at_or_below_ett": kb[0], "ett_at_or_below_ett": kb[1]}
                          for a, b, kb in zip(q_mc, q_ett, below)]}


def validate(system: System, ett: EttMap, uncertainty: dict, where: str, *, samples: int, seed: int,
             probs=(), quants=(), levels=(0.1, 0.5, 0.9), cache: IntegratorCache | None = None,
             batch: int = 8, threads: int | None = None, progress=None, plots_dir: Path | None = None,
             force: bool = False, plot_axes: list[str] | None = None, at=(), samples_out: Path | None = None,
             executor=None, chunk_size: int | None = None, samples_where: str = "samples") -> dict:
    """Monte Carlo of the full system against the ETT map ``ett``; the result's dictionary.
    ``samples_where`` names where ``samples`` came from, for errors (a flag or a setting).

    The ``samples`` are cut into chunks of ``chunk_size`` (default settings.validate.chunk_size,
    a multiple of ``batch``) by sample index; chunk ``k`` is drawn from its own seed
    (:func:`ettcli.montecarlo.executor.chunk_seed`), the chunks run on ``executor`` (default: local
    threads) and are reduced in chunk order: the same seed gives the same result anywhere."""
    model = input_model(uncertainty, list(ett.variables), where)
    check_expressions(ett, probs, quants)
    model.require_sampling("a Monte Carlo")
    # z, d, the map's and the Monte Carlo's outputs, the reached flags: before any is drawn
    check_sample_memory(samples, len(model.latents) + len(ett.variables) + 2 * len(ett.outputs) + 1, samples_where)
    segmented = system.problem.segmented is not None
    units = system.case.model.units if system.case is not None else {}  # documentation only: axis labels
    chunk_size = check_chunking(system, batch, chunk_size)
    if segmented and executor is not None and not isinstance(executor, LocalExecutor):
        raise InputError(getattr(executor, "where", "workers"),
                         "a switched or boundary-value case re-solves its boundary-value problem per sample, "
                         "which runs on this process only; drop the option to run it locally")
    z, d = draw_samples(model, seed, samples, chunk_size)
    ett_vals = ett.evaluate(d)  # at the Monte Carlo's points: the pointwise errors only
    ett_ind = map_on_independent_draw(lambda _, di: ett.evaluate(di), model, seed, samples, "the ETT")

    def reference(dev, prog, ex):
        if segmented:
            return (*simulate_segmented(system, ett, dev, cache, prog), np.zeros(len(dev), dtype=bool))
        problem = problem_from_case(system)
        problem.variables, problem.outputs = list(ett.variables), list(ett.outputs)
        return simulate(system, problem, dev, cache=cache, batch=batch, threads=threads, progress=prog,
                        executor=ex, chunk_size=chunk_size, diverged=True)

    mc_vals, hit, diverged = reference(d, progress, executor)
    n_hit = int(hit.sum())
    if n_hit == 0:
        raise InputError("samples", f"none of the {samples} samples reached the event before event.t_max; the "
                                      "uncertainty may be too large or t_max too small")
    for what, vals in (("the ETT", ett_vals[hit]), ("the Monte Carlo", mc_vals[hit])):
        bad = int(np.count_nonzero(~np.isfinite(vals).all(axis=1)))
        if bad:
            raise NonFiniteValues(f"{what} outputs are NaN or inf at {bad} of {n_hit} samples that reached the "
                                  "event (overflow far from the nominal point); shrink the uncertainty")
    err = ett_vals[hit] - mc_vals[hit]
    coeffs = ett.with_pinned_exact()  # a pinned output: its value and 0 variance, exactly
    mom = moments(coeffs, ett.basis, model, max_moment=2)
    check_moments(ett, mom)
    trust = trust_estimate(coeffs, ett.basis, model, mom["std"])
    mc_stats = [mean_std_se(mc_vals[hit, i]) for i in range(len(ett.outputs))]
    ett_sampled = [mean_std_se(ett_ind[:, i]) for i in range(len(ett.outputs))]
    # an output that is constant on the event (the event coordinate itself) has a Monte Carlo
    # spread of rounding only: a z-score there would compare rounding with rounding
    mu4 = fourth_central(lambda: moments(coeffs, ett.basis, model, max_moment=4))
    mc, mean_z, std_z = moment_figures(mom, mc_stats, mu4, trust["converging"])
    result = {
        "samples": samples,
        "triggered": n_hit,
        "missed": samples - n_hit,
        "diverged": int(np.count_nonzero(diverged)),
        "seed": seed,
        "outputs": list(ett.outputs),
        "variables": list(ett.variables),
        "max_abs_error": np.abs(err).max(axis=0).tolist(),
        "rms_error": np.sqrt(np.mean(err**2, axis=0)).tolist(),
        "mc": mc,
        "ett": {"mean": mom["mean"].tolist(), "std": mom["std"].tolist(),
                "sampled_mean": [s["mean"] for s in ett_sampled], "sampled_std": [s["std"] for s in ett_sampled],
                "samples": len(ett_ind)},
        "mean_z": mean_z,
        "std_z": std_z,
        "pinned": ett.pinned,  # constant on the event: left out of the histograms and the state plot
        "trust": {**trust, "measured_rms_error": np.sqrt(np.mean(err**2, axis=0)).tolist()},
    }
    if probs or quants:
        result.update(compare_samples(ett, mc_vals[hit], ett_ind, probs, quants, levels))
    report_disagreements(result)
    if samples_out is not None:
        save_samples(Path(samples_out), ett, d, mc_vals, ett_vals, hit, seed)
        result["samples_file"] = str(samples_out)
    if at:
        pts = np.array(at)
        ref, ok, _ = reference(pts, None, None)  # a few points: on this process
        result["at"] = [{"deviation": dict(zip(ett.variables, p.tolist())), "ett": ett.evaluate(p[None])[0].tolist(),
                         "reference": r.tolist(), "reached": bool(k)} for p, r, k in zip(pts, ref, ok)]
    if plots_dir is not None:
        result["plots"] = make_plots(system, ett, model, d[hit], mc_vals[hit], ett_vals[hit], Path(plots_dir), force,
                                     plot_axes, ett_ind)
        if "t" in ett.outputs and ett.kind == "event":
            from .. import figures as _plots

            i = ett.outputs.index("t")
            m3 = moments(ett.coefficients[i : i + 1], ett.basis, model, max_moment=3)
            result["plots"].append(_plots.event_time(
                mc_vals[hit, i], ett_ind[:, i], {k: float(m3[k][0]) for k in ("mean", "std", "skewness")},
                Path(plots_dir) / "event_time.png", force, f"{ett.attrs.get('case_name', '')}: time of the event",
                units.get("t", "")))
    return result


def check_chunking(system: System, batch: int, chunk_size: int | None) -> int:
    """The chunk size (default: the case's settings.validate.chunk_size): whole batches only,
    so that every batch holds the same samples whatever runs it."""
    where = system.case.at("settings.validate.chunk_size")
    if chunk_size is None:
        chunk_size = system.case.settings.validate_.chunk_size
    if chunk_size % batch:
        up = (chunk_size // batch + 1) * batch
        raise InputError(where, f"got {chunk_size}, not a multiple of settings.validate.batch_size = {batch} (every "
                                f"batch must hold the same samples on any executor); use {up}")
    return chunk_size


def draw_samples(model, seed: int, n: int, chunk_size: int) -> tuple[np.ndarray, np.ndarray]:
    """``(z, d)`` of ``n`` samples: chunk ``k`` (samples ``k*chunk_size`` on) drawn from
    :func:`~ettcli.montecarlo.executor.chunk_seed` ``(seed, k)``, so a whole chunk's draws depend on
    the seed and its index only, not on what runs it (nor on ``n``: a larger ``n`` keeps the whole
    chunks of a smaller one; the last, partial chunk's draws depend on its length too, since the
    variables are drawn one after the other)."""
    # allocated whole first: a sample count too large for memory fails at once (MemoryError,
    # named by the CLI), not after filling memory chunk by chunk
    z = np.empty((n, model.n_latent))
    d = np.empty((n, len(model.variables)))
    for k, (s, e) in enumerate(chunk_bounds(n, chunk_size)):
        z[s:e], d[s:e] = model.sample(np.random.default_rng(chunk_seed(seed, k)), e - s)
    return z, d


def check_misses(result: dict, max_fraction: float, where: str, kind: str = "event") -> None:
    """A :class:`NumericalError` (exit 3) when more than ``max_fraction`` of the Monte Carlo's
    samples missed the event: the comparison excludes them, so it describes a conditioned
    population, not the stated uncertainty. Called after the results are printed."""
    n, missed, diverged = result["samples"], result["missed"], result.get("diverged", 0)
    if missed > max_fraction * n:
        what, fix = (("missed the event", "raise event.t_max") if kind == "event" else
                     ("did not reach the final time", "check the dynamics along the failed samples (`save_samples`)"))
        if diverged == missed:  # every miss is a blow-up: no t_max would reach the event
            what, fix = ("diverged before the event (their state stopped being finite)",
                         "check the dynamics where they blow up (`save_samples`: reached is false there)")
        elif diverged:
            what += f" ({diverged} of them diverged: their state stopped being finite)"
        raise NumericalError(f"{missed} of {n} Monte Carlo samples ({missed / n:.3g}) {what}, more than "
                             f"{where} = {max_fraction:g}; the results above exclude them and describe only the "
                             f"samples that reached it: shrink the uncertainty or {fix}, or raise the setting if "
                             "these misses are expected")


def save_samples(path: Path, ett: EttMap, d, mc, ev, hit, seed: int) -> None:
    """The Monte Carlo's samples, for figures and further analysis (HDF5, atomic):
    ``deviations`` (N, n_vars), ``monte_carlo`` (N, n_out; NaN where the sample missed the event),
    ``ett`` (N, n_out: the map at every sample, missed or not), ``reached`` (N,), with the
    variable and output names and the nominal values."""
    import h5py

    from ..atomic import atomic_path
    from ..version import derived_provenance

    with atomic_path(path, force=True) as tmp:
        with h5py.File(tmp, "w") as f:
            str_t = h5py.string_dtype()
            f.create_dataset("variables", data=np.array(ett.variables, dtype=str_t))
            f.create_dataset("outputs", data=np.array(ett.outputs, dtype=str_t))
            f["deviations"], f["monte_carlo"], f["ett"], f["reached"] = d, mc, ev, hit
            f["nominal_inputs"], f["nominal_outputs"] = ett.nominal_inputs, ett.nominal_outputs
            f.attrs["seed"] = seed
            f.attrs["samples"] = len(d)
            f.attrs["reached_count"] = int(np.count_nonzero(hit))
            for key, value in derived_provenance(ett.attrs).items():
                f.attrs[key] = value


def simulate_segmented(system: System, ett: EttMap, d: np.ndarray, cache, progress):
    """Monte Carlo of a switched / boundary-value case: per sample, the boundary-value problem
    is re-solved (warm-started from the ETT's prediction of the unknowns) and the switched
    trajectory integrated to the event. Samples whose shooting fails count as missed."""
    import time

    from ..algebra.polynomial import basis
    from ..engine.segments import Resolver

    res = Resolver(system, cache)
    bs = ett.attrs.get("boundary_solution")
    b = basis(len(ett.variables), ett.order)
    out = np.full((len(d), len(ett.outputs)), np.nan)
    hit = np.zeros(len(d), dtype=bool)
    t = time.perf_counter()
    with bar(progress, "Monte Carlo (re-solving the boundary-value problem per sample)", len(d)) as advance:
        for i, di in enumerate(d):
            guess = None if not bs else b.evaluate(np.asarray(bs["coefficients"]), di[None])[0]
            y = res.solve(di, guess)
            if y is not None:
                try:
                    out[i] = res.outputs(di, y)
                    hit[i] = True
                except (NumericalError, InputError) as exc:  # a switch appears or vanishes: a miss
                    log.debug("sample %d: %s", i, exc)
            advance(1)
            if i == 9:
                eta = (time.perf_counter() - t) / 10 * (len(d) - 10)
                if eta > 2:
                    log.info("Monte Carlo: about %.0f s more for %d samples", eta, len(d))
    return out, hit


def make_plots(system: System, ett: EttMap, model, d, mc, ev, out: Path, force: bool,
               plot_axes: list[str] | None = None, ev_independent=None) -> list[str]:
    """The validation figures: histograms of the Monte Carlo against the map on its independent
    draw ``ev_independent`` (default ``ev``), the event states, the nominal trajectory, and the
    map's pointwise error ``ev - mc`` at the Monte Carlo's points ``d`` against their distance."""
    from .. import figures as _plots

    ev_hist = ev if ev_independent is None else ev_independent

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # checked when declared; a file system can still refuse (it was an internal error)
        from ..atomic import OutputWriteError

        raise OutputWriteError(f"`plots` {out}: could not create the directory ({exc.strerror or exc}); choose "
                               "another directory", exit_code=2) from None
    name = ett.attrs.get("case_name", "case")
    free = [i for i, o in enumerate(ett.outputs) if o not in ett.pinned] or list(range(len(ett.outputs)))
    files = [_plots.histograms([ett.outputs[i] for i in free], mc[:, free], ev_hist[:, free], out / "histograms.png",
                               force, f"{name}: outputs at the {'event' if ett.kind == 'event' else 'final time'}, "
                               f"Monte Carlo ({len(mc)} samples) vs ETT ({len(ev_hist)}, independent)")]
    if plot_axes:
        cols = [ett.outputs.index(a) for a in plot_axes]
    else:
        cols = [i for i, o in enumerate(ett.outputs) if o != "t" and o not in ett.pinned][:3]
    vs = system.case.settings.validate_
    if len(cols) >= 2:
        files.append(_plots.manifold([ett.outputs[i] for i in cols], mc[:, cols], out / "event_states.png", force,
                                     f"{name}: states at the event (Monte Carlo)", color=vs.plot_color,
                                     nominal=ett.nominal_outputs[cols], scale=vs.plot_scale, unit=vs.plot_unit))
    c = system.case.model
    if c.controls:
        from ..engine.segments import Resolver, trajectory

        res = Resolver(system)
        names = list(c.hamiltonian.coordinates) if c.hamiltonian is not None else list(c.state)
        if res.nominal is not None:
            segs = res.nominal.segments
        else:
            x, p = res.displaced(np.zeros(len(ett.variables)))
            t_stop = float(p[res.sw.tf_index]) if isinstance(c.event, FixedTimeSpec) else float(c.event.t_max)
            segs = trajectory(res.sw, x, p, system.t0, t_stop, res.cache)
        files.append(_plots.switched_trajectory(res.sw, segs, names, out / "trajectory.png", force,
                                                f"{name}: nominal trajectory (shaded: control on)", c.units))
    else:
        pb = problem_from_case(system)
        t_end = float(ett.attrs.get("t_event", ett.attrs.get("t_final", pb.t_final or 0.0)))
        names = [ett.outputs[i] for i in cols] if len(cols) >= 2 else list(system.state_names[:3])
        files.append(_plots.nominal_trajectory(system, pb, t_end, names, out / "trajectory.png", force,
                                               f"{name}: nominal trajectory", c.units))
    scale = model.scales()
    scale = np.where(scale > 0, scale, 1.0)
    dist = np.linalg.norm(d / scale[None, :], axis=1)  # from the expansion point (d = 0), where the map is exact
    sd = np.nanstd(mc, axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    err = np.nanmax(np.abs(ev - mc) / sd[None, :], axis=1)
    files.append(_plots.error_vs_distance(dist, err, ett.order, out / "error_vs_distance.png", force,
                                          f"{name}: ETT error against input distance (order {ett.order})"))
    return files
