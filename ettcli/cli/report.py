"""Readable text tables of ``propagate`` and ``validate`` results (stdout)."""

from __future__ import annotations

import math


def _g(x, w=12) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return f"{'-':>{w}s}"
    return f"{x:>{w}.5g}"


def _unc_text(unc: dict) -> str:
    parts = []
    for k, d in unc.items():
        kind = d["distribution"]
        if kind == "normal":
            parts.append(f"{k} ~ N({d.get('mean', 0.0):g}, {d['std']:g}^2)")
        elif kind == "uniform":
            lo, hi = (-d["half_width"], d["half_width"]) if "half_width" in d else (d["low"], d["high"])
            parts.append(f"{k} ~ U({lo:g}, {hi:g})")
        elif kind == "mvnormal":
            parts.append(f"({', '.join(d['variables'])}) ~ N(mean, covariance) [{k}]")
        else:
            parts.append(f"{k} ~ raw moments {d['raw'][:4]}...")
    return "; ".join(parts)


def propagate_table(r: dict, source: str) -> str:
    lines = [f"ETT file {source}: {r['kind']} map of case {r['case_name']!r}, order {r['order']}, "
             f"variables {', '.join(r['variables'])}",
             f"uncertainty: {_unc_text(r['uncertainty'])}",
             "exact moments of the order-%d map:" % r["order"],
             f"  {'output':10s} {'nominal':>12s} {'mean':>12s} {'std':>12s} {'skewness':>12s} {'kurtosis':>12s}"
             f" {'trust':>10s}"]
    pinned = r.get("pinned", {})
    for i, o in enumerate(r["outputs"]):
        if o in pinned:  # a constant on the event: no statistics to show, its value is exact
            lines.append(f"  {o:10s} pinned by the event: {o} = {float(pinned[o])!r} (constant; no statistics)")
            continue
        rel = r["trust"]["relative_to_std"][i]
        conv = r["trust"]["converging"][i]
        trust = "diverging" if conv is False else ("-" if rel is None or not math.isfinite(rel) else f"{rel:.1e}")
        lines.append(f"  {o:10s} {_g(r['nominal'][i])} {_g(r['mean'][i])} {_g(r['std'][i])} "
                     f"{_g(r['skewness'][i])} {_g(r['kurtosis'][i])} {trust:>10s}")
    lines.append("  trust: estimated RMS truncation error of the map / std (what it means and when it fails: docs/trust.md)")
    pw = r.get("piecewise")
    if pw:  # a split map: the moments above are exact sums over its boxes
        keep = [j for j, o in enumerate(r["outputs"]) if o not in pinned]

        def box_trust(b):  # a box whose orders do not decrease (estimate inf) is the worst there is
            if any(not math.isfinite(b["estimated_truncation_rms"][j]) for j in keep):
                return math.inf
            return max((b["relative_to_std"][j] for j in keep if b["relative_to_std"][j] is not None
                        and math.isfinite(b["relative_to_std"][j])), default=0.0)

        worst, label = max(((box_trust(b), b["box"]) for b in r["trust"]["boxes"]), key=lambda x: x[0])
        normal = (f"normal inputs split over +-{pw['k_sigma']:g} sigma, tail mass {pw['tail_mass']:.1e} beyond it "
                  "(map extrapolated there); " if pw.get("normal_inputs", True) else "")
        lines.append(f"  piecewise: {pw['boxes']} boxes (depth {pw['depth']}); {normal}largest trust of a box "
                     + ("diverging" if math.isinf(worst) else f"{worst:.1e}") + f" (box {label})")
    if r.get("probabilities"):
        lines.append(f"probabilities ({r['samples']} samples of the map, seed {r['seed']}):")
        for p in r["probabilities"]:
            lo, hi = p["ci95"]
            lines.append(f"  P[{p['expr']}] = {p['p']:.6g}   95% CI [{lo:.6g}, {hi:.6g}]")
    for a in r.get("at", []):
        dev = ", ".join(f"{k}{v:+g}" for k, v in a["deviation"].items())
        lines.append(f"at {dev}: " + ", ".join(f"{o} = {v:.10g} ({c:+.6g})" for o, v, c in
                                               zip(r["outputs"], a["outputs"], a["change"])))
    for q in r.get("quantiles", []):
        lines.append(f"quantiles of {q['expr']} ({q['samples']} samples):")
        for lev, v, ci in zip(q["levels"], q["values"], q["ci95"]):
            lines.append(f"  {_level(lev)}  {v:.6g}   95% CI [{ci[0]:.6g}, {ci[1]:.6g}]")
    return "\n".join(lines)


