"""Benchmark: a warm expansion inside one process against issue 11's budget.

    python bench/warm_in_process.py [--points 4x4 2x8 8x4 6x6 8x6] [--repeats 3]

``cases/siren_lander3d``, expanded in the first m of ``x, y, vx, vy, z, vz, kp, kd`` to order
k (as ``bench/expand_scaling.py``). Each point runs in a fresh child process: one cold expansion
fills the in-memory integrator cache, then ``--repeats`` warm ones follow, each at a new
nominal point (every initial state moved by 1e-3 more) with its system built again
(``build_system``, then ``expand``: what the Python API, the sweeps and the domain splitting do).
Per warm run: ``total`` (system + expand wall time), the integration and the overhead
``total - integration``. The integration is the jets' propagation to the event (the expansion's
``integrate`` timing) and their final time Taylor coefficients there (its
``time_coefficients_seconds``): evaluations of the jets' right-hand side along lines, ~16 at
k = 6, on every lattice column. A Taylor integrator of the jets computes those coefficients in
its last step, inside ``integrate``; the lines compute them after it. The table also gives the
overhead with them counted as overhead. Budget (issue 11, item 3): the overhead <= 0.2 s.
Printed and written to ``bench/results/warm_in_process.md``: the medians over the repeats, the
largest overhead, and whether every overhead met the budget. heyoka's disk cache is off in the children (nothing is
compiled in a warm run anyway).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _children import child_env, precompile  # noqa: E402
from expand_scaling import CASE, VARIABLES  # noqa: E402  (the scaling table's case and variables)

RESULTS = ROOT / "bench" / "results" / "warm_in_process.md"
BUDGET = 0.2


def child(m: int, k: int, repeats: int) -> None:
    import expand as bench

    bench._cold_means_compiled()
    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.engine.expansion import expand

    case = bench._override(load_case(str(CASE)), VARIABLES[:m], k)
    cache = IntegratorCache(enabled=False)  # in memory only: the process's own cache
    expand(build_system(case), cache)  # cold: fills it
    runs = []
    for _ in range(repeats):
        for name in case.model.initial_state:
            case.model.initial_state[name] += 1e-3
        t = time.perf_counter()
        emap = expand(build_system(case), cache)
        total = time.perf_counter() - t
        runs.append({"total": total, "integrate": emap.attrs["timings"]["integrate"],
                     "time_coefficients": emap.attrs.get("time_coefficients_seconds", 0.0)})
    print("BENCH " + json.dumps(runs), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", nargs="+", default=["4x4", "2x8", "8x4", "6x6", "8x6"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--output", default=str(RESULTS))
    ap.add_argument("--note", default="", help="a line about the machine, printed under the table")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        m, k = (int(x) for x in a.child.split("x"))
        child(m, k, a.repeats)
        return
    precompile()
    t0 = time.perf_counter()
    lines = ["| m | k | integration (median): propagation + time coefficients | total (median) | "
             "overhead: median / largest | within 0.2 s | overhead counting the time coefficients: median / largest |",
             "|---|---|---|---|---|---|---|"]
    for point in a.points:
        r = subprocess.run([sys.executable, __file__, "--child", point, "--repeats", str(a.repeats)],
                           capture_output=True, text=True, env=child_env())
        found = [ln for ln in r.stdout.splitlines() if ln.startswith("BENCH ")]
        if r.returncode != 0 or not found:
            sys.stderr.write(r.stderr[-2000:])
            raise SystemExit(f"point {point} failed (exit {r.returncode})")
        runs = json.loads(found[-1][6:])
        integ = [x["integrate"] + x["time_coefficients"] for x in runs]
        over = [x["total"] - i for x, i in zip(runs, integ)]
        raw = [x["total"] - x["integrate"] for x in runs]  # the time coefficients counted as overhead
        m, k = point.split("x")
        row = (f"| {m} | {k} | {statistics.median(integ):.2f} s: "
               f"{statistics.median(x['integrate'] for x in runs):.2f} + "
               f"{statistics.median(x['time_coefficients'] for x in runs):.3f} s | "
               f"{statistics.median(x['total'] for x in runs):.2f} s | {statistics.median(over):.3f} / {max(over):.3f} s | "
               f"{'yes' if max(over) <= BUDGET else 'no'} | {statistics.median(raw):.3f} / {max(raw):.3f} s |")
        print(row, flush=True)
        lines.append(row)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    note = (f"\nCommit {commit}. siren_lander3d, variables the first m of {', '.join(VARIABLES)}; each point a fresh process: one cold "
            f"expansion, then {a.repeats} warm ones at new nominal points (system built again each time); overhead = "
            f"(build_system + expand) - the expansion's integration: the jets' propagation to the event (timing "
            f"'integrate') and their final time Taylor coefficients there (attribute 'time_coefficients_seconds': "
            f"evaluations of the jets' right-hand side along lines, which a Taylor integrator of the jets does inside "
            f"its propagation, as the engine did before the lines); the last column counts those coefficients as "
            f"overhead; budget {BUDGET} s (issue 11). "
            f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}; "
            f"load average (1 min) {os.getloadavg()[0]:.1f} at the end; benchmark took "
            f"{(time.perf_counter() - t0) / 60:.1f} min.\n" + (f"{a.note}\n" if a.note else ""))
    Path(a.output).write_text("\n".join(lines) + "\n" + note)
    print(note)


if __name__ == "__main__":
    main()
