"""Benchmark: cold and warm `expand` of the comet landing against differential algebra (issue 13 item 7).

The case is cases/comet_67p/landing.yaml: a 7-state lander in 67P's rotating frame, gravity
from 2,973 mascons, flown by a 2,500-parameter SIREN G&CNET ``gc``, stopped at the descending
zero of the altitude network ``h`` (250 m above the surface); order 4 in (x, y, z, m).

Variants, each in a fresh child process launched in turn by this one (a cold build must not
find heyoka's in-process JIT cache warm; peak RSS is per process):

* ``dace``      the peer method, differential algebra, written here independently of ett's
                engine (ett only loads the case, the weights and the mascon CSV, finds the
                nominal duration T0 with ``find_event`` as bench/expand.py does, and writes the
                map): daceypy's DA-aware RK78 (``integrator_optimized``, tolerance 1e-13 absolute
                and relative, like bench/expand.py) on the time-rescaled system
                ``dX/dtau = (T0 + dT) f(X)``, tau in [0, 1], in DA of order k in the 4 expansion
                variables plus dT; then ``g = h(x(1))`` in DA and the DACE inversion of
                ``[d, g - g.cons()]`` for ``dT(d)``. **The baseline of every ratio.**
* ``ett-cold``  ett's engine (directional jets, the default), empty integrator cache;
* ``ett-warm``  the same, cache filled by ett-cold, a new nominal point (+1e-3 on every state)
                and new weights (x1.01, both networks): bench/expand.py's ``run_ett``.

Printed and written to bench/results/comet_expand.md: build / integrate / invert times, peak
RSS, process wall and CPU times, their ratios to DA's measured in this same run, and
each map's max coefficient difference from ett-cold's relative to the largest coefficient of
that output (the worst output).

Usage:
    python bench/comet_expand.py                       # order 4, 2,973 mascons (the case)
    python bench/comet_expand.py --smoke               # order 2, the 262-mascon field
    python bench/comet_expand.py --order 2             # a reduced order in the full field
    python bench/comet_expand.py --estimate            # DA's step count and cost, no expansion
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _children import child_env, precompile  # noqa: E402
from expand import _cold_means_compiled, _peak_mb, _start_as_the_cli, run_ett  # noqa: E402

CASE = ROOT / "cases" / "comet_67p" / "landing.yaml"
FULL_MASCONS = "shape/mascons.csv"
SMOKE_MASCONS = "shape/mascons_500.csv"
TOL = 1e-13  # the DA integrator's absolute and relative tolerance, as bench/expand.py's run_dace


# --------------------------------------------------------------------------- the case's variants
def case_variant(tmp: str, order: int, mascons: str) -> str:
    """The path of landing.yaml at ``order`` in the field ``mascons`` (relative to the case).

    The case itself when nothing changes; otherwise a copy in ``tmp`` whose data paths are
    absolute (so that it can live outside the case's folder)."""
    if order == 4 and mascons == FULL_MASCONS:
        return str(CASE)
    import yaml

    doc = yaml.safe_load(CASE.read_text())
    here = CASE.parent
    doc["gravity"]["file"] = str((here / mascons).resolve())
    for spec in doc["networks"].values():
        spec["weights"] = str((here / spec["weights"]).resolve())
    doc["expansion"]["order"] = int(order)
    out = Path(tmp) / f"landing_k{order}_{Path(mascons).stem}.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(out)


# --------------------------------------------------------------------------- the DA peer
class CometPeer:
    """landing.yaml's right-hand side and event function, written out by hand.

    Generic in the number type: the same methods run on floats (numpy arrays, for the step
    count) and on daceypy DA objects. ett is used only to read the case's numbers, the
    weights and the mascon CSV."""

    def __init__(self, case):
        from ettcli.model.gravity import load_mascons
        from ettcli.model.networks import load_weights

        c = case.model
        if c.name != "comet_67p_landing":
            raise SystemExit("the comet DA peer is written for cases/comet_67p/landing.yaml only")
        self.p = {k: float(v) for k, v in c.parameters.items()}
        pos, gm = load_mascons(case.resolve(c.gravity.file), "gravity.file")
        self.pos, self.gm = pos, gm
        self.mascons = [(float(a), float(b), float(z), float(g)) for (a, b, z), g in zip(pos, gm)]
        self.nets = {}
        for name in ("gc", "h"):
            spec = c.networks[name]
            assert spec.activation == "sin", "the peer's networks are SIRENs (sin(omega0 W z + b))"
            layers = load_weights(spec, case.resolve(spec.weights), name)
            lo = np.array([b[0] for b in spec.input_bounds])
            hi = np.array([b[1] for b in spec.input_bounds])
            self.nets[name] = (layers, 2.0 / (hi - lo), -(hi + lo) / (hi - lo), float(spec.omega0))
        self.state = list(c.state)
        self.x0 = np.array([float(c.initial_state[s]) for s in self.state])

    # -- pieces, each generic (float or DA)
    def gravity(self, x, y, z):
        """g = sum_k GM_k (r_k - r) / |r_k - r|^3 (the case's ``gx, gy, gz``)."""
        from daceypy import DA

        if not isinstance(x, DA):  # floats: the same sum, vectorised
            d = self.pos - np.array([x, y, z])
            r2 = np.einsum("ij,ij->i", d, d)
            f = self.gm * r2 ** -1.5
            return tuple(float(v) for v in f @ d)
        gx = gy = gz = 0.0
        for px, py, pz, gm in self.mascons:
            dx, dy, dz = px - x, py - y, pz - z
            f = gm * (dx.sqr() + dy.sqr() + dz.sqr()) ** -1.5
            gx, gy, gz = gx + f * dx, gy + f * dy, gz + f * dz
        return gx, gy, gz

    def network(self, name, inputs):
        """SIREN: inputs mapped from input_bounds onto [-1, 1], sin(omega0 W z + b) per hidden
        layer (omega0 not on the bias), a linear last layer (ettcli/model/networks.py)."""
        from daceypy import array

        layers, a, c, w0 = self.nets[name]
        da = not isinstance(inputs[0], float)
        z = array([inputs[i] * a[i] + c[i] for i in range(len(inputs))]) if da else \
            np.array([inputs[i] * a[i] + c[i] for i in range(len(inputs))])
        for W, b in layers[:-1]:
            z = (w0 * W) @ z + b
            z = z.sin() if da else np.sin(z)
        W, b = layers[-1]
        return W @ z + b

    def rhs(self, s):
        """The case's dynamics with its ``definitions`` (throttle, regularised direction)."""
        from daceypy import DA

        p = self.p
        x, y, z, vx, vy, vz, m = (s[i] for i in range(7))
        da = isinstance(x, DA)
        gx, gy, gz = self.gravity(x, y, z)
        gc = self.network("gc", [x, y, z, vx, vy, vz, m])
        exp = (lambda v: v.exp()) if da else math.exp
        sqrt = (lambda v: v.sqrt()) if da else math.sqrt
        thr = 1.0 / (1.0 + exp(-gc[0]))  # thr: 1/(1 + exp(-gc[0]))
        acc = p["Tmax"] * thr / (m * sqrt(gc[1] ** 2 + gc[2] ** 2 + gc[3] ** 2 + 1.0e-3))
        w = p["w"]
        return [vx, vy, vz,
                gx + 2 * w * vy + w ** 2 * x + acc * gc[1],
                gy - 2 * w * vx + w ** 2 * y + acc * gc[2],
                gz + acc * gc[3],
                -p["Tmax"] * thr / (p["Isp"] * p["g0"])]

    def event(self, s):
        """The event function h[0] at the state ``s``."""
        return self.network("h", [s[0], s[1], s[2]])[0]


def _integrator(peer: CometPeer, T0: float, da: bool, n_vars: int, tol: float = TOL):
    import daceypy
    from daceypy import DA, array

    class Loop(daceypy.integrator_optimized):
        def __init__(self):
            super().__init__(stateType=array if da else np.ndarray)
            self.n_rhs = 0

        def f(self, s, tau):  # autonomous: dX/dtau = T f(X), T = T0 + dT
            self.n_rhs += 1
            T = T0 + DA(n_vars + 1) if da else T0
            out = peer.rhs(s)
            return array([T * v for v in out]) if da else T * np.array(out)

    integ = Loop()
    integ.loadTime(0.0, 1.0)
    integ.loadTol(tol, tol)
    integ.loadStepSize()
    return integ


def nominal_duration(case) -> tuple[float, float]:
    from ettcli import build_system
    from ettcli.engine.cache import IntegratorCache
    from ettcli.engine.integrators import find_event
    from ettcli.model.problem import problem_from_case

    system = build_system(case)
    return float(find_event(system, problem_from_case(system), IntegratorCache(enabled=False))[0] - system.t0), system.t0


def run_dace(case_path: str, out: str, tol: float = TOL) -> dict:
    t_all = time.perf_counter()
    from daceypy import DA, array

    from ettcli import load_case
    from ettcli.algebra.polynomial import basis
    from ettcli.engine.ettmap import EttMap
    from ettcli.io.ettfile import write_ett

    case = load_case(case_path)
    c = case.model
    t = time.perf_counter()
    T0, t0 = nominal_duration(case)
    t_nominal = time.perf_counter() - t
    t = time.perf_counter()
    peer = CometPeer(case)
    names = list(c.expansion.variables)
    k, n = c.expansion.order, len(names)
    DA.init(k, n + 1)  # d (n) and dT
    DA.setEps(1e-40)
    init = array([DA(peer.x0[i]) + (DA(names.index(s) + 1) if s in names else 0.0) for i, s in enumerate(peer.state)])
    integ = _integrator(peer, T0, True, n, tol)
    t_setup = time.perf_counter() - t
    t = time.perf_counter()
    xf = integ.propagate(init, 0.0, 1.0)[-1]
    t_int = time.perf_counter() - t
    t = time.perf_counter()
    g = peer.event(xf)  # h(x(1)): a polynomial in (d, dT)
    M = array([DA(i + 1) for i in range(n)] + [g - g.cons()])
    dT = M.invert()[n].plug(n + 1, 0.0)
    xe = xf.eval(array([DA(i + 1) for i in range(n)] + [dT]))
    t_inv = time.perf_counter() - t
    b = basis(n, k)
    outs = list(case.outputs)
    coeffs = np.zeros((len(outs), b.n_terms))
    for j, o in enumerate(outs):
        poly = (dT + (T0 + t0)) if o == "t" else xe[peer.state.index(o)]
        for ti, ex in enumerate(b.exponents):
            coeffs[j, ti] = poly.getCoefficient(list(map(int, ex)) + [0])
    nominal_in = np.array([c.initial_state[v] for v in names])
    write_ett(EttMap("event", k, names, outs, nominal_in, coeffs[:, 0].copy(), coeffs), out, force=True)
    return {"variant": "dace", "nominal": t_nominal, "build": t_setup, "integrate": t_int, "invert": t_inv,
            "tol": tol, "rhs_evals": integ.n_rhs, "g_nominal": float(g.cons()), "peak_mb": _peak_mb(),
            "wall": time.perf_counter() - t_all}


def estimate(case_path: str, order: int) -> dict:
    """DA's integration time without running it: the RK78 step control reads only the constant
    parts, so a float run with the same integrator takes the DA run's steps; times the cost of
    one DA right-hand side at ``order`` (timed, median of 3)."""
    from daceypy import DA, array

    from ettcli import load_case

    case = load_case(case_path)
    n = len(case.model.expansion.variables)
    T0, _ = nominal_duration(case)
    peer = CometPeer(case)
    integ = _integrator(peer, T0, False, n)
    t = time.perf_counter()
    xf = integ.propagate(peer.x0.copy(), 0.0, 1.0)[-1]
    t_float = time.perf_counter() - t
    g_end = float(peer.event(xf))
    DA.init(order, n + 1)
    names = list(case.model.expansion.variables)
    s = array([DA(peer.x0[i]) + (DA(names.index(v) + 1) if v in names else 0.0) for i, v in enumerate(peer.state)])
    times = []
    for _ in range(3):
        t = time.perf_counter()
        peer.rhs(s)
        times.append(time.perf_counter() - t)
    per = float(np.median(times))
    return {"rhs_evals": integ.n_rhs, "float_seconds": t_float, "h_at_tau1": g_end, "da_rhs_seconds": per,
            "order": order, "mascons": len(peer.mascons), "estimated_da_integrate": per * integ.n_rhs}


# --------------------------------------------------------------------------- driver
def child(args) -> None:
    if args.child in ("dace", "dace-tight"):
        _start_as_the_cli()  # as run_ett does for ett's variants
        _cold_means_compiled()  # run_ett does it for ett's variants, after its timed imports
        res = run_dace(args.case, args.out, args.tol if args.child == "dace" else args.tol / 10)
        res["variant"] = args.child
    else:
        res = run_ett(args.case, args.cache, args.child, args.out)
    print("BENCH " + json.dumps(res))


def spawn(variant: str, case: str, cache: str, out: str, tol: float = TOL) -> dict:
    cmd = [sys.executable, __file__, "--child", variant, "--case", case, "--cache", cache, "--out", out, "--tol", repr(tol)]
    load = os.getloadavg()[0]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=child_env(PYTHONHASHSEED="0"))
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)  # the child's CPU time (all its threads)
    if p.returncode != 0:  # reported in the table (its last line) rather than losing the other variants
        print(f"{variant} failed:\n{p.stderr[-3000:]}", file=sys.stderr)
        last = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
        return {"variant": variant, "failed": last[-300:], "process_wall": wall, "cpu": cpu, "load": load}
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("BENCH "))
    res = json.loads(line[6:])
    res.update(process_wall=wall, cpu=cpu, load=load)
    return res


