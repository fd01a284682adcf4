"""Whether any polynomial of order k represents the gate crossing over the ETT box: least squares
on Monte Carlo flights of the full closed loop, scored on other flights.

A single map of order k can only be as good as the best polynomial of order k. This script fits,
for each output and each order, the polynomial of that order in the six start deviations that is
best in least squares on the first ``--fit-fraction`` of the flights of a ``ett validate
--save-samples`` file, and scores it on the remaining flights (held out: a fit with 924 terms at
order 6 could otherwise follow the flights it was fitted to). Printed per output: its std over the
held-out flights, the rms residual of each order's best fit there (also as a fraction of that
std: 1 is no better than the mean) and the rms error of the file's own map (the ETT, evaluated
by validate at the same starts). Then P(distance < level) for the crossing point (y, z) on the
held-out flights: the Monte Carlo's, each fit's, and the map's.

If the best order-4 fit leaves most of an output's spread unexplained, no order-4 map can hold
over that box, however it is computed: the crossing point is not that smooth a function of the
start there, and only sub-domains small enough for it to be can be mapped. If the best fit is
good where the map is not, the map's Taylor series, not the polynomial order, is what fails.

Usage: ``python cases/drone_racing/polynomial_fit.py results/drone_racing/samples.h5
[--orders 2,4,6] [--levels 0.1,0.005] [--json-file F]``
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import h5py
import numpy as np


def _names(ds) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in ds[()]]


def read_samples(path: Path) -> dict:
    """The reached flights of a ``validate --save-samples`` file: deviations, the Monte
    Carlo's outputs and the map's at the same starts, and the output names."""
    with h5py.File(path, "r") as f:
        reached = np.asarray(f["reached"][()], dtype=bool)
        out = {"deviations": np.asarray(f["deviations"][()], dtype=float)[reached],
               "monte_carlo": np.asarray(f["monte_carlo"][()], dtype=float)[reached],
               "ett": np.asarray(f["ett"][()], dtype=float)[reached],
               "outputs": _names(f["outputs"]), "variables": _names(f["variables"]),
               "missed": int(np.sum(~reached))}
    return out


def design(deviations: np.ndarray, order: int, scale: np.ndarray) -> np.ndarray:
    """The monomials of total degree <= ``order`` (ett's graded basis) at ``deviations / scale``."""
    from ettcli.algebra.polynomial import basis

    s = deviations / scale
    exps = basis(s.shape[1], order).exponents
    return np.prod(s[:, None, :] ** exps[None, :, :], axis=2)


def best_fits(samples: dict, orders, fit_fraction: float = 0.7) -> dict:
    """Each order's least-squares polynomial of every output, fitted on the first
    ``fit_fraction`` of the flights and evaluated on the rest (see the module docstring)."""
    d, mc = samples["deviations"], samples["monte_carlo"]
    n = len(d)
    n_fit = int(round(fit_fraction * n))
    if not 0 < n_fit < n:
        raise SystemExit(f"--fit-fraction {fit_fraction}: leaves no flights to fit or none to score ({n} flights)")
    scale = np.abs(d).max(axis=0)
    scale[scale == 0] = 1.0
    fits = {}
    for k in orders:
        A = design(d, k, scale)
        if A.shape[1] > n_fit:
            raise SystemExit(f"order {k}: {A.shape[1]} terms, more than the {n_fit} flights to fit them on")
        coef, *_ = np.linalg.lstsq(A[:n_fit], mc[:n_fit], rcond=None)
        fits[k] = {"terms": int(A.shape[1]), "held_out": A[n_fit:] @ coef}
    return {"n_fit": n_fit, "n_held_out": n - n_fit, "fits": fits, "truth": mc[n_fit:],
            "ett": samples["ett"][n_fit:]}


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def report(samples: dict, orders, levels, fit_fraction: float = 0.7) -> dict:
    """The figures the module docstring names, as a dict."""
    r = best_fits(samples, orders, fit_fraction)
    truth, names = r["truth"], samples["outputs"]
    rows = []
    for j, name in enumerate(names):
        std = float(np.std(truth[:, j]))
        row = {"output": name, "std": std, "ett_rms_error": _rms(r["ett"][:, j] - truth[:, j]), "fit_rms_residual": {}}
        for k, fit in r["fits"].items():
            row["fit_rms_residual"][str(k)] = _rms(fit["held_out"][:, j] - truth[:, j])
        rows.append(row)
    probs = []
    if "y" in names and "z" in names:
        iy, iz = names.index("y"), names.index("z")

        def dist(v):
            return np.hypot(v[:, iy], v[:, iz])

        for lev in levels:
            probs.append({"level": lev, "monte_carlo": float(np.mean(dist(truth) < lev)),
                          "ett": float(np.mean(dist(r["ett"]) < lev)),
                          "fits": {str(k): float(np.mean(dist(f["held_out"]) < lev)) for k, f in r["fits"].items()}})
    return {"flights": len(samples["deviations"]) + samples["missed"], "missed": samples["missed"],
            "fitted_on": r["n_fit"], "scored_on": r["n_held_out"],
            "terms": {str(k): f["terms"] for k, f in r["fits"].items()}, "outputs": rows, "distance": probs}


def _print(rep: dict) -> None:
    orders = list(rep["terms"])
    print(f"{rep['flights']} flights ({rep['missed']} missed the gate), best polynomial fits on {rep['fitted_on']}, "
          f"scored on the other {rep['scored_on']}")
    head = "".join(f"   order {k} ({rep['terms'][k]} terms)" for k in orders)
    print(f"  output          std{head}      the map (ETT)")
    for row in rep["outputs"]:
        std = row["std"]
        cells = "".join(f"   {row['fit_rms_residual'][k]:10.3g} ({row['fit_rms_residual'][k] / std:4.2f})"
                        for k in orders)
        print(f"  {row['output']:<6} {std:10.3g}{cells}   {row['ett_rms_error']:10.3g} "
              f"({row['ett_rms_error'] / std:.2g})")
    print("  rms residual on the held-out flights (as a fraction of the output's std there)")
    for p in rep["distance"]:
        fits = ", ".join(f"order-{k} fit {v:.4f}" for k, v in p["fits"].items())
        print(f"  P[distance < {p['level']:g}] on the held-out flights: Monte Carlo {p['monte_carlo']:.4f}, {fits}, "
              f"the map {p['ett']:.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("samples", type=Path, help="an `ett validate --save-samples` file")
    ap.add_argument("--orders", default="2,4,6")
    ap.add_argument("--levels", default="0.1,0.005", help="distances (m) for P(distance to the centre < level)")
    ap.add_argument("--fit-fraction", type=float, default=0.7)
    ap.add_argument("--json-file", type=Path, default=None)
    a = ap.parse_args()
    orders = [int(k) for k in a.orders.split(",")]
    levels = [float(v) for v in a.levels.split(",")]
    if any(k < 0 for k in orders) or not all(math.isfinite(v) and v > 0 for v in levels):
        raise SystemExit("--orders must be >= 0 and --levels positive distances")
    rep = report(read_samples(a.samples), orders, levels, a.fit_fraction)
    _print(rep)
    if a.json_file is not None:
        a.json_file.write_text(json.dumps(rep, indent=1) + "\n")


if __name__ == "__main__":
    main()
