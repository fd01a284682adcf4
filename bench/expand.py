"""Benchmark: ETTs of a closed loop with a 2,500-parameter SIREN, 4 variables, order 4.

Variants, each in a fresh child process launched in turn by this process (a cold build must
not find heyoka's in-process JIT cache warm, and peak memory is per process):

* ``dace``       the peer method, differential algebra: daceypy's DA-aware RK78
                 (``integrator_optimized``) on the rescaled-time system in (d, dT), then
                 DACE map inversion for dT(d). **The baseline of every ratio.**
* ``ett-cold``   ett's engine (directional jets, the default), empty integrator cache;
* ``ett-warm``   the same, cache filled by ett-cold, a new nominal point and new weights;
* ``ett-mv-cold`` ett's engine with multivariate variational equations, empty cache;
* ``paper-cold`` the paper's rescaled-time formulation in ett (variational equations in
                 (d, e0, T)), empty cache.

Printed: formulation / build / integration / inversion times, peak RSS, total wall time,
the ratio of each total to the DA baseline measured in this same run, and how far each map
is from ett's (max coefficient difference relative to the largest coefficient).

Usage: ``python bench/expand.py [--case cases/siren_lander3d/case.yaml]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _children import child_env, precompile  # bench/, beside this script

ROOT = Path(__file__).resolve().parents[1]


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _rss_mb() -> float:
    """This process's resident memory now (Linux ``/proc/self/statm``), MiB."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class _StageMemory:
    """A progress reporter for ``expand`` that records the resident memory at the start and the end
    of each of its stages: ``build_mb`` is the growth from the first stage's start (before anything
    is compiled or loaded) to the end of the flow's build: the compiled builds of the run (the
    nominal event's integrator, the jets' integrator and compiled right-hand side, with the
    expressions heyoka keeps in them), built or loaded, plus whatever the compiler freed that the
    allocator kept (resident memory is what the process holds, not what it uses)."""

    def __init__(self):
        self.marks: list[tuple[str, float, float]] = []

    @contextlib.contextmanager
    def stage(self, text: str):
        start = _rss_mb()
        yield
        self.marks.append((text, start, _rss_mb()))

    def build_mb(self) -> float | None:
        ends = [end for text, _, end in self.marks if text.startswith("building")]
        return ends[-1] - self.marks[0][1] if ends and self.marks else None


# --------------------------------------------------------------------------- ett variants
def _override(case, variables=None, order=None):
    """Expand in other variables (states and parameters) or to another order than the case says."""
    if variables is not None:
        case.model.expansion.variables = list(variables)
    if order is not None:
        case.model.expansion.order = int(order)
    return case


def _cold_means_compiled() -> None:
    """heyoka's own persistent compiled-code cache off in this child (as in the ``ett`` console
    script): without this, a "cold" run fetches object code that earlier runs of the same
    structure left in ``~/.cache/heyoka`` (measured at m = 2, k = 8 on siren_lander3d: the
    jets' compilation 0.79 s fetched against 2.53 s compiled) and pays heyoka's whole-file
    check of that cache at its first compilation (0.6 s for a 2.5 GB file). Every child of
    every expand benchmark calls it, DA's too (its nominal event is heyoka's)."""
    from ettcli.engine.cache import disable_heyoka_disk_cache

    disable_heyoka_disk_cache()


def _start_as_the_cli() -> None:
    """The child starts as the ``ett`` console script does (:mod:`ettcli.cli.startup`): heyoka
    imported without its optional sympy import (0.3-0.5 s here), its disk cache off. The DA
    peer's child too: it imports heyoka only for the bench's nominal event and its ETT file, a
    cost that is the bench's, not differential algebra's."""
    from ettcli.cli.startup import install

    install()


def run_ett(case_path: str, cache_dir: str, variant: str, out: str, variables=None, order=None) -> dict:
    t_all = time.perf_counter()
    _start_as_the_cli()
    import heyoka  # noqa: F401  (timed as the imports)

    _cold_means_compiled()

    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.io.ettfile import write_ett

    t_imports = time.perf_counter() - t_all
    case = _override(load_case(case_path), variables, order)
    weights = None
    if variant == "ett-warm":
        # a new nominal point and new weights: same structure, so the cached build is reused
        c = case.model
        for k in c.initial_state:
            c.initial_state[k] += 1e-3
        from ettcli.model.networks import load_weights

        weights = {}
        for name, spec in c.networks.items():
            layers = load_weights(spec, case.resolve(spec.weights), name)
            weights[name] = [(W * 1.01, b) for W, b in layers]
    t = time.perf_counter()
    system = build_system(case, weights=weights)
    t_system = time.perf_counter() - t
    cache = IntegratorCache(cache_dir)
    if variant == "paper-cold":
        from ettcli.engine.rescaled import expand_rescaled

        t = time.perf_counter()
        m = expand_rescaled(system, cache)
        timings = {"total_expand": time.perf_counter() - t}
    else:
        from ettcli.engine.expansion import expand

        memory = _StageMemory()
        m = expand(system, cache, progress=memory,
                   method="multivariate" if variant == "ett-mv-cold" else "directional")
        timings = dict(m.attrs["timings"])
        timings["build_mb"] = memory.build_mb()
        timings["formulate"] = m.attrs.get("formulate_seconds", 0.0)
        timings["compile"] = m.attrs.get("compile_seconds", 0.0)
        timings["recover"] = m.attrs.get("recover_seconds", 0.0)
        timings["source"] = m.attrs.get("integrator_source")
    write_ett(m, out, force=True)
    return {"variant": variant, "imports": t_imports, "system": t_system, **timings, "peak_mb": _peak_mb(),
            "wall": time.perf_counter() - t_all}


