"""Benchmark: cold and warm `expand` of the drone gate case (issue 14 item 6), and peak memory.

The closed loop of cases/drone_racing/gate.yaml: 16 states, a 2,788-parameter SIREN, order 4
in 6 variables (210 terms). Each variant runs in a fresh child process (bench/expand.py's
``spawn``: a cold build must not find heyoka's in-process JIT cache warm; peak RSS is per
process):

* ``ett-cold``  empty integrator cache;
* ``ett-warm``  the cache filled by ett-cold, a new nominal point and new weights (x1.01).

Printed: build / integration times, peak RSS, the process wall time, warm / cold. **No DA
peer**: bench/expand.py's daceypy model is hand-written for cases/siren_lander3d; a daceypy
Bebop closed loop is not written (cases/drone_racing/README.md, "Missing"), so this bench has
no ratio against DA.

Usage: ``python bench/drone_expand.py``
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from expand import spawn  # noqa: E402


def main() -> None:
    case = str(ROOT / "cases" / "drone_racing" / "gate.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        cache = os.path.join(tmp, "cache")
        res = [spawn(v, case, cache, os.path.join(tmp, f"{v}.h5")) for v in ("ett-cold", "ett-warm")]
    print(f"case: {case} (order 4, 6 variables, 16 states, 2,788-parameter SIREN)")
    cols = ["formulate", "compile", "integrate", "peak_mb", "process_wall"]
    print(f"{'variant':10s} " + " ".join(f"{c:>12s}" for c in cols))
    for r in res:
        vals = []
        for c in cols:
            x = r.get(c, r.get("build") if c == "compile" else r.get("total_expand") if c == "integrate" else None)
            vals.append(f"{x:12.2f}" if isinstance(x, (int, float)) else f"{'-':>12s}")
        print(f"{r['variant']:10s} " + " ".join(vals))
    print(f"warm / cold (process wall) = {res[1]['process_wall'] / res[0]['process_wall']:.2f}; peak RSS goal < 4096 MiB; "
          "times in s, measured in this run; no DA peer (see the docstring)")


if __name__ == "__main__":
    main()