SLOPE_FRACS = (0.05, 0.1, 0.2, 0.4)  # the box fractions of the convergence slope (k+1 expected)
SHOWN_FRACS = (0.1, 1.0)


def direct_errors(case_path: str, maps: dict, fracs=SLOPE_FRACS + (1.0,), n: int = 8, seed: int = 7) -> dict:
    """The independent reference: ``n`` seeded initial states drawn uniformly in ``frac`` times
    the case's uncertainty box (x, y, z +-25 m, m +-0.1 kg), each integrated to the event by
    ``ettcli.simulate`` (heyoka, the full system); per map and fraction the max error of the
    position (m) and of the event time (s)."""
    import ettcli

    pb = ettcli.build_system(ettcli.load_case(case_path)).problem
    hw = np.array([pb.uncertainty[v].half_width for v in pb.variables])
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, (n, len(hw)))
    out = {}
    for frac in fracs:
        d = u * hw * frac
        ref, hit = ettcli.simulate(pb, d)
        if not hit.all():
            raise SystemExit(f"direct integration missed the event at {int((~hit).sum())} of {n} points")
        pos = [pb.outputs.index(o) for o in ("x", "y", "z")]
        ti = pb.outputs.index("t")
        for v, c in maps.items():
            val = c.evaluate(d)
            out[(v, frac)] = (float(np.abs(val[:, pos] - ref[:, pos]).max()), float(np.abs(val[:, ti] - ref[:, ti]).max()))
    return out


