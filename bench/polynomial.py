"""Benchmark: ett's numpy polynomial algebra against DACE (daceypy) for the event inversion.

On the bench case's (d, dt) state polynomials (4 variables + dt, order 4) both do the same
work: compose the event function, solve it for dt(d), substitute into the states. Printed:
time per inversion for each (median of repeats, same process) and their ratio, and the
largest coefficient difference.

Usage: ``python bench/polynomial.py [--case cases/siren_lander3d/case.yaml] [--repeat 50]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(ROOT / "cases" / "siren_lander3d" / "case.yaml"))
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()

    from daceypy import DA, array

    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.engine.expansion import make_flow
    from ettcli.engine.integrators import find_event
    from ettcli.algebra.map_inversion import solve_implicit
    from ettcli.algebra.polynomial import basis

    case = load_case(args.case)
    system = build_system(case)
    names = list(case.model.expansion.variables)
    m, k = len(names), case.model.expansion.order
    cache = IntegratorCache()
    from ettcli.model.problem import problem_from_case

    problem = problem_from_case(system)
    t_event, _ = find_event(system, problem, cache)
    flow, _, _ = make_flow(system, problem, cache, "directional")
    flow.propagate_to(t_event)
    X = flow.state_time_polys()  # (n_states, basis(m+1, k))
    iz = system.state_names.index("z")  # the bench case's event is z - h
    big, small = basis(m + 1, k), basis(m, k)

    def ett_numpy():
        G = X[iz].copy()
        G[0] = 0.0
        dt = solve_implicit(G[None], m, k)[0]
        return big.compose(X, np.vstack([small.identity(), dt[None]]), small)

    DA.init(k, m + 1)
    das = []
    for row in X:
        p = DA(0.0)
        for c, e in zip(row, big.exponents):
            if c != 0.0:
                term = DA(float(c))
                for var, power in enumerate(e):
                    for _ in range(int(power)):
                        term = term * DA(var + 1)
                p = p + term
        das.append(p)
    Xda = array(das)

    def dace():
        g = Xda[iz] - Xda[iz].cons()
        M = array([DA(i + 1) for i in range(m)] + [g])
        dt = M.invert()[m].plug(m + 1, 0.0)
        return Xda.eval(array([DA(i + 1) for i in range(m)] + [dt]))

    def timeit(fn):
        ts = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            out = fn()
            ts.append(time.perf_counter() - t)
        return statistics.median(ts), out

    t_np, out_np = timeit(ett_numpy)
    t_da, out_da = timeit(dace)
    diff = 0.0
    for i in range(len(out_np)):
        for t, e in enumerate(small.exponents):
            diff = max(diff, abs(out_np[i, t] - out_da[i].getCoefficient(list(map(int, e)) + [0])))
    scale = np.abs(out_np).max()
    print(f"case: {args.case}  ({m} variables + dt, order {k})")
    print(f"dace (baseline) : {t_da * 1e3:8.2f} ms per inversion")
    print(f"ett numpy       : {t_np * 1e3:8.2f} ms per inversion   ratio {t_np / t_da:5.2f}")
    print(f"max |difference| / max |coefficient| = {diff / scale:.1e}")


if __name__ == "__main__":
    main()