# --------------------------------------------------------------------------- the DA peer
def weighted_matvec(W: np.ndarray, z, b: np.ndarray) -> list:
    """[sum_j W[i, j] z[j] + b[i] for each row i] by DACE's daceWeightedSum (c = a*x + b*y): 2.2x
    faster than a numpy matmul of daceypy objects on the drone case (bench/drone_expand.py's dace
    against dace-matmul), so the DA peers' network layers use it: the baseline is the faster program."""
    from daceypy import DA, core

    out = []
    for i in range(W.shape[0]):
        acc, tmp = DA(float(b[i])), DA()
        for wij, zj in zip(W[i].tolist(), z):
            core.WeightedSum(acc, 1.0, zj, wij, tmp)
            acc, tmp = tmp, acc
        out.append(acc)
    return out


def run_dace(case_path: str, out: str, tol: float = 1e-13, variables=None, order=None) -> dict:
    """Differential algebra on the same case (hand-written for siren_lander3d's dynamics).

    Expansion variables may be states and the parameters of the right-hand sides (each a DA
    variable added to its nominal value)."""
    t_all = time.perf_counter()
    _start_as_the_cli()
    import daceypy
    from daceypy import DA, array

    _cold_means_compiled()
    from ettcli import build_system, load_case
    from ettcli.engine.ettmap import EttMap
    from ettcli.io.ettfile import write_ett
    from ettcli.engine.integrators import find_event
    from ettcli.engine.cache import IntegratorCache
    from ettcli.model.networks import load_weights
    from ettcli.algebra.polynomial import basis

    case = _override(load_case(case_path), variables, order)
    c = case.model
    if c.name != "siren_lander3d":
        raise SystemExit("the DA peer is written for cases/siren_lander3d only")
    system = build_system(case)
    from ettcli.model.problem import problem_from_case

    T0 = find_event(system, problem_from_case(system), IntegratorCache(enabled=False))[0] - system.t0  # duration
    spec = c.networks["u"]
    layers = load_weights(spec, case.resolve(spec.weights), "u")
    lo = np.array([b[0] for b in spec.input_bounds])
    hi = np.array([b[1] for b in spec.input_bounds])
    a_in, c_in = 2.0 / (hi - lo), -(hi + lo) / (hi - lo)
    w0 = spec.omega0
    names = list(c.expansion.variables)
    k = c.expansion.order
    m = len(names)
    if "h" in names:
        raise SystemExit("the DA peer expands in the dynamics' parameters, not in the event's h")

    t = time.perf_counter()
    DA.init(k, m + 1)  # d (m) and dT
    DA.setEps(1e-40)
    p = {n: (DA(names.index(n) + 1) + v if n in names else v) for n, v in c.parameters.items()}

    def net(state):
        z = [state[i] * a_in[i] + c_in[i] for i in range(len(state))]
        for W, b in layers[:-1]:
            z = [v.sin() for v in weighted_matvec(w0 * W, z, b)]
        W, b = layers[-1]
        return array(weighted_matvec(W, z, b))

    class Loop(daceypy.integrator_optimized):
        def __init__(self):
            super().__init__(stateType=array)

        def f(self, s, tau):
            T = T0 + DA(m + 1)
            u = net(s)
            x, y, z, vx, vy, vz, mass = (s[i] for i in range(7))
            th = [ui.tanh() for ui in (u[0], u[1], u[2], u[3])]
            inv_m = 1.0 / mass
            return T * array([vx, vy, vz,
                              -p["kp"] * x - p["kd"] * vx + 0.2 * th[0] * inv_m,
                              -p["kp"] * y - p["kd"] * vy + 0.2 * th[1] * inv_m,
                              -p["kd"] * (vz - p["vdes"]) + 0.2 * th[2] * inv_m,
                              -p["c"] * (1.0 + 0.5 * th[3])])

    x0 = [c.initial_state[s] for s in c.state]
    init = array([DA(x0[i]) + (DA(names.index(s) + 1) if s in names else 0.0) for i, s in enumerate(c.state)])
    integ = Loop()
    integ.loadTime(0.0, 1.0)
    integ.loadTol(tol, tol)
    integ.loadStepSize()
    t_setup = time.perf_counter() - t
    t = time.perf_counter()
    xf = integ.propagate(init, 0.0, 1.0)[-1]
    t_int = time.perf_counter() - t
    t = time.perf_counter()
    g = xf[2] - c.parameters["h"]  # the event z - h, a polynomial in (d, dT)
    M = array([DA(i + 1) for i in range(m)] + [g - g.cons()])
    Minv = M.invert()
    dT = Minv[m].plug(m + 1, 0.0)
    args = array([DA(i + 1) for i in range(m)] + [dT])
    xe = xf.eval(args)
    t_inv = time.perf_counter() - t
    b = basis(m, k)
    outs = list(case.outputs)
    coeffs = np.zeros((len(outs), b.n_terms))
    for j, o in enumerate(outs):
        poly = (dT + (T0 + system.t0)) if o == "t" else xe[c.state.index(o)]
        for ti, ex in enumerate(b.exponents):
            coeffs[j, ti] = poly.getCoefficient(list(map(int, ex)) + [0])
    nominal_in = np.array([c.initial_state[v] if v in c.initial_state else c.parameters[v] for v in names])
    write_ett(EttMap("event", k, names, outs, nominal_in, coeffs[:, 0].copy(), coeffs), out, force=True)
    return {"variant": "dace", "build": t_setup, "integrate": t_int, "invert": t_inv, "peak_mb": _peak_mb(),
            "wall": time.perf_counter() - t_all}