def validate_table(r: dict) -> str:
    lines = [f"Monte Carlo of the full system: {r['samples']} samples (seed {r['seed']}), {r['triggered']} reached the "
             f"event, {r['missed']} missed it" + (f" ({r['diverged']} diverged)" if r.get("diverged") else "")
             + (" (excluded from the comparison)" if r["missed"] else ""),
             f"  {'output':10s} {'max|err|':>12s} {'rms err':>12s} {'est. trunc':>12s} {'MC mean':>12s} "
             f"{'+-se':>10s} {'ETT mean':>12s} {'z':>6s} {'MC std':>12s} {'+-se':>10s} {'ETT std':>12s} {'z':>6s}"]
    for i, o in enumerate(r["outputs"]):
        lines.append(
            f"  {o:10s} {_g(r['max_abs_error'][i])} {_g(r['rms_error'][i])} "
            f"{_g(r['trust']['estimated_truncation_rms'][i])} {_g(r['mc']['mean'][i])} {_g(r['mc']['mean_se'][i], 10)} "
            f"{_g(r['ett']['mean'][i])} {_g(r['mean_z'][i], 6)} {_g(r['mc']['std'][i])} {_g(r['mc']['std_se'][i], 10)} "
            f"{_g(r['ett']['std'][i])} {_g(r['std_z'][i], 6)}")
    lines.append("  z = (ETT - MC) / MC standard error (+-se), of the mean and of the std: the standard errors if the map "
                 "were right (from its exact moments, or the sample's if larger or where the map diverges); est. trunc "
                 "= trust estimate of the RMS error (docs/trust.md)")
    for line in r.get("disagreements", []):
        lines.append(f"  DISAGREES: {line}")
    pw = r.get("piecewise")
    if pw and pw.get("tolerance_absolute") is not None:  # a split map: its tolerance checked inside +-K sigma
        worst = ", ".join(f"{o} {e:.3g} " + (f"(tol {t:.3g})" if t is not None and math.isfinite(t) else "(not checked)")
                          for o, e, t in
                          zip(r["outputs"], pw["max_abs_error_within_k_sigma"], pw["tolerance_absolute"]))
        within = f" within +-{pw['k_sigma']:g} sigma" if pw.get("normal_inputs", True) else ""
        lines.append(f"  piecewise map, {pw['boxes']} boxes: max |err|{within}: {worst}: "
                     + ("meets the tolerance" if pw["meets_tolerance"] else "ABOVE the tolerance"))
    for o, v in r.get("pinned", {}).items():
        lines.append(f"  {o} is pinned by the event: {o} = {float(v)!r} (its errors are the Monte Carlo's "
                     "event location)")
    probs, quants = r.get("probabilities", []), r.get("quantiles", [])
    if probs or quants:
        n_ett = (probs or quants)[0].get("ett_samples")
        lines.append(f"ETT figures below from the map's own {n_ett} samples, independent of the Monte Carlo's")
    for p in probs:
        lines.append(f"P[{p['expr']}]: MC {p['mc']['p']:.6g} [{p['mc']['ci95'][0]:.6g}, {p['mc']['ci95'][1]:.6g}]"
                     f"   ETT {p['ett']['p']:.6g} [{p['ett']['ci95'][0]:.6g}, {p['ett']['ci95'][1]:.6g}]")
    for q in quants:
        lines.append(f"quantiles of {q['expr']}:")
        for lev, a, b, ci in zip(q["levels"], q["mc"], q["ett"], q["mc_ci95"]):
            lines.append(f"  {_level(lev)}  MC {a:.6g} [{ci[0]:.6g}, {ci[1]:.6g}]   ETT {b:.6g}")
    for a in r.get("at", []):
        dev = ", ".join(f"{k}{v:+g}" for k, v in a["deviation"].items())
        if not a.get("reached", True):
            lines.append(f"at {dev}: " + ", ".join(f"{o}: ETT {e:.10g}" for o, e in zip(r["outputs"], a["ett"]))
                         + "; the full system missed the event there")
            continue
        lines.append(f"at {dev}: " + ", ".join(f"{o}: ETT {e:.10g}, full system {f:.10g}" for o, e, f in
                                               zip(r["outputs"], a["ett"], a["reference"])))
    for p in r.get("plots", []):
        lines.append(f"plot: {p}")
    return "\n".join(lines)


def _level(lev: float) -> str:
    """A quantile level as a percentage with the digits it needs: 99.99999%, not 100.000%."""
    pct = 100 * lev
    if abs(round(pct, 3) - pct) <= 1e-9 * max(pct, 1e-300):  # three decimals say it exactly
        return f"{pct:7.3f}%"
    return f"{pct:.10g}%".rjust(8)

