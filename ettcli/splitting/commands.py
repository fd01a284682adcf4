"""propagate and validate on a piecewise map, and its boxes figure."""

from __future__ import annotations

import logging

import numpy as np

from ..errors import InputError
from .piecewise import PiecewiseMap, latent_offsets, piecewise_moments, piecewise_trust, same_uncertainty

log = logging.getLogger("ett")


def propagate_piecewise(pm: PiecewiseMap, uncertainty: dict, where: str, *, max_moment: int = 4, probs=(),
                        quants=(), levels=(0.1, 0.5, 0.9), samples: int = 1_000_000, seed: int = 0,
                        trust_warn: float = 1e-2, progress=None, at=(), samples_where: str = "samples") -> dict:
    """``ett propagate`` on a piecewise map: exact moments summed over boxes, probabilities and
    quantiles from samples routed to their box, the trust figure per box and overall."""
    import contextlib

    from ..uncertainty.propagate import check_expressions, check_moments, point_results, summarize_samples

    same_uncertainty(pm, uncertainty, where)
    check_expressions(pm, probs, quants)
    stage = progress.stage if progress is not None else (lambda text: contextlib.nullcontext())
    pinned = pm.pinned
    pm = pm.with_pinned_exact()
    with stage(f"exact moments over {len(pm.boxes)} boxes"), np.errstate(over="ignore", invalid="ignore"):
        mom = piecewise_moments(pm, max_moment=max_moment)
        check_moments(pm, mom)
        trust = piecewise_trust(pm, mom["std"])
    for i, (o, rel) in enumerate(zip(pm.outputs, trust["relative_to_std"])):
        if o in pinned:
            continue
        if not trust["converging"][i]:  # a box whose orders do not decrease: its estimate (and the overall one) is inf
            bad = [row["box"] for row in trust["boxes"] if not np.isfinite(row["estimated_truncation_rms"][i])]
            log.warning("output %s: the orders of %d of the %d boxes' maps do not decrease over their boxes (rate >= 1; "
                        "box %s%s): the piecewise map is not trustworthy there; validate it or split with a tighter "
                        "tolerance (docs/trust.md)", o, len(bad), len(pm.boxes), bad[0],
                        " and others" if len(bad) > 1 else "")
        elif rel is not None and np.isfinite(rel) and rel > trust_warn:
            log.warning("output %s: estimated truncation error of the piecewise map is %.2g of its std (above %.2g); "
                        "validate it or split with a tighter tolerance (docs/trust.md)", o, rel, trust_warn)
    sp = pm.attrs.get("splitting", {})
    result = {
        "kind": pm.kind, "order": pm.order, "case_name": pm.attrs.get("case_name", ""),
        "variables": list(pm.variables), "outputs": list(pm.outputs),
        "uncertainty": {k: v.model_dump(exclude_none=True) for k, v in uncertainty.items()},
        "nominal": pm.nominal_outputs.tolist(), "pinned": dict(pinned),
        "mean": mom["mean"].tolist(), "std": mom["std"].tolist(), "covariance": mom["covariance"].tolist(),
        "skewness": mom["skewness"].tolist(), "kurtosis": mom["kurtosis"].tolist(),
        "central_moments": {str(r): mom["central"][:, r].tolist() for r in range(2, max_moment + 1)},
        "raw_moments": {str(r): mom["raw"][:, r].tolist() for r in range(1, max_moment + 1)},
        "trust": trust, "probabilities": [], "quantiles": [],
        "at": _at_results(pm, list(at)),
        "piecewise": {"boxes": len(pm.boxes), "depth": max(b.depth for b in pm.boxes), "k_sigma": pm.k_sigma,
                      "tail_mass": pm.tail_mass, "tolerance": sp.get("tolerance"), "mode": sp.get("mode"),
                      "normal_inputs": "normal" in pm.latent_kinds},
    }
    if probs or quants:
        from ..uncertainty.statistics import check_sample_memory

        model = pm.model()
        # z, d, the box index, the outputs and the expressions' values (as propagate's single map)
        check_sample_memory(samples, len(model.latents) + len(pm.variables) + 3 * len(pm.outputs) + 3, samples_where)
        with stage(f"sampling the piecewise map ({samples} samples)"):
            rng = np.random.default_rng(seed)
            z, d = model.sample(rng, samples)
            idx = pm.route(z)
            values = pm.evaluate_routed(d, idx)
            result["probabilities"], result["quantiles"] = summarize_samples(pm, values, probs, quants, levels)
        result["samples"] = samples
        result["seed"] = seed
    return result