# --------------------------------------------------------------------------- driver
def child(args) -> None:
    if args.child == "dace":
        res = run_dace(args.case, args.out)
    else:
        res = run_ett(args.case, args.cache, args.child, args.out)
    print("BENCH " + json.dumps(res))


def spawn(variant: str, case: str, cache: str, out: str) -> dict:
    cmd = [sys.executable, __file__, "--child", variant, "--case", case, "--cache", cache, "--out", out]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=child_env(PYTHONHASHSEED="0"))
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{variant} failed:\n{p.stderr[-3000:]}")
    line = next(l for l in p.stdout.splitlines() if l.startswith("BENCH "))
    res = json.loads(line[6:])
    res["process_wall"] = wall
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(ROOT / "cases" / "siren_lander3d" / "case.yaml"))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--skip-dace", action="store_true", help="ett variants only (ratios then vs ett-cold)")
    args = ap.parse_args()
    if args.child:
        return child(args)
    precompile()

    from ettcli.io.ettfile import read_ett

    with tempfile.TemporaryDirectory() as tmp:
        cache = os.path.join(tmp, "cache")
        results, maps = [], {}
        order = ["ett-cold", "ett-warm", "ett-mv-cold", "paper-cold"] + ([] if args.skip_dace else ["dace"])
        for v in order:
            print(f"running {v} ...", file=sys.stderr, flush=True)
            out = os.path.join(tmp, f"{v}.h5")
            own_cache = v in ("ett-cold", "ett-warm")  # the others start from an empty cache of their own
            results.append(spawn(v, args.case, cache if own_cache else os.path.join(tmp, f"cache-{v}"), out))
            maps[v] = read_ett(out).coefficients
    base_name = "ett-cold" if args.skip_dace else "dace"
    base = next(r for r in results if r["variant"] == base_name)["process_wall"]
    ref = maps["ett-cold"]
    cols = ["formulate", "compile", "event", "integrate", "invert", "peak_mb", "process_wall"]
    print(f"case: {args.case}")
    print(f"{'variant':12s} " + " ".join(f"{c:>12s}" for c in cols) + f" {'vs ' + base_name:>10s} {'map diff':>10s}")
    for r in results:
        v = r["variant"]
        vals = []
        for c in cols:
            x = r.get(c, r.get("build") if c == "compile" else r.get("total_expand") if c == "integrate" else None)
            vals.append(f"{x:12.2f}" if isinstance(x, (int, float)) else f"{'-':>12s}")
        diff = np.abs(maps[v] - ref).max() / np.abs(ref).max() if v != "ett-warm" else float("nan")
        print(f"{v:12s} " + " ".join(vals) + f" {r['process_wall'] / base:10.2f} {diff:10.1e}")
    print("times in s, peak_mb in MiB; ratio = process wall time / baseline's, measured in this run;"
          " map diff = max |coefficient - ett-cold| / max |ett-cold| (ett-warm is another point)")


if __name__ == "__main__":
    main()
