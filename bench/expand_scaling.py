"""Benchmark: expansion cost over the number of variables m and the order k, ett against DA.

On ``cases/siren_lander3d`` (7 states, a 2,500-parameter SIREN closed loop), for every
``m in {2, 4, 6, 8}`` and ``k in {2, 4, 6, 8}``, expanding in the first ``m`` of
``x, y, vx, vy, z, vz, kp, kd`` (states, then parameters of the dynamics), each variant a
fresh child process run in turn (never two at once):

* ``dace``     the peer: daceypy's DA RK78 plus DACE inversion (``bench/expand.py``'s
               ``run_dace``), **the baseline of the ratios**;
* ``cold``     ett (directional jets), empty integrator cache;
* ``warm``     ett again on the cache ``cold`` filled: a new nominal point, new weights;
* ``mv``       ett's multivariate engine, empty cache: the accuracy reference (``--no-mv``
               skips it).

Every child runs with heyoka's persistent compiled-code cache off (``bench/expand.py``'s
``_cold_means_compiled``): "cold" means every build compiled in that process, not object code
fetched from ``~/.cache/heyoka`` where an earlier run of the same structure left it. And every
child, DA's too, starts as the ``ett`` console script does (``bench/expand.py``'s
``_start_as_the_cli``: heyoka imported without its optional sympy import, 0.3-0.5 s here; the
DA child imports heyoka only for the bench's nominal event and file).

Per run: wall time of the child process, its CPU time (user + system, all its threads:
on a loaded machine the steadier measure), its peak memory (``ru_maxrss`` of that child from
``os.wait4``) and the time split: ``imports`` (heyoka and ett), ``system`` (case and
symbolic system), ``formulate`` / ``compile`` (a cold build), ``load`` (the cached build),
``event`` (nominal event), ``integrate``, ``recover`` (directional recovery and its
self-check), ``invert`` (event inversion). Every ett map is compared with the multivariate
one (``max |c - c_mv| / max |c_mv|``; the engine promises 1e-10) and with DA's.

On a shared machine one child's wall time can move by a third from one run to the next (DA at
m = 2, k = 4: 4.3 to 6.7 s in five runs, measured), most where the runs are short; so a point
whose DA run takes under ``--repeat-below`` seconds runs ``--repeats`` rounds (each variant once
a round, in turn; cold and warm on a fresh cache each round) and reports each variant's run of
median wall time (of two, the shorter), with that run's split and peak.

A child that runs past ``--budget`` seconds is stopped and its point reported as skipped
(and the larger points of that variant, in m or k, are not started: their cost only grows).
Ratios are measured in the same run; the machine may be shared (``--note`` says so in the
table). Output: a markdown table on stdout and in ``bench/results/expand_scaling.md``.

Usage: ``python bench/expand_scaling.py [--m 2 4 6 8] [--k 2 4 6 8] [--budget 120] [--no-mv] [--repeats 3]
[--repeat-below 20]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _children import child_env, precompile  # noqa: E402

CASE = ROOT / "cases" / "siren_lander3d" / "case.yaml"
EXPAND = ROOT / "bench" / "expand.py"
VARIABLES = ["x", "y", "vx", "vy", "z", "vz", "kp", "kd"]
RESULTS = ROOT / "bench" / "results" / "expand_scaling.md"
LOAD = os.getloadavg()  # at the start of the run (the table reports it)
CHILD_VARIANT = {"dace": "dace", "cold": "ett-cold", "warm": "ett-warm", "mv": "ett-mv-cold"}


def child(args) -> None:
    """Run one variant in this (fresh) process and print its timings as one JSON line."""
    sys.path.insert(0, str(ROOT / "bench"))
    import expand as bench

    m, k = args.m[0], args.k[0]
    names = VARIABLES[:m]
    if args.child == "dace":
        res = bench.run_dace(args.case, args.out, variables=names, order=k)
    else:
        res = bench.run_ett(args.case, args.cache, CHILD_VARIANT[args.child], args.out, variables=names, order=k)
    print("BENCH " + json.dumps(res), flush=True)


def spawn(variant: str, m: int, k: int, cache: str, out: str, budget: float) -> dict | None:
    """One child process; its result with ``process_wall`` and ``maxrss_mb``, or None past the budget."""
    cmd = [sys.executable, __file__, "--child", variant, "--m", str(m), "--k", str(k), "--cache", cache,
           "--out", out, "--case", str(CASE)]
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=fo, stderr=fe, text=True, env=child_env(PYTHONHASHSEED="0"))
        while True:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t > budget:
                p.kill()
                os.wait4(p.pid, 0)
                return None
            time.sleep(0.05)
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        stdout, stderr = fo.read(), fe.read()
    if p.returncode != 0:
        raise SystemExit(f"{variant} m={m} k={k} failed:\n{stderr[-3000:]}")
    res = json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("BENCH "))[6:])
    res["process_wall"] = wall
    res["maxrss_mb"] = ru.ru_maxrss / 1024.0  # Linux: KiB
    res["cpu"] = ru.ru_utime + ru.ru_stime  # the child's CPU time, all its threads
    return res


def _fmt_t(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def _diff(a, ref) -> float | None:
    if a is None or ref is None:
        return None
    return float(np.abs(a - ref).max() / np.abs(ref).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--m", type=int, nargs="+", default=[2, 4, 6, 8])
    ap.add_argument("--k", type=int, nargs="+", default=[2, 4, 6, 8])
    ap.add_argument("--budget", type=float, default=120.0, help="seconds per child process (default 120)")
    ap.add_argument("--no-mv", action="store_true", help="skip the multivariate engine (the accuracy reference)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="rounds at a point whose DA run is shorter than --repeat-below (default 3; the median run "
                         "of each variant is reported)")
    ap.add_argument("--repeat-below", type=float, default=20.0,
                    help="seconds of DA's first run below which a point is repeated (default 20)")
    ap.add_argument("--note", default="", help="a line about the machine, printed under the table")
    ap.add_argument("--output", default=str(RESULTS))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--case", default=str(CASE), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    precompile()
    if not all(1 <= m <= len(VARIABLES) for m in args.m):
        raise SystemExit(f"--m: got {args.m}; each m must be 1..{len(VARIABLES)} (variables {', '.join(VARIABLES)})")
    if not all(k >= 1 for k in args.k):
        raise SystemExit(f"--k: got {args.k}; each order must be 1 or more")
    if args.repeats < 1:
        raise SystemExit(f"--repeats: got {args.repeats}; give 1 or more rounds")
    if not args.budget > 0:
        raise SystemExit(f"--budget: got {args.budget}; give a positive number of seconds")

    from ettcli.io.ettfile import read_ett

    variants = ["dace", "cold", "warm"] + ([] if args.no_mv else ["mv"])
    over: dict[str, list[tuple[int, int]]] = {v: [] for v in variants}  # points past the budget
    rows = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for m in sorted(args.m):
            for k in sorted(args.k):
                res, maps = {}, {}
                runs: dict[str, list] = {v: [] for v in variants}
                for r_i in range(args.repeats):
                    # a round: every variant once, in turn; cold and warm on a fresh cache of their own
                    cache = os.path.join(tmp, f"cache-{m}-{k}-{r_i}")
                    cold_done = False  # this round's cold run filled this round's cache
                    for v in variants:
                        if r_i > 0 and v == "mv":
                            continue  # the accuracy reference: its map, not its time, is used
                        if v == "warm" and not cold_done:
                            res.setdefault(v, None)  # nothing cached to be warm with
                            continue
                        if any(m >= m0 and k >= k0 for m0, k0 in over[v]):
                            res[v] = "skipped"
                            continue
                        print(f"m={m} k={k} {v} (round {r_i + 1}) ...", file=sys.stderr, flush=True)
                        out = os.path.join(tmp, f"{v}-{m}-{k}-{r_i}.h5")
                        r = spawn(v, m, k, cache if v in ("cold", "warm") else os.path.join(tmp, f"c-{v}-{m}-{k}-{r_i}"),
                                  out, args.budget)
                        if r is None:
                            over[v].append((m, k))
                            res[v] = "budget"
                            continue
                        runs[v].append(r)
                        cold_done = cold_done or v == "cold"
                        if r_i == 0:
                            maps[v] = read_ett(out).coefficients
                    if not (runs["dace"] and runs["dace"][0]["process_wall"] < args.repeat_below):
                        break  # one round: only a cheap point, where one run's noise moves the ratio most, repeats
                for v, rs in runs.items():
                    if rs:  # the run of median wall time (its split with it)
                        res[v] = sorted(rs, key=lambda r: r["process_wall"])[(len(rs) - 1) // 2]
                rows.append((m, k, res, maps))
                print(_row(m, k, res, maps), file=sys.stderr, flush=True)
                _write(args.output, _table(rows, args, time.perf_counter() - t_start, partial=True))
    table = _table(rows, args, time.perf_counter() - t_start)
    print(table)
    _write(args.output, table)


def _write(path: str, text: str) -> None:
    """Write the table (after every grid point, so a stopped run leaves what it measured)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


