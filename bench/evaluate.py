"""Benchmark: evaluating an order-4 ETT map in 6 variables on 1e6 samples, against a Monte
Carlo of the full nonlinear system on the same samples.

Measured in this one process (so the ratios compare like with like):

* ``numpy``  the chunked monomial recurrence + matrix product, one core;
* ``cfunc``  the same polynomial compiled by heyoka (``cfunc``, batch mode), one core,
             with its compile time reported separately: what ``EttMap.evaluate`` uses from
             ``COMPILE_FROM`` points on;
* ``full``   heyoka batch integrators to the event on all cores. A full 1e6-sample run of the
             2,500-parameter closed loop takes minutes, so it runs on ``--mc-samples``
             samples and its rate is extrapolated linearly (each sample is independent).

Usage: ``python bench/evaluate.py [--samples 1000000] [--mc-samples 20000]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # "one core" for the polynomial evaluation
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--mc-samples", type=int, default=20_000)
    args = ap.parse_args()

    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.uncertainty.distributions import input_model
    from ettcli.engine.expansion import expand
    from ettcli.montecarlo.simulate import simulate

    case = load_case(ROOT / "cases" / "siren_lander3d" / "case.yaml")
    c = case.model
    c.expansion.variables = ["x", "y", "z", "vx", "vy", "vz"]
    c.uncertainty = None
    system = build_system(case)
    cache = IntegratorCache()
    t = time.perf_counter()
    m = expand(system, cache)
    t_expand = time.perf_counter() - t
    from ettcli.io.config import validate_uncertainty

    unc = validate_uncertainty({v: {"distribution": "uniform", "half_width": 0.005} for v in m.variables}, "bench")
    model = input_model(unc, m.variables, "bench")
    _, d = model.sample(np.random.default_rng(1), args.samples)
    print(f"map: {len(m.outputs)} outputs, {len(m.variables)} variables, order {m.order}, "
          f"{m.coefficients.shape[1]} terms (expanded in {t_expand:.1f} s)")

    from ettcli.engine.ettmap import compile_polynomial

    t = time.perf_counter()
    v_np = m.basis.evaluate(m.coefficients, d)
    t_np = time.perf_counter() - t

    t = time.perf_counter()
    cf = compile_polynomial(m.coefficients, m.basis)
    t_cf_build = time.perf_counter() - t
    dT = np.ascontiguousarray(d.T)
    t = time.perf_counter()
    v_cf = cf(dT).T
    t_cf = time.perf_counter() - t

    n_mc = min(args.mc_samples, args.samples)
    t = time.perf_counter()
    from ettcli.model.problem import problem_from_case

    problem = problem_from_case(system)
    v_mc, hit = simulate(system, problem, d[:n_mc], cache=cache, threads=os.cpu_count())
    t_mc = (time.perf_counter() - t) * args.samples / n_mc
    err = np.abs(v_np[:n_mc][hit] - v_mc[hit]).max()

    print(f"numpy evaluation  : {t_np:8.3f} s per {args.samples:.0e} samples (one core)   ratio 1 (baseline)")
    print(f"cfunc evaluation  : {t_cf:8.3f} s per {args.samples:.0e} samples (one core)   ratio {t_cf / t_np:.2f}"
          f"   (+ {t_cf_build:.1f} s to compile; agrees with numpy to {np.abs(v_cf - v_np).max():.1e})")
    print(f"full Monte Carlo  : {t_mc:8.1f} s per {args.samples:.0e} samples ({os.cpu_count()} cores, extrapolated "
          f"from {n_mc})   ratio {t_mc / t_np:.0f}")
    print(f"max |ETT - MC| on the {int(hit.sum())} Monte Carlo samples: {err:.2e}")


if __name__ == "__main__":
    main()
