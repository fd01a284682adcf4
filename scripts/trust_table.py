"""The trust estimate against the exact RMS error of the map, on many cases and orders.

Prints the markdown tables of docs/trust.md ("How good it is"): for each case and each order
k = 3..6, the ratio estimate / measured of every informative output, for the estimator ett
uses (ettcli.uncertainty.trust) and for the alternatives that were tried in its place. The measured error
is the same as in tests/test_trust_accuracy.py: the exact RMS of ``map - truth`` over the input
distribution by tensor Gauss quadrature, the truth from direct integration at every node (a
closed form for the harmonic oscillator, the boundary-value problem re-solved at every node for
lv_classical). Each case is expanded once at order 7; the order-k maps are its truncations (the
Taylor coefficients of order <= k do not depend on the expansion order), so ``r_(k+1)``, the
first neglected order, is known too and shown as the ideal a rate estimate aims at.

Run: ``make trust-table`` (about 12 minutes on one core; ``--cases`` picks a subset).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the test's quadrature and harmonic closed form

from conftest import harmonic  # noqa: E402
from test_trust_accuracy import HARMONIC_UNC, gauss_nodes, harmonic_truth  # noqa: E402

from ettcli import build_system, expand, load_case  # noqa: E402
from ettcli.engine.cache import IntegratorCache  # noqa: E402
from ettcli.io.config import validate_uncertainty  # noqa: E402
from ettcli.uncertainty.distributions import input_model  # noqa: E402
from ettcli.uncertainty.moments import homogeneous_rms, moments  # noqa: E402
from ettcli.montecarlo.simulate import simulate  # noqa: E402
from ettcli.model.problem import problem_from_case  # noqa: E402
from ettcli.uncertainty.trust import trust_estimate  # noqa: E402
from ettcli.montecarlo.validate import simulate_segmented  # noqa: E402

ORDERS = (3, 4, 5, 6)
K = 7  # the expansion order: r_(k+1) for every k in ORDERS
#: case -> (file under cases/, nodes per variable, in tests/test_trust_accuracy.py at order).
#: q >= k + 2 integrates the square of the leading error term (degree 2k + 2) exactly; the wide
#: pendulum (not polynomial-like over +-0.8 rad) gets more. A coarser rule (q - 2) is run too.
CASES = {
    "harmonic": (None, 12, "4"),
    "kepler_sphere": ("kepler_sphere/case.yaml", 8, "4 (2.5x), 5"),
    "siren_lander": ("siren_lander/case.yaml", 8, "4 (2.5x)"),
    "binary_asteroid": ("binary_asteroid/land.yaml", 10, "4"),
    "pendulum_wide": ("pendulum_wide/case.yaml", 16, "-"),
    "lv_classical": ("lv_classical/case.yaml", 8, "-"),
    "siren_lander3d": ("siren_lander3d/case.yaml", 8, "-"),
}


# ---------------------------------------------------------------------------- rate estimates
# r[j] = sqrt(E[P_j^2]), j = 0..k; each returns the estimate of the RMS truncation error.
def rate_max(r, k):  # what ettcli.uncertainty.trust does
    return max((r[k] / r[j]) ** (1.0 / (k - j)) for j in range(1, k) if r[j] > 0)


def est_ett(r, k):
    return r[k] * rate_max(r, k)


def est_last(r, k):  # the rate of the last two orders only
    return r[k] ** 2 / r[k - 1]


def est_parity(r, k):  # the rate between orders of the same parity
    return r[k] * math.sqrt(r[k] / r[k - 2])


def est_fit(r, k, lo=1):  # least-squares line through log r_j, j = lo..k, extrapolated to k + 1
    j = np.arange(lo, k + 1)
    b, a = np.polyfit(j, np.log(r[lo:k + 1]), 1)
    return math.exp(a + b * (k + 1))


def est_fit3(r, k):  # the same through the last three orders
    return est_fit(r, k, k - 2)


def est_geomean(r, k):  # the geometric mean of ett's candidate rates instead of their maximum
    c = [(r[k] / r[j]) ** (1.0 / (k - j)) for j in range(1, k) if r[j] > 0]
    return r[k] * math.exp(np.mean(np.log(c)))


def est_allpairs(r, k):  # the largest rate between any two orders <= k (more conservative)
    return r[k] * max((r[b] / r[a]) ** (1.0 / (b - a)) for a in range(1, k) for b in range(a + 1, k + 1) if r[a] > 0)


def est_tail(r, k):  # ett's estimate times the geometric tail sum 1 / sqrt(1 - rho^2)
    rho = rate_max(r, k)
    return est_ett(r, k) / math.sqrt(1 - rho**2) if rho < 1 else math.inf


def est_domb_sykes(r, k):  # the ratio r_j / r_(j-1) extrapolated linearly in 1/j, never below ett's
    a, b = r[k] / r[k - 1], r[k - 1] / r[k - 2]
    return r[k] * max(rate_max(r, k), a + max(0.0, a - b) * (k - 1) / (k + 1))


def ideal(r, k):  # the first neglected order itself, which every rate estimate aims at
    return r[k + 1]


ESTIMATES = {"ett (max rate)": est_ett, "last two orders": est_last, "same parity": est_parity,
             "log-linear fit, all orders": est_fit, "log-linear fit, last 3": est_fit3,
             "geometric mean of rates": est_geomean, "max over all pairs": est_allpairs,
             "ett x geometric tail": est_tail, "Domb-Sykes ratio extrapolation": est_domb_sykes,
             "r_(k+1) (ideal)": ideal}


# ---------------------------------------------------------------------------- measurement
def collect(name: str) -> dict:
    path, q, _ = CASES[name]
    t0 = time.perf_counter()
    if path is None:
        tmp = Path(tempfile.mkdtemp()) / "case.yaml"
        tmp.write_text(yaml.safe_dump(harmonic(uncertainty=HARMONIC_UNC), sort_keys=False))
        case, unc = load_case(tmp), validate_uncertainty(HARMONIC_UNC, "u")
    else:
        case = load_case(ROOT / "cases" / path)
        unc = case.model.uncertainty
    system = build_system(case)
    cache = IntegratorCache(enabled=False)
    problem = problem_from_case(system)
    problem.order = K
    m = expand(system, cache, problem=problem)
    model = input_model(unc, m.variables, "u")

    def truth(d):
        if path is None:
            return harmonic_truth(d)
        if system.problem.segmented is not None:
            out, hit = simulate_segmented(system, m, d, cache, None)
        else:
            pb = problem_from_case(system)
            pb.variables, pb.outputs = list(m.variables), list(m.outputs)
            out, hit = simulate(system, pb, d, cache=cache)
        if not hit.all():
            raise SystemExit(f"{name}: {int((~hit).sum())} quadrature nodes missed the event")
        return out

    std = moments(m.coefficients, m.basis, model, max_moment=2)["std"]
    free = [i for i in range(len(m.outputs)) if std[i] > 1e-12 * (1.0 + abs(m.nominal_outputs[i]))]
    r = homogeneous_rms(m.coefficients, m.basis, model)
    rules = {}
    for qq in (q, q - 2):
        d, w = gauss_nodes(model, qq)
        rules[qq] = (d, w, truth(d))
    measured, coarse_diff, library = {}, {}, {}
    for k in ORDERS:
        mk = m.truncated(k)
        rms = {}
        for qq, (d, w, F) in rules.items():
            rms[qq] = np.sqrt(w @ (mk.evaluate(d) - F) ** 2)
        measured[k] = rms[q]
        coarse_diff[k] = float(np.max(np.abs(rms[q - 2][free] / rms[q][free] - 1)))
        mom = moments(mk.coefficients, mk.basis, model, max_moment=2)
        library[k] = np.array(trust_estimate(mk.coefficients, mk.basis, model, mom["std"])["estimated_truncation_rms"])
    for k in ORDERS:  # the script's copy of ett's estimator is the library's
        mine = np.array([est_ett(r[i], k) for i in free])
        assert np.allclose(mine, library[k][free], rtol=1e-12), (name, k, mine, library[k][free])
    return {"name": name, "outputs": [m.outputs[i] for i in free], "r": r[free], "measured": {k: v[free] for k, v in
            measured.items()}, "coarse_diff": coarse_diff, "seconds": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    args = ap.parse_args()
    names = args.cases.split(",")
    runs = []
    for n in names:
        runs.append(collect(n))
        print(f"# {n}: {runs[-1]['seconds']:.0f} s; quadrature q vs q - 2 nodes: max relative difference "
              + ", ".join(f"k={k} {v:.1e}" for k, v in runs[-1]["coarse_diff"].items()), file=sys.stderr, flush=True)
    print("ett's estimate / measured RMS error, per informative output (bold: beyond a factor 2):\n")
    print("| case | in the test at order | " + " | ".join(f"order {k}" for k in ORDERS) + " |")
    print("|---|---|" + "---|" * len(ORDERS))
    for R in runs:
        cells = []
        for k in ORDERS:
            rat = [est_ett(R["r"][i], k) / R["measured"][k][i] for i in range(len(R["outputs"]))]
            cells.append(", ".join(f"{o} **{x:.2f}**" if not 0.5 < x < 2 else f"{o} {x:.2f}"
                                   for o, x in zip(R["outputs"], rat)))
        print(f"| {R['name']} | {CASES[R['name']][2]} | " + " | ".join(cells) + " |")
    print("\nEvery estimate tried, over all these cases, outputs and orders "
          f"({sum(len(R['outputs']) for R in runs) * len(ORDERS)} ratios estimate / measured):\n")
    print("| estimate | within 2x | more than 2x low | more than 2x high | lowest | highest | RMS of log2(ratio) |")
    print("|---|---|---|---|---|---|---|")
    for label, f in ESTIMATES.items():
        v = np.array([f(R["r"][i], k) / R["measured"][k][i] for R in runs for k in ORDERS
                      for i in range(len(R["outputs"]))])
        lv = np.log2(v)
        print(f"| {label} | {np.mean((v > 0.5) & (v < 2)):.0%} | {int(np.sum(v <= 0.5))} | {int(np.sum(v >= 2))} | "
              f"{v.min():.2f} | {v.max():.3g} | {np.sqrt(np.mean(lv ** 2)):.2f} |")


if __name__ == "__main__":
    main()