HEADER = ("| m | k | DA | ett cold | cold/DA | ett warm | warm/DA | CPU: DA / cold / warm | cold/DA CPU | ett peak | "
          "DA peak | ett builds | peak - (2 DA + builds) | cold split: formulate / "
          "compile / integrate / recover / invert / imports | warm split: load / integrate / imports | "
          "vs multivariate | vs DA |")


def _cell(r, key="process_wall") -> str:
    if r is None:
        return "-"
    if isinstance(r, str):
        return "skipped" if r == "skipped" else "> budget"
    return f"{r[key]:.1f} s"


def _row(m, k, res, maps) -> str:
    da, cold, warm = res.get("dace"), res.get("cold"), res.get("warm")
    ok = lambda r: isinstance(r, dict)  # noqa: E731
    ratio = lambda r: f"{r['process_wall'] / da['process_wall']:.2f}" if ok(r) and ok(da) else "-"  # noqa: E731
    peak = lambda r: f"{r['maxrss_mb']:.0f} MiB" if ok(r) else "-"  # noqa: E731
    # issue 11's memory goal: ett's peak at most twice DA's plus the compiled code (the RSS growth
    # over the builds, bench/expand.py's _StageMemory); negative: within it
    builds = f"{cold['build_mb']:.0f} MiB" if ok(cold) and cold.get("build_mb") is not None else "-"
    over = (f"{cold['maxrss_mb'] - 2 * da['maxrss_mb'] - cold['build_mb']:+.0f} MiB"
            if ok(cold) and ok(da) and cold.get("build_mb") is not None else "-")
    if ok(cold):
        split = " / ".join(_fmt_t(cold.get(c)) for c in ("formulate", "compile", "integrate", "recover", "invert",
                                                         "imports"))
    else:
        split = "-"
    if ok(warm):
        wsplit = " / ".join(_fmt_t(warm.get(c)) for c in ("build", "integrate", "imports"))
    else:
        wsplit = "-"
    ref = maps.get("mv")
    vs_mv = "; ".join(f"{v} {d:.0e}" for v in ("cold",) if (d := _diff(maps.get(v), ref)) is not None) or "-"
    vs_da = f"{d:.0e}" if (d := _diff(maps.get("cold"), maps.get("dace"))) is not None else "-"
    cpu = " / ".join(f"{r['cpu']:.1f}" if ok(r) else "-" for r in (da, cold, warm))
    cpu_ratio = f"{cold['cpu'] / da['cpu']:.2f}" if ok(cold) and ok(da) else "-"
    return (f"| {m} | {k} | {_cell(da)} | {_cell(cold)} | {ratio(cold)} | {_cell(warm)} | {ratio(warm)} | "
            f"{cpu} s | {cpu_ratio} | {peak(cold)} | {peak(da)} | {builds} | {over} | {split} | {wsplit} | {vs_mv} | {vs_da} |")