# --------------------------------------------------------------------------- validate
#: The figures ``ett validate`` writes (its plots option) for a piecewise map.
PIECEWISE_PLOTS = ("boxes.png", "histograms.png")


def validate_piecewise(system, pm: PiecewiseMap, uncertainty: dict, where: str, *, samples: int, seed: int,
                       probs=(), quants=(), levels=(0.1, 0.5, 0.9), cache=None, batch: int = 8, threads=None,
                       progress=None, plots_dir=None, force: bool = False, plot_axes=None, at=(),
                       samples_out=None, executor=None, chunk_size: int | None = None,
                       samples_where: str = "samples") -> dict:
    """``ett validate`` on a piecewise map: the Monte Carlo of the full system against the map
    routed box by box; the keys of :func:`ettcli.montecarlo.validate.validate` plus ``piecewise`` (per box:
    samples, measured max error, the splitting estimate, the tolerance). ``executor`` runs the
    Monte Carlo (:mod:`ettcli.montecarlo.executor`; default local threads). The Monte Carlo's
    samples are drawn chunk by chunk as the single map's (:func:`~ettcli.montecarlo.validate.draw_samples`):
    not ``propagate``'s stream, which would share its draws with the figures it is compared to."""
    from pathlib import Path

    from ..errors import NonFiniteValues
    from ..model.problem import problem_from_case
    from ..montecarlo.simulate import simulate
    from ..montecarlo.validate import (check_chunking, compare_samples, draw_samples, map_on_independent_draw,
                                       fourth_central, moment_figures, report_disagreements, save_samples)
    from ..uncertainty.propagate import check_expressions
    from ..uncertainty.statistics import check_sample_memory, mean_std_se

    same_uncertainty(pm, uncertainty, where)
    check_expressions(pm, probs, quants)
    model = pm.model()
    # z, d, the box index, the map's and the Monte Carlo's outputs, the reached flags
    check_sample_memory(samples, len(model.latents) + len(pm.variables) + 2 * len(pm.outputs) + 2, samples_where)
    chunk_size = check_chunking(system, batch, chunk_size)
    z, d = draw_samples(model, seed, samples, chunk_size)
    idx = pm.route(z)
    ett_vals = pm.evaluate_routed(d, idx)  # at the Monte Carlo's points: the pointwise errors only
    ett_ind = map_on_independent_draw(lambda zi, di: pm.evaluate_routed(di, pm.route(zi)), model, seed, samples,
                                      "the piecewise map's")  # the sampled figures
    problem = problem_from_case(system)
    problem.variables, problem.outputs = list(pm.variables), list(pm.outputs)

    def reference(dev, prog):
        return simulate(system, problem, dev, cache=cache, batch=batch, threads=threads, progress=prog,
                        executor=executor, chunk_size=chunk_size, diverged=True)

    mc_vals, hit, diverged = reference(d, progress)
    n_hit = int(hit.sum())
    if n_hit == 0:
        raise InputError("samples", f"none of the {samples} samples reached the event before event.t_max; the "
                                      "uncertainty may be too large or t_max too small")
    for what, vals in (("the piecewise map's", ett_vals[hit]), ("the Monte Carlo", mc_vals[hit])):
        bad = int(np.count_nonzero(~np.isfinite(vals).all(axis=1)))
        if bad:
            raise NonFiniteValues(f"{what} outputs are NaN or inf at {bad} of {n_hit} samples that reached the "
                                  "event (overflow far from the nominal point); shrink the uncertainty")
    err = ett_vals[hit] - mc_vals[hit]
    pmx = pm.with_pinned_exact()
    mom = piecewise_moments(pmx, max_moment=2)
    trust = piecewise_trust(pmx, mom["std"])
    mc_stats = [mean_std_se(mc_vals[hit, i]) for i in range(len(pm.outputs))]
    ett_sampled = [mean_std_se(ett_ind[:, i]) for i in range(len(pm.outputs))]
    mu4 = fourth_central(lambda: piecewise_moments(pmx, max_moment=4))
    mc, mean_z, std_z = moment_figures(mom, mc_stats, mu4, trust["converging"])
    tol = pm.attrs.get("splitting", {}).get("tolerance_absolute")
    per_box, hit_idx, abserr = [], idx[hit], np.abs(err)
    for i, b in enumerate(pm.boxes):
        sel = hit_idx == i
        per_box.append({"box": b.label, "depth": b.depth, "samples": int(sel.sum()),
                        "max_abs_error": abserr[sel].max(axis=0).tolist() if sel.any() else None,
                        "estimated_error": np.asarray(b.estimate).tolist()})
    result = {
        "samples": samples, "triggered": n_hit, "missed": samples - n_hit,
        "diverged": int(np.count_nonzero(diverged)), "seed": seed,
        "outputs": list(pm.outputs), "variables": list(pm.variables),
        "max_abs_error": abserr.max(axis=0).tolist(), "rms_error": np.sqrt(np.mean(err ** 2, axis=0)).tolist(),
        "mc": mc,
        "ett": {"mean": mom["mean"].tolist(), "std": mom["std"].tolist(),
                "sampled_mean": [s["mean"] for s in ett_sampled], "sampled_std": [s["std"] for s in ett_sampled],
                "samples": len(ett_ind)},
        "mean_z": mean_z, "std_z": std_z, "pinned": pm.pinned,
        "trust": {**trust, "measured_rms_error": np.sqrt(np.mean(err ** 2, axis=0)).tolist()},
        "piecewise": {"boxes": len(pm.boxes), "k_sigma": pm.k_sigma, "tail_mass": pm.tail_mass,
                      "normal_inputs": "normal" in pm.latent_kinds, "tolerance_absolute": tol, "per_box": per_box},
    }
    if tol is not None:
        inside = np.all(np.abs(np.where(np.asarray(pm.latent_kinds) == "normal", z, 0.0)) <= pm.k_sigma, axis=1)[hit]
        worst = abserr[inside].max(axis=0) if inside.any() else np.zeros(len(pm.outputs))
        result["piecewise"]["max_abs_error_within_k_sigma"] = worst.tolist()
        result["piecewise"]["meets_tolerance"] = bool(np.all(worst <= np.asarray(tol)))
    if probs or quants:
        result.update(compare_samples(pm, mc_vals[hit], ett_ind, probs, quants, levels))
    report_disagreements(result)
    if samples_out is not None:
        save_samples(Path(samples_out), pm, d, mc_vals, ett_vals, hit, seed)
        result["samples_file"] = str(samples_out)
    if at:
        pts = np.array(at)
        ref, ok, _ = reference(pts, None)
        marked = _at_results(pm, list(pts))  # outside a uniform input's range: marked and warned, as in propagate
        result["at"] = [{"deviation": dict(zip(pm.variables, p.tolist())), "ett": pm.evaluate(p[None])[0].tolist(),
                         "reference": r.tolist(), "reached": bool(k), "outside_domain": mk["outside_domain"]}
                        for p, r, k, mk in zip(pts, ref, ok, marked)]
    if plots_dir is not None:
        from .. import figures as _plots

        out = Path(plots_dir)
        name = pm.attrs.get("case_name", "")
        measured = np.array([[np.nan if b["max_abs_error"] is None else b["max_abs_error"][o]
                              for o in range(len(pm.outputs))] for b in per_box])
        scale = np.asarray(tol, dtype=float) if tol is not None else np.ones(len(pm.outputs))
        ratio = measured / scale[None, :]
        ratio = np.array([np.nan if np.all(np.isnan(r)) else np.nanmax(r) for r in ratio])  # nan: no sample in it
        result["plots"] = [boxes_figure(pm, ratio, out / "boxes.png", force,
                                        f"{name}: {len(pm.boxes)} boxes"),
                           _plots.histograms(pm.outputs, mc_vals[hit], ett_ind, out / "histograms.png", force,
                                             f"{name}: Monte Carlo ({n_hit}) vs piecewise map ({len(ett_ind)}, "
                                             "independent)")]
    return result


