"""Benchmark: a warm ``ett expand`` from the CLI against issue 11's budget.

    python bench/cli_warm.py [--repeats 5] [--orders 4,6]

``cases/siren_lander3d`` (4 variables) at each order: one cold ``ett expand`` fills a fresh
cache directory, then ``--repeats`` warm runs (a fresh process each, the console script as a
user runs it) alternate with as many ``python -c "import heyoka"`` (the budget's yardstick,
measured in the same run). The integration time is the expand's own stage line on stderr.
The jets' final time Taylor coefficients (evaluations of their right-hand side along lines, after
the propagation; a Taylor integrator of the jets computes them inside it) are read from the
written file (``time_coefficients_seconds``) and counted as integration, as
``bench/warm_in_process.py`` does; the margin without them is printed too.
Budget (issue 11, item 3): wall <= integration + heyoka's import + 0.5 s. Printed: medians of
each, and the margin (budget - wall; positive: within it).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _children import child_env, precompile  # bench/, beside this script

ROOT = Path(__file__).resolve().parents[1]
ETT = [sys.executable, "-m", "ettcli"]
CASE = ROOT / "cases" / "siren_lander3d" / "case.yaml"


def _expand(order: int, out: Path, env: dict) -> tuple[float, float, float]:
    """``(wall, propagation, time coefficients)`` of one ``ett expand``."""
    from ettcli.io.ettfile import read_ett

    t = time.perf_counter()
    r = subprocess.run([*ETT, "expand", str(CASE), "--order", str(order), "-o", str(out), "--force"],
                       capture_output=True, text=True, env=env, check=True)
    wall = time.perf_counter() - t
    m = re.search(r"integrating the variational equations[^:]*: ([0-9.]+) s", r.stderr)
    tc = float(read_ett(out).attrs.get("time_coefficients_seconds", 0.0))
    return wall, float(m.group(1)) if m else float("nan"), tc


def _heyoka_import() -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import heyoka"], check=True, env=child_env())
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--orders", default="4,6")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        precompile()
        env = child_env(ETT_CACHE_DIR=str(Path(d) / "cache"))
        for k in [int(x) for x in a.orders.split(",")]:
            out = Path(d) / f"k{k}.h5"
            cold, _, _ = _expand(k, out, env)
            walls, integ, tcs, imports = [], [], [], []
            for _ in range(a.repeats):
                w, i, tc = _expand(k, out, env)
                walls.append(w)
                integ.append(i)
                tcs.append(tc)
                imports.append(_heyoka_import())
            wall, itg, tc, imp = (statistics.median(v) for v in (walls, integ, tcs, imports))
            rows.append((k, cold, wall, itg, tc, imp, itg + tc + imp + 0.5 - wall, itg + imp + 0.5 - wall))
    print(f"ett expand {CASE.relative_to(ROOT)} warm from the CLI (medians of {a.repeats}; load average "
          f"{os.getloadavg()[0]:.2f} at the end)")
    print(f"{'order':>5s} {'cold':>7s} {'warm':>7s} {'integrate':>10s} {'time coeffs':>12s} {'heyoka import':>14s} "
          f"{'budget margin':>14s} {'margin, time coeffs as overhead':>32s}")
    for k, cold, wall, itg, tc, imp, margin, raw in rows:
        print(f"{k:5d} {cold:7.2f} {wall:7.2f} {itg:10.2f} {tc:12.3f} {imp:14.2f} {margin:+14.2f} {raw:+32.2f}")


if __name__ == "__main__":
    main()
