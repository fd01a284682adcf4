"""BGOE speed on the comet case: (state -> optimal control) pairs per second.

    python bench/bgoe.py [--arcs 512] [--points N] [--tolerance TOL] [--threads 1,2]

The generator of ``cases/comet_67p/gcnet.yaml`` (``training.data.generator``: the 262-mascon
field, 3000 s arcs stopped where they leave the region above the site's tangent plane), with
``--arcs``, ``--points`` (points per arc) and ``--tolerance`` overriding its spec. The
Pontryagin system is built and compiled once (reported apart, not counted in the rate); then
``ettcli.generators.bgoe.generate`` runs on a local executor with each thread count in
``--threads``, in this process one after the other, each writing the same file (checked).
Printed: pairs, arcs, seconds and pairs per second per thread count, and the speed-up over the
first. Goal (issue 13): >= 1e5 pairs/s on the 2-core machine.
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
from ettcli.montecarlo.executor import LocalExecutor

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
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts")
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
    try:
        with tempfile.TemporaryDirectory() as d:
            for threads in [int(x) for x in a.threads.split(",")]:
                out = Path(d) / f"bgoe_{threads}.h5"
                with LocalExecutor(threads=threads) as ex:
                    r = _bgoe.generate(case, spec, out, executor=ex)
                shas.add(_datasets_sha(out))
                rows.append((threads, r))
    finally:
        _bgoe.build_problem, _bgoe.batch_integrator = orig_build, orig_int
    print(f"bgoe comet_67p (gcnet.yaml's generator: {spec.points_per_arc} points per arc, tolerance "
          f"{spec.tolerance or 'machine epsilon'}, heyoka batch {spec.batch}): build + compile {build:.1f} s")
    print(f"{'threads':>8s} {'arcs':>6s} {'pairs':>8s} {'rejected':>9s} {'seconds':>8s} {'pairs/s':>9s} {'speed-up':>9s}")
    base = rows[0][1]["seconds"]
    for threads, r in rows:
        print(f"{threads:8d} {r['arcs']:6d} {r['pairs']:8d} {r['rejected']:9d} {r['seconds']:8.2f} "
              f"{r['pairs_per_second']:9.4g} {base / r['seconds']:9.2f}")
    print(f"files identical across thread counts: {len(shas) == 1}; goal 1e5 pairs/s")


if __name__ == "__main__":
    main()