def boxes_figure(pm: PiecewiseMap, error_ratio: np.ndarray, path, force: bool, title: str) -> str:
    """The boxes in the plane of the first two latent coordinates (a strip for one), coloured by
    depth (left) and by the measured max error / tolerance of each box (right; grey: no sample).
    Open normal ends are drawn at +-K."""
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Rectangle

    from ..figures import _mpl, _save

    plt = _mpl()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    q = len(pm.latent_kinds)
    off = latent_offsets(pm.latent_kinds, pm.A, pm.c)  # a uniform's axis in deviations
    depth = np.array([b.depth for b in pm.boxes], dtype=float)
    ok = np.isfinite(error_ratio) & (error_ratio > 0)
    err_norm = LogNorm(vmin=max(error_ratio[ok].min(), 1e-6), vmax=max(error_ratio[ok].max(), 1.0)) if ok.any() \
        else Normalize(0, 1)
    cmaps = (plt.get_cmap("viridis"), plt.get_cmap("magma"))
    norms = (Normalize(0, max(depth.max(), 1.0)), err_norm)
    for ax, values, cmap, norm, label in zip(axes, (depth, error_ratio), cmaps, norms,
                                             ("depth", "measured max error / tolerance")):
        for b, v in zip(pm.boxes, values):
            x0, x1 = b.lo[0] + off[0], b.hi[0] + off[0]
            y0, y1 = (b.lo[1] + off[1], b.hi[1] + off[1]) if q > 1 else (0.0, 1.0)
            colour = cmap(norm(v)) if np.isfinite(v) and (label == "depth" or v > 0) else "0.8"
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=colour, edgecolor="k", linewidth=0.4))
        lo = np.array([min(b.lo[j] for b in pm.boxes) for j in range(q)]) + off
        hi = np.array([max(b.hi[j] for b in pm.boxes) for j in range(q)]) + off
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim((lo[1], hi[1]) if q > 1 else (0, 1))
        unit = ["" if k == "uniform" else " (sigma)" for k in pm.latent_kinds]
        ax.set_xlabel(f"{pm.latent_labels[0]}{unit[0]}")
        if q > 1:
            ax.set_ylabel(f"{pm.latent_labels[1]}{unit[1]}")
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=label)
    fig.suptitle(title)
    return _save(fig, path, force)


def _at_results(pm: PiecewiseMap, points: list) -> list[dict]:
    """:func:`~ettcli.uncertainty.propagate.point_results` of a piecewise map, each point marked
    ``outside_domain`` (and warned about) where it lies beyond a uniform input's range: the boxes
    cover that range only, and the nearest box's map is extrapolated there."""
    from ..uncertainty.propagate import point_results
    from .piecewise import _domain_bounds

    res = point_results(pm, points)
    lo, hi = _domain_bounds(pm)
    uniform = np.asarray(pm.latent_kinds) == "uniform"
    for r, d in zip(res, points):
        z = pm.latent_of(np.asarray(d)[None])[0]
        span = np.maximum(hi - lo, 1e-300)
        out = uniform & ((z < lo - 1e-12 * span) | (z > hi + 1e-12 * span))
        r["outside_domain"] = bool(out.any())
        if out.any():
            names = ", ".join(np.asarray(pm.latent_labels)[out])
            log.warning("`at` %s: outside the range of %s, which the boxes cover; the nearest box's map is "
                        "extrapolated there", ",".join(f"{k}={x:g}" for k, x in zip(pm.variables, d)), names)
    return res

