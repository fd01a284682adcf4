"""The start-date summary of every hunting season of the two-season LV problem (make demo).

For each season start (an ETT file from ``ett expand``, the JSON of ``ett validate --at
x=0.05,y=0.08 --json-file`` and its ``--save-samples`` file) this writes, to one JSON file:

- the nominal start date and its change for +50 hares / +80 lynx, from the ETT and from the
  re-solved boundary-value problem (validate's ``at`` reference);
- the exact mean, standard deviation and skewness of the start date under the file's
  uncertainty (moments of the order-4 polynomial), and the trust figure of ``t``;
- the Monte Carlo's mean, standard deviation and standard error (validate's re-solved samples);
- a histogram of the start date: the Monte Carlo against the ETT evaluated at *independent*
  draws (another seed), with the two-sample Kolmogorov-Smirnov distance and its asymptotic
  p-value, so agreement is not an artefact of evaluating both at the same points.

Usage: python seasons_report.py OUT.json PLOTS_DIR SEASON_TAG ETT.h5 VALIDATE.json SAMPLES.h5 [...]
(one group of four per season, e.g. ``1 ett_1.h5 validate_1.json samples_1.h5``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

DELTA = {"x": 0.05, "y": 0.08}  # +50 hares, +80 lynx (thousands)
INDEPENDENT_SEED = 777  # the ETT histogram's draws: not validate's seed


def ks_two_sample(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """The two-sample Kolmogorov-Smirnov distance ``D`` and its asymptotic p-value
    (Stephens' correction of the Kolmogorov series, as in Numerical Recipes' ``kstwo``)."""
    a, b = np.sort(a), np.sort(b)
    grid = np.r_[a, b]
    d = float(np.max(np.abs(np.searchsorted(a, grid, side="right") / a.size
                            - np.searchsorted(b, grid, side="right") / b.size)))
    ne = a.size * b.size / (a.size + b.size)
    lam = (np.sqrt(ne) + 0.12 + 0.11 / np.sqrt(ne)) * d
    if lam < 1e-3:
        return d, 1.0
    k = np.arange(1, 101)
    p = float(2.0 * np.sum((-1.0) ** (k - 1) * np.exp(-2.0 * k**2 * lam**2)))
    return d, min(max(p, 0.0), 1.0)


def season(tag: str, ett_file: str, validate_json: str, samples_file: str, plots: Path) -> dict:
    """The summary of one season start (see the module docstring)."""
    import h5py

    from ettcli.uncertainty.distributions import input_model
    from ettcli.io.ettfile import read_ett
    from ettcli.uncertainty.moments import moments
    from ettcli.figures import _mpl

    ett = read_ett(ett_file)
    v = json.loads(Path(validate_json).read_text())
    i = ett.outputs.index("t")
    model = input_model(ett.uncertainty, list(ett.variables), "/uncertainty")
    m3 = moments(ett.coefficients[i : i + 1], ett.basis, model, max_moment=3)
    d = np.array([[DELTA[n] for n in ett.variables]])
    at = [a for a in v["at"] if all(abs(a["deviation"][n] - DELTA[n]) < 1e-15 for n in ett.variables)][0]
    t0 = float(ett.nominal_outputs[i])
    with h5py.File(samples_file, "r") as f:
        mc_t = np.asarray(f["monte_carlo"])[np.asarray(f["reached"]), i]
    _, dz = model.sample(np.random.default_rng(INDEPENDENT_SEED), mc_t.size)
    ett_t = ett.evaluate(dz)[:, i]
    ks_d, ks_p = ks_two_sample(mc_t, ett_t)
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6, 4))
    days = 365.25
    bins = np.linspace(min(mc_t.min(), ett_t.min()), max(mc_t.max(), ett_t.max()), 40)
    ax.hist((mc_t - t0) * days, bins=(bins - t0) * days, density=True, alpha=0.35,
            label=f"Monte Carlo: {mc_t.size} re-solved BVPs")
    ax.hist((ett_t - t0) * days, bins=(bins - t0) * days, density=True, histtype="step", lw=1.5, color="tab:red",
            label=f"ETT at {ett_t.size} independent draws")
    ax.set_xlabel(f"start of season {tag} - nominal ({t0:.4f} years since 1920) [days]")
    ax.set_ylabel("density")
    ax.set_title(f"season {tag}: std {float(m3['std'][0]) * days:.2f} days, skewness {float(m3['skewness'][0]):.3f} "
                 f"(exact); KS p = {ks_p:.2f}", fontsize=10)
    ax.legend(fontsize=8)
    plots.mkdir(parents=True, exist_ok=True)
    png = plots / f"season_{tag}_start.png"
    fig.savefig(png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    mc = v["mc"]
    return {
        "season": tag, "ett_file": str(ett_file), "nominal_start": t0,
        "delay_ett": float(ett.evaluate(d)[0, i] - t0), "delay_resolved": float(at["reference"][i] - t0),
        "mean": float(m3["mean"][0]), "std": float(m3["std"][0]), "skewness": float(m3["skewness"][0]),
        "trust_relative_to_std": v["trust"]["relative_to_std"][i],
        "mc_samples": int(mc_t.size), "mc_mean": mc["mean"][i], "mc_std": mc["std"][i], "mc_mean_se": mc["mean_se"][i],
        "mean_z": v["mean_z"][i], "max_abs_error": v["max_abs_error"][i],
        "ks_distance": ks_d, "ks_p_value": ks_p, "histogram": str(png),
    }


def main(argv: list[str]) -> None:
    """``OUT.json PLOTS_DIR`` then groups of ``TAG ETT.h5 VALIDATE.json SAMPLES.h5``."""
    if len(argv) < 6 or (len(argv) - 2) % 4:
        raise SystemExit("usage: seasons_report.py OUT.json PLOTS_DIR (TAG ETT.h5 VALIDATE.json SAMPLES.h5)...")
    out, plots, rest = Path(argv[0]), Path(argv[1]), argv[2:]
    rows = [season(*rest[j : j + 4], plots) for j in range(0, len(rest), 4)]
    out.write_text(json.dumps({"seasons": rows}, indent=2) + "\n")
    for r in rows:
        print(f"season {r['season']}: starts {r['nominal_start']:.4f} (years since 1920); +50 hares/+80 lynx: "
              f"{r['delay_ett']:+.5f} y = {r['delay_ett'] * 365.25:+.1f} days (re-solved {r['delay_resolved']:+.5f}); "
              f"std {r['std']:.5f} y = {r['std'] * 365.25:.1f} days, skewness {r['skewness']:+.3f}; "
              f"MC mean z {r['mean_z']:+.2f}, KS p {r['ks_p_value']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
