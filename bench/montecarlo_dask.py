"""Benchmark: validate's Monte Carlo throughput on the executors of ``ettcli.montecarlo.executor``.

Trajectories of the full closed loop per second, for the same samples (one seed, cut into
chunks of ``--chunk`` samples) on

* the hand-written threads ett had before the executor layer (the baseline; its source is
  read from git at ``--baseline-commit``, skipped when git cannot give it);
* the local executor on 1 thread and on every core;
* a Dask LocalCluster of 1 and of 2 worker processes (1 thread each, on 127.0.0.1), warm:
  the workers have imported ett and heyoka; each run still installs its job (the pickled
  integrator) on every worker, as a real run does.

Printed per mode: trajectories/s (best of ``--repeat``), the per-chunk overhead of Dask
(1 worker against 1 local thread: ``T_dask / T_local - 1``, the scheduling, transfers and
job installation spread over the chunks), the scaling efficiency (rate / (workers x the
1-thread rate)), and the worker-hours 10^8 samples of this case need at the measured rate.
Every mode's outputs are checked byte-identical to the local executor's.

Last run (the README's table), on the 2-core development machine otherwise idle,
siren_lander3d, 16,384 samples in chunks of 4096, best of 2 (traj/s): threads before 1204 (1
thread) / 2185 (2); local executor 1284 / 2417; Dask LocalCluster 1368 (1 worker) / 2214 (2
workers); Dask's per-chunk overhead 0.8% (31.5 ms a chunk of 3.9 s); 10^8 samples: 21.6
core-hours at 1284 traj/s. (An earlier run under load 12-19 gave 271/440, 233/209, 191/272:
wall-clock ratios on a loaded machine are noise.)

Usage: ``python bench/montecarlo_dask.py [--case siren_lander3d] [--samples N] [--chunk 4096]``
(the default case is the comet-landing G&CNET of the paper, ``cases/siren_lander3d``).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


#: the flat modules the baseline imports -> where they live since the folder layout
_MOVED = {"_cache": "engine.cache", "_errors": "errors", "_integrators": "engine.integrators",
          "_progress": "progress", "_system": "model.system"}


def baseline_simulate(commit: str):
    """``simulate`` of ettcli/_montecarlo.py at ``commit`` (the threads before the executor), or
    None; its package-relative imports are pointed at today's modules (the folder layout moved them)."""
    import re

    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:ettcli/_montecarlo.py"], check=True,
                             capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    src = re.sub(r"from \.(_\w+) import", lambda m: f"from ettcli.{_MOVED[m.group(1)]} import", src)
    spec = importlib.util.spec_from_loader("ettcli._montecarlo_baseline", loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "ettcli"
    sys.modules[spec.name] = mod
    exec(compile(src, f"{commit}:ettcli/_montecarlo.py", "exec"), mod.__dict__)
    return mod.simulate


def best(fn, repeat: int) -> tuple[float, tuple]:
    """The shortest wall time of ``repeat`` calls of ``fn`` and the last result."""
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="siren_lander3d")
    ap.add_argument("--samples", type=int, default=None, help="default: about 4 s on one thread")
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-commit", default="77c0f9e")
    args = ap.parse_args()

    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.uncertainty.distributions import input_model
    from ettcli.montecarlo.executor import DaskExecutor, LocalExecutor
    from ettcli.montecarlo.simulate import simulate
    from ettcli.model.problem import problem_from_case
    from ettcli.montecarlo.validate import draw_samples

    case = load_case(ROOT / "cases" / args.case / "case.yaml")
    system = build_system(case)
    pb = problem_from_case(system)
    model = input_model(case.model.uncertainty, list(pb.variables), "uncertainty")
    batch = case.settings.validate_.batch_size
    cache = IntegratorCache(enabled=True)
    cores = os.cpu_count() or 1

    def mc(dev, executor):
        return simulate(system, pb, dev, cache=cache, batch=batch, executor=executor, chunk_size=args.chunk)

    # a pilot on one thread sizes the run (and builds or loads the integrator)
    _, pilot = draw_samples(model, 1, min(args.chunk, 512), args.chunk)
    t = time.perf_counter()
    mc(pilot, LocalExecutor(1))
    per = (time.perf_counter() - t) / len(pilot)
    n = args.samples or max(4 * args.chunk, int(round(4.0 / per / args.chunk)) * args.chunk)
    _, dev = draw_samples(model, case.settings.seed, n, args.chunk)
    print(f"case {args.case}: {n} samples in {-(-n // args.chunk)} chunks of {args.chunk}, batch {batch}, "
          f"{cores} cores; best of {args.repeat}")

    # every mode in each round, rounds interleaved, best of the rounds: the load of a shared
    # machine moves during the run, and the best time is the one least disturbed by it
    modes = {}
    old = baseline_simulate(args.baseline_commit)
    if old is not None:
        for th in (1, cores):
            modes[f"baseline threads (before), {th} thread(s)"] = (
                th, lambda th=th: old(system, pb, dev, cache=cache, batch=batch, threads=th))
    for th in (1, cores):
        modes[f"local executor, {th} thread(s)"] = (th, lambda th=th: mc(dev, LocalExecutor(th)))
    clusters = {w: DaskExecutor(workers=w) for w in (1, 2)}
    try:
        for w, ex in clusters.items():
            mc(dev[: args.chunk * w], ex)  # warm: the workers import ett and heyoka
            modes[f"Dask LocalCluster, {w} worker(s)"] = (w, lambda ex=ex: mc(dev, ex))
        times = {name: [] for name in modes}
        ref = mc(dev, LocalExecutor(1))
        for _ in range(args.repeat):
            for name, (_, fn) in modes.items():
                t = time.perf_counter()
                out = fn()
                times[name].append(time.perf_counter() - t)
                assert out[0].tobytes() == ref[0].tobytes() and np.array_equal(out[1], ref[1]), name
        # Dask's own per-chunk compute times (the worker's wall time inside each chunk) in one more
        # 1-worker run: overhead = the run's wall time over the summed compute, less 1
        from distributed import get_task_stream

        with get_task_stream(client=clusters[1].client) as ts:
            t = time.perf_counter()
            mc(dev, clusters[1])
            wall1 = time.perf_counter() - t
        compute = sum(ss["stop"] - ss["start"] for task in ts.data for ss in task["startstops"]
                      if ss["action"] == "compute")
    finally:
        for ex in clusters.values():
            ex.close()
            logging.getLogger("distributed").setLevel(logging.ERROR)  # a closed cluster restores INFO

    one = min(times["local executor, 1 thread(s)"])
    print(f"{'mode':44s} {'traj/s':>9s} {'vs 1 thread':>11s} {'efficiency':>10s}")
    for name, (k, _) in modes.items():
        dt = min(times[name])
        print(f"{name:44s} {n / dt:9.0f} {one / dt:11.2f} {one / dt / k:10.2f}")
    n_chunks = -(-n // args.chunk)
    print(f"Dask per-chunk overhead at chunk {args.chunk} (1 worker, its task stream): "
          f"{100 * (wall1 / compute - 1):.1f}% of a chunk's compute ({1e3 * (wall1 - compute) / n_chunks:.1f} ms "
          f"a chunk of {1e3 * compute / n_chunks:.0f} ms)")
    d2 = min(times["Dask LocalCluster, 2 worker(s)"])
    eff2 = one / d2 / 2
    rate = n / one
    print(f"10^8 samples of {args.case}: {1e8 / rate / 3600:.1f} core-hours at {rate:.0f} traj/s per core; "
          f"at the 2-worker efficiency {eff2:.2f}: {1e8 / rate / 3600 / eff2:.1f} worker-hours "
          f"(one worker process of one thread = one core)")


if __name__ == "__main__":
    main()