def _slope(errors) -> float:
    return float(np.polyfit(np.log(SLOPE_FRACS), np.log(errors), 1)[0])


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True).stdout.strip() or "?"
    except OSError:
        return "?"


def rel_diff(a: np.ndarray, ref: np.ndarray) -> float:
    """max over outputs of max |a - ref| / max |ref| (per output row)."""
    return float(np.max(np.abs(a - ref).max(axis=1) / np.abs(ref).max(axis=1)))


def table(results: list[dict], maps: dict, header: str, direct: dict) -> str:
    dace = next(r for r in results if r["variant"] == "dace")
    base, base_cpu = dace["process_wall"], dace["cpu"]
    ref = maps.get("ett-cold")
    cols = ["nominal", "build", "integrate", "invert", "peak_mb", "process_wall", "process_cpu", "load"]
    fracs = SHOWN_FRACS
    dcols = [f"pos / t error vs direct, {f:g} box" for f in fracs] + ["slope of pos error"]
    lines = [header, "", "| variant | " + " | ".join(cols) + " | wall / DA's | cpu / DA's | map diff vs ett-cold | " + " | ".join(dcols)
             + " |", "|---" * (len(cols) + 4 + len(dcols)) + "|"]
    for r in results:
        v = r["variant"]
        if "failed" in r:
            lines.append(f"| {v} | failed after {r['process_wall']:.0f} s: {r['failed']} |")
            continue
        if v.startswith("dace"):
            vals = [r["nominal"], r["build"], r["integrate"], r["invert"]]
        else:  # ett's stages (expansion.py): event = the nominal event, expand_event + invert = the event map
            vals = [r.get("event"), r.get("build"), r.get("integrate"), r.get("expand_event", 0.0) + r.get("invert", 0.0)]
        vals += [r["peak_mb"], r["process_wall"], r["cpu"], r["load"]]
        cells = [f"{x:.2f}" if isinstance(x, (int, float)) else "-" for x in vals]
        diff = "- (another point)" if v == "ett-warm" else f"{rel_diff(maps[v], ref):.1e}" if ref is not None else "-"
        name = f"{v} (tol {r['tol']:g})" if v.startswith("dace") else v
        errs = [f"{direct[(v, f)][0]:.1e} m / {direct[(v, f)][1]:.1e} s" if (v, f) in direct else "-" for f in fracs]
        errs.append(f"{_slope([direct[(v, f)][0] for f in SLOPE_FRACS]):.2f}" if (v, SLOPE_FRACS[0]) in direct else "-")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {r['process_wall'] / base:.2f} | {r['cpu'] / base_cpu:.2f} | {diff} | "
                     + " | ".join(errs) + " |")
    lines += ["", "Times in s, peak RSS in MiB, measured in this run, each variant in a fresh process; process_cpu = "
              "its user + system CPU time (all threads), load = the 1-minute load average when it started (the "
              "machine is shared: wall times grow with the load, CPU times much less). wall (cpu) / "
              "DA's = the variant's process wall (CPU) time over DA's at tolerance 1e-13 (< 1: faster than DA). Map diff = max over outputs of "
              "max |coefficient - ett-cold's| / max |ett-cold's coefficient of that output|. nominal = finding the "
              "nominal event (DA: T0 by ett's find_event, as bench/expand.py); build = ett's variational system "
              "(formulated and compiled cold, read from the cache warm), DA's setup; integrate = the flow; invert = "
              "the event's expansion and inversion. Error vs direct = max over 8 seeded initial states, uniform in "
              "the fraction shown of the case's uncertainty box (x, y, z +-25 m, m +-0.1 kg), of |map - direct "
              "integration to the event| (ettcli.simulate: heyoka, the full system) in position (m) and event time (s); "
              f"slope = least-squares slope of log(position error) against log(fraction) over {SLOPE_FRACS} "
              "(an order-k map's truncation error: k+1); ett-warm's map is of another point and weights, not checked."]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="order 2 in the 262-mascon field (shape/mascons_500.csv)")
    ap.add_argument("--order", type=int, help="expansion order (default 4; 2 with --smoke)")
    ap.add_argument("--mascons", help="the field's CSV relative to the case (default shape/mascons.csv)")
    ap.add_argument("--estimate", action="store_true", help="print DA's step count and estimated time only")
    ap.add_argument("--variants", default="dace,dace-tight,ett-cold,ett-warm",
                    help="comma-separated (dace-tight: DA at a tenth of --tol)")
    ap.add_argument("--results", help="where to write the table (markdown; default bench/results/comet_expand.md "
                                      "for the case's configuration, comet_expand_k<order>_<field>.md otherwise)")
    ap.add_argument("--tol", type=float, default=TOL, help=f"the DA integrator's tolerance (default {TOL:g})")
    ap.add_argument("--keep", help="copy the maps (<variant>.h5) and the case run into this folder")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    precompile()
    order = args.order or (2 if args.smoke else 4)
    mascons = args.mascons or (SMOKE_MASCONS if args.smoke else FULL_MASCONS)
    full = order == 4 and mascons == FULL_MASCONS
    results_path = Path(args.results or ROOT / "bench" / "results" /
                        ("comet_expand.md" if full else f"comet_expand_k{order}_{Path(mascons).stem}.md"))

    from ettcli.io.ettfile import read_ett

    with tempfile.TemporaryDirectory() as tmp:
        case = case_variant(tmp, order, mascons)
        if args.estimate:
            print(json.dumps(estimate(case, order)))
            return
        cache = os.path.join(tmp, "cache")
        results, maps, ettmaps = [], {}, {}
        for v in args.variants.split(","):
            print(f"running {v} ...", file=sys.stderr, flush=True)
            out = os.path.join(tmp, f"{v}.h5")
            if v == "ett-warm" and "ett-cold" not in maps:
                results.append({"variant": v, "failed": "not run: ett-cold did not fill the cache", "process_wall": 0.0})
                continue
            results.append(spawn(v, case, cache, out, args.tol))
            if "failed" in results[-1]:
                continue
            ettmaps[v] = read_ett(out)
            maps[v] = ettmaps[v].coefficients
            print(f"  {v}: {results[-1]['process_wall']:.1f} s", file=sys.stderr, flush=True)
        print("direct integration of displaced initial states ...", file=sys.stderr, flush=True)
        direct = direct_errors(case, {v: mp for v, mp in ettmaps.items() if v != "ett-warm"})
        if args.keep:
            import shutil

            os.makedirs(args.keep, exist_ok=True)
            for f in [case] + [os.path.join(tmp, f"{v}.h5") for v in maps]:  # noqa: B007
                shutil.copy(f, args.keep)
    import daceypy
    import heyoka

    from ettcli.version import __version__ as ett_version

    dace = next(r for r in results if r["variant"] == "dace")
    header = (f"# Comet landing expand: ett against differential algebra\n\n"
              f"`python bench/comet_expand.py{' --smoke' if args.smoke else ''}"
              f"{f' --order {args.order}' if args.order else ''}{f' --mascons {args.mascons}' if args.mascons else ''}`: "
              f"cases/comet_67p/landing.yaml at order {order} in (x, y, z, m), field {mascons} "
              f"({len(np.loadtxt(CASE.parent / mascons, delimiter=',', skiprows=1))} mascons); DA tolerance {args.tol:g} "
              f"(abs and rel; dace-tight: a tenth of it); DA right-hand sides (RK78, 13 per step): "
              + ", ".join(f"{r['variant']} {r.get('rhs_evals', '-')}" for r in results if r["variant"].startswith("dace"))
              + f"; h at the DA nominal event {dace.get('g_nominal', float('nan')):.1e} km before inversion. "
              "Issue 13 item 7's goal: ett-cold faster than DA (wall / DA's < 1), ett-warm >= 5x faster (<= 0.2). "
              "heyoka's own disk cache off in every child (cold = compiled; bench/expand.py _cold_means_compiled).\n"
              f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, commit {_commit()}, "
              f"ett {ett_version}, heyoka {heyoka.__version__}, daceypy {getattr(daceypy, '__version__', '?')}, "
              f"python {platform.python_version()}, load average at the end {os.getloadavg()[0]:.2f} "
              f"({os.cpu_count()} cores, shared).")
    text = table(results, maps, header, direct)
    print(text)
    results_path.parent.mkdir(parents=True, exist_ok=True)
    from ettcli.atomic import write_bytes_atomic

    write_bytes_atomic(results_path, (text + "\n").encode(), force=True)  # atomic, a bench result is rewritten


if __name__ == "__main__":
    main()