def _table(rows, args, total, partial: bool = False) -> str:
    lines = [HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    lines += [_row(m, k, res, maps) for m, k, res, maps in rows]
    lines.append("")
    lines.append(f"siren_lander3d, variables the first m of {', '.join(VARIABLES)}; each run a fresh process, in turn; "
                 f"times are process wall times (CPU: user + system time of the child, all threads), ratios against DA (daceypy RK78, tol 1e-13) in this same run; "
                 f"points whose DA run took under {args.repeat_below:.0f} s run {args.repeats} rounds (every variant once a round, in turn; the multivariate reference once) and report each variant's run of median wall time, its split and peak with it; "
                 f"peak = ru_maxrss of the child; budget {args.budget:.0f} s per run ('> budget': stopped, 'skipped': "
                 f"a smaller point was over it); 'vs multivariate' / 'vs DA' = max |c - c_ref| / max |c_ref| of "
                 f"ett cold's map. heyoka's own disk cache off in every child (cold = compiled; bench/expand.py "
                 f"_cold_means_compiled). {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
                 f"Python {platform.python_version()}; benchmark took {total / 60:.0f} min.")
    lines.append(f"Load average (1 min) of the machine: {LOAD[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at "
                 f"the end of this table.")
    if args.note:
        lines.append(args.note)
    if partial:
        lines.append("(partial: the run was still going when this was written)")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
