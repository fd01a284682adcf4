"""BGOE speed on the comet case: (state -> optimal control) pairs per second.

    python bench/bgoe.py [--arcs 512] [--points N] [--tolerance TOL] [--threads 1,2] [--workers 2]

The generator of ``cases/comet_67p/gcnet.yaml`` (``training.data.generator``: the 262-mascon
field, 3000 s arcs stopped where they leave the region above the site's tangent plane), with
``--arcs``, ``--points`` (points per arc) and ``--tolerance`` overriding its spec. The
Pontryagin system is built and compiled once (reported apart, not counted in the rate); then
``ettcli.generators.bgoe.generate`` runs on a local executor with each thread count in
``--threads``, then on a Dask LocalCluster of each process count in ``--workers`` (the
cluster's start is reported apart; the job's shipping to the workers is inside the rate), in
this process one after the other, each writing the same file (checked). Printed: pairs,
arcs, seconds and pairs per second per executor, and the speed-up over the first. Goal
(issue 13): >= 1e5 pairs/s on the 2-core machine.
"""

from __future__ import annotations

import argparse
import hashlib
import tempfile
import time
from pathlib import Path

from ettcli.generators import bgoe as _bgoe
from ettcli.io.case import load_case
from ettcli.io.config import validate_model
from ettcli.montecarlo.executor import DaskExecutor, LocalExecutor

ROOT = Path(__file__).resolve().parents[1]


def _datasets_sha(path: Path) -> str:
    import h5py

    h = hashlib.sha256()
    with h5py.File(path, "r") as f:
        for name in ("inputs", "outputs", "costates", "arc", "t"):
            h.update(f[name][()].tobytes())
    return h.hexdigest()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arcs", type=int, default=512)
    ap.add_argument("--points", type=int, default=None, help="points per arc (default: the case's)")
    ap.add_argument("--tolerance", type=float, default=None, help="integrator tolerance (default: the case's)")
    ap.add_argument("--threads", default="1,2", help="comma-separated local thread counts")
    ap.add_argument("--workers", default="", help="comma-separated Dask process counts (default: none)")
    ap.add_argument("--chunk-arcs", type=int, default=64, help="draws per executor chunk (generate's default)")
    a = ap.parse_args()
    case = load_case(ROOT / "cases" / "comet_67p" / "gcnet.yaml")
    block = dict(case.model.training["data"]["generator"])
    block["arcs"] = a.arcs
    if a.points is not None:
        block["points_per_arc"] = a.points
    if a.tolerance is not None:
        block["tolerance"] = a.tolerance
    spec = validate_model(_bgoe.BgoeSpec, block, "bench")
    t = time.perf_counter()
    prob = _bgoe.build_problem(case, spec)
    ta = _bgoe.batch_integrator(prob)
    build = time.perf_counter() - t
    orig_build, orig_int = _bgoe.build_problem, _bgoe.batch_integrator
    _bgoe.build_problem = lambda *args, **kw: prob  # reuse the compiled system inside generate
    _bgoe.batch_integrator = lambda *args, **kw: ta
    rows, shas = [], set()
    runs = [("threads", int(x)) for x in a.threads.split(",") if x]
    runs += [("workers", int(x)) for x in a.workers.split(",") if x]
    try:
        with tempfile.TemporaryDirectory() as d:
            for kind, count in runs:
                out = Path(d) / f"bgoe_{kind}_{count}.h5"
                t = time.perf_counter()
                ex = LocalExecutor(threads=count) if kind == "threads" else DaskExecutor(workers=count)
                start = time.perf_counter() - t
                with ex:
                    r = _bgoe.generate(case, spec, out, executor=ex, chunk_arcs=a.chunk_arcs)
                shas.add(_datasets_sha(out))
                noun = "local thread" if kind == "threads" else "Dask process"
                rows.append((f"{count} {noun}{'es' if count > 1 and kind == 'workers' else 's' if count > 1 else ''}",
                             start, r))
    finally:
        _bgoe.build_problem, _bgoe.batch_integrator = orig_build, orig_int
    print(f"bgoe comet_67p (gcnet.yaml's generator: {spec.points_per_arc} points per arc, tolerance "
          f"{spec.tolerance or 'machine epsilon'}, heyoka batch {spec.batch}): build + compile {build:.1f} s")
    print(f"{'executor':>19s} {'start':>6s} {'arcs':>6s} {'pairs':>8s} {'rejected':>9s} {'seconds':>8s} {'pairs/s':>9s} "
          f"{'speed-up':>9s}")
    base = rows[0][2]["seconds"]
    for label, start, r in rows:
        print(f"{label:>19s} {start:6.1f} {r['arcs']:6d} {r['pairs']:8d} {r['rejected']:9d} {r['seconds']:8.2f} "
              f"{r['pairs_per_second']:9.4g} {base / r['seconds']:9.2f}")
    print(f"files identical across executors: {len(shas) == 1}; chunks of {a.chunk_arcs} draws; goal 1e5 pairs/s")


if __name__ == "__main__":
    main()
