"""Benchmark: solved optimal trajectories per second per core of ``ett generate``
(Hermite-Simpson collocation + IPOPT with continuation warm starts and, by default, a second
cold start per problem: ``multistart``; ettcli/generators/collocation.py).

On the drone-racing case's problem (16 states, 4 controls, 30 intervals: 1,221 NLP variables),
from ``--trajectories`` initial states drawn in the case's box. One process, one thread
(OMP_NUM_THREADS=1, set before CasADi loads): "per core" is the solved count over the
process's CPU time, which does not depend on what else the machine runs; the wall-clock rate is
printed too. The NLP build (once per process) is timed apart. The headline is ``solve_many``
with the case's specification, as ``ett generate`` solves (the chain in pieces of 50; the drone
case's is the warm-started chain alone, ``multistart: false``). Also printed: ``multistart``
(each problem warm- and cold-started, the cheaper kept: the generator's default; run apart when
the case turns it off), the warm-started chain alone in one piece, how often the cold start
found the cheaper optimum, and the cold-start
rate (every problem from the straight-line guess, no continuation) on the first ``--cold``
problems, the failure count and the IPOPT iterations.

With ``--workers N``, also ``solve_many`` (the continuation chain in pieces of 50, as
``ett generate`` solves it) in this process and on a Dask LocalCluster of N processes (``ett
generate --workers N``): wall-clock times, the speed-up, and whether the solutions are identical.

Usage: ``python bench/collocation.py [--trajectories 100] [--cold 10] [--seed 1] [--workers 2]``
Goal (issue 14): >= 2 solved trajectories per second per core.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(ROOT / "cases" / "drone_racing" / "case.yaml"))
    ap.add_argument("--trajectories", type=int, default=100)
    ap.add_argument("--cold", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=0, help="also time the chain's pieces on N Dask processes")
    args = ap.parse_args()

    from ettcli import load_case
    from ettcli.generators import collocation as C

    case = load_case(args.case)
    spec = C.collocation_spec(case)
    x0s = C.sample_initial_states(case, spec, args.trajectories, args.seed)

    c0, w0 = time.process_time(), time.perf_counter()
    hs = C.HermiteSimpson(case, spec)
    build_cpu, build_wall = time.process_time() - c0, time.perf_counter() - w0

    c0, w0 = time.process_time(), time.perf_counter()
    generated = C.solve_many(case, spec, x0s)
    gen_cpu, gen_wall = time.process_time() - c0, time.perf_counter() - w0
    if spec.multistart:
        both, both_cpu, both_wall = generated, gen_cpu, gen_wall
    else:  # the generator's default, for the comparison of the optima
        spec_ms = spec.model_copy(update={"multistart": True})
        c0, w0 = time.process_time(), time.perf_counter()
        both = C.solve_many(case, spec_ms, x0s)
        both_cpu, both_wall = time.process_time() - c0, time.perf_counter() - w0

    order = C.continuation_order(x0s, hs.sx)
    kept, failed, its = [], 0, []
    c0, w0 = time.process_time(), time.perf_counter()
    warm = None
    for i in order:
        s = hs.solve(x0s[i], warm)
        if not s.ok and warm is not None:
            s = hs.solve(x0s[i], None)
        if s.ok:
            kept.append(s)
            warm = s
            its.append(s.iterations)
        else:
            failed += 1
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0

    c0 = time.process_time()
    cold = [hs.solve(x0s[i]) for i in order[: args.cold]]
    cold_cpu = time.process_time() - c0
    cold_ok = sum(s.ok for s in cold)

    print(f"case {case.name}: {hs.n} states, {hs.m} controls, {spec.intervals} intervals, "
          f"{len(hs.lbz)} NLP variables, {hs.ng} constraints")
    print(f"NLP build: {build_cpu:.2f} s CPU ({build_wall:.2f} s wall), once per process")
    n_gen = len(generated.solutions)
    print(f"ett generate (multistart {spec.multistart}): {n_gen} solved, {len(generated.failures)} failed of "
          f"{args.trajectories}; {gen_cpu:.2f} s CPU, {gen_wall:.2f} s wall (its NLP build included)")
    print(f"  {n_gen / gen_cpu:.2f} solved trajectories per second per core (CPU time; goal >= 2); "
          f"{n_gen / gen_wall:.2f} per second wall clock")
    if both is not generated:
        n_both = len(both.solutions)
        print(f"multistart (warm and cold, the cheaper kept; the generator's default): {n_both} solved, "
              f"{len(both.failures)} failed; {n_both / both_cpu:.2f} solved per second per core, "
              f"{n_both / both_wall:.2f} wall clock")
    warm_cost = {tuple(s.x0): s.cost for s in kept}
    pairs = [(g.cost, warm_cost[tuple(g.x0)]) for g in both.solutions if tuple(g.x0) in warm_cost]
    cheaper = sum(a < b * (1 - 1e-6) for a, b in pairs)
    dearer = sum(a > b * (1 + 1e-6) for a, b in pairs)
    worst = max((b / a - 1 for a, b in pairs), default=0.0)
    print(f"  multistart against the warm-started chain alone: cheaper at {cheaper}, costlier at {dearer} of {len(pairs)} "
          f"starts (the chain alone up to {worst:.1%} costlier)")
    print(f"warm-started chain alone (multistart false): {len(kept)} solved, {failed} failed of {args.trajectories}; "
          f"{cpu:.2f} s CPU, {wall:.2f} s wall; IPOPT iterations median {statistics.median(its) if its else 0:g}, "
          f"max {max(its) if its else 0}")
    print(f"  {len(kept) / cpu:.2f} solved trajectories per second per core (CPU time; goal >= 2); "
          f"{len(kept) / wall:.2f} per second wall clock")
    print(f"cold starts: {cold_ok} of {len(cold)} solved, {cold_ok / cold_cpu:.2f} per second per core")
    if args.workers:
        from ettcli.montecarlo.executor import DaskExecutor

        w0 = time.perf_counter()
        serial = C.solve_many(case, spec, x0s)
        t_serial = time.perf_counter() - w0
        with DaskExecutor(workers=args.workers) as ex:
            ex.client.wait_for_workers(args.workers)
            w0 = time.perf_counter()
            par = C.solve_many(case, spec, x0s, executor=ex)
            t_par = time.perf_counter() - w0
        same = len(serial.solutions) == len(par.solutions) and all(
            (a.x == b.x).all() and (a.u == b.u).all() for a, b in zip(serial.solutions, par.solutions))
        print(f"pieces of {C.CHAIN_PIECE}: in this process {t_serial:.2f} s wall ({len(serial.solutions) / t_serial:.2f} "
              f"solved per second); on {args.workers} Dask processes {t_par:.2f} s ({len(par.solutions) / t_par:.2f} "
              f"per second; each builds its NLP); speed-up {t_serial / t_par:.2f}; identical solutions: {same}")


if __name__ == "__main__":
    main()
