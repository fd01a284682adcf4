"""Benchmark: cold and warm `expand` of the drone gate case against differential algebra (issue 14 item 6).

The closed loop of cases/drone_racing/gate.yaml: 16 states, a 2,788-parameter SIREN, order 4
in 6 variables (210 terms). Each variant runs in a fresh child process (a cold build must not
find heyoka's in-process JIT cache warm; peak RSS and CPU time are per process, read by
``os.wait4``), one at a time:

* ``dace``      the peer method, differential algebra, **the baseline of every ratio**: a
                daceypy model of the closed loop written here independently of ettcli's engine
                (:class:`BebopPeer`: case.yaml's Bebop equations, the SIREN with its input
                normalisation and the command map of gate.yaml, all in DA of order k in the 6
                expansion variables plus dT), integrated by daceypy's DA-aware RK78
                (``integrator_optimized``, absolute and relative tolerance 1e-13 as
                bench/expand.py) on the time-rescaled system t = tau (T0 + dT), tau in [0, 1],
                T0 the nominal crossing time from ettcli's ``find_event``; then the event
                g = x(1) - gx is inverted for dT(d) by DACE map inversion, as bench/expand.py's
                ``run_dace``. ettcli is used only to load the case and the weights, to find T0
                and to write the EttMap. The network's W z + b by DACE's weighted sum (one C
                call per weight);
* ``dace-matmul`` the same with numpy's object-array matmul for W z + b (bench/expand.py's way:
                two new DA objects per weight), to show how much of DA's time is that overhead;
* ``ett-cold``  ett's engine, empty integrator cache;
* ``ett-warm``  the cache filled by ett-cold, a new nominal point (+1e-3 on every state) and
                new weights (x1.01): the same structure, so the cached build is reused.

Correctness first: ``--smoke`` runs the three at order 2 and requires DA and ett-cold to agree
to SMOKE_RTOL of the largest coefficient of each output. A full run (the default) does the
smoke check first, then estimates DA's time at the full order from the smoke run's number of
right-hand-side evaluations (the DA step control reads constant parts only, so the steps do
not depend on the order) times one evaluation's time at that order (``dace-rate``), and runs
the highest order <= the case's whose estimate fits ``--da-budget``, stating it.

Printed and written to bench/results/drone_expand.md (``--smoke``: drone_expand_smoke.md):
build / integrate / invert times, peak RSS, process wall and CPU time, ratio to DA, the load
average when each child started, the map difference to ett-cold, and each map's error
against direct integration of displaced starts (ettcli.simulate) at 1% and 10% of the case's
box (the full box is past the order-4 map's convergence, cases/drone_racing/README.md).

Usage: ``python bench/drone_expand.py [--smoke] [--skip-dace] [--da-budget 1800]``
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
CASE = ROOT / "cases" / "drone_racing" / "gate.yaml"
RESULTS = ROOT / "bench" / "results"
sys.path.insert(0, str(ROOT / "bench"))

from _children import child_env, precompile  # noqa: E402
from expand import weighted_matvec  # noqa: E402  (the DA peers' one network matvec)

#: DA integrator tolerance, absolute and relative (bench/expand.py's)
DA_TOL = 1e-13
#: DA against ett at order 2, relative to each output's largest coefficient: DA's RK78 at 1e-13
#: and ett's Taylor integrator at machine precision agree to ~1e-9 on siren_lander3d (README);
#: 1e-8 leaves a factor 10 for the longer (2.9 s) and stiffer (rotor tau 0.06 s) flight here
SMOKE_RTOL = 1e-8
#: the states, in the order of gate.yaml's ``state`` (checked against the case when loaded)
STATE = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r", "w1", "w2", "w3", "w4"]


# --------------------------------------------------------------------------- the DA peer
class BebopPeer:
    """The closed loop of gate.yaml, written for daceypy's DA (works on any numbers that have
    ``+ - * /`` with floats and ``.sin()``/``.cos()`` methods, i.e. ``daceypy.DA``).

    Written from case.yaml's ``definitions`` and ``dynamics`` line by line (gate.yaml has the
    same, with the command ``u_i`` replaced by the network's output ``N[i]``), not from ettcli's
    parsed expressions; the network from ettcli/model/networks.py's convention:
    z0 = a * x + c (``input_bounds`` onto [-1, 1]), z_i = sin(omega0 W_i z_{i-1} + b_i),
    y = W_L z + b_L (linear last layer, omega0 not on the bias).

    ``matvec``: the layers' W z + b by DACE's weighted sum (``"weighted"``, the default: one
    C call ``acc <- acc + W_ij z_j`` per weight, about 2x faster than the alternative) or by
    numpy's matmul on an object array of DA (``"matmul"``, as bench/expand.py's peer: a new DA
    product and a new DA sum per weight). The two agree to rounding.
    """

    def __init__(self, model, layers, matvec: str = "weighted"):
        self.matvec = matvec
        if list(model.state) != STATE:
            raise SystemExit(f"the DA peer is written for the states {STATE}; the case has {list(model.state)}")
        spec = model.networks["N"]
        if spec.activation != "sin" or list(spec.inputs) != STATE:
            raise SystemExit("the DA peer is written for gate.yaml's SIREN N(x, ..., w4)")
        self.P = {k: float(v) for k, v in model.parameters.items()}
        lo = np.array([b[0] for b in spec.input_bounds], dtype=np.float64)
        hi = np.array([b[1] for b in spec.input_bounds], dtype=np.float64)
        self.a_in, self.c_in = 2.0 / (hi - lo), -(hi + lo) / (hi - lo)  # lo -> -1, hi -> +1
        w0 = float(spec.omega0)
        self.hidden = [(w0 * W, b) for W, b in layers[:-1]]  # omega0 on the weights, not on the bias
        self.last = layers[-1]

    def network(self, s):
        from daceypy import array

        z = array([s[i] * self.a_in[i] + self.c_in[i] for i in range(len(STATE))])
        if self.matvec == "matmul":  # numpy's object-array matmul: one DA product and one DA sum per weight
            for W, b in self.hidden:
                z = (W @ z + b).sin()
            W, b = self.last
            return W @ z + b
        for W, b in self.hidden:
            z = array([u.sin() for u in weighted_matvec(W, z, b)])
        W, b = self.last
        return weighted_matvec(W, z, b)

    def rhs(self, s) -> list:
        """ds/dt at the state ``s`` (16 numbers in STATE's order), as a list of 16."""
        P = self.P
        x, y, z, vx, vy, vz, phi, theta, psi, p, q, r, w1, w2, w3, w4 = (s[i] for i in range(16))
        N = self.network(s)
        wmin, wmax, tau = P["wmin"], P["wmax"], P["tau"]
        wc1 = wmin + 0.5 * (N[0] + 1.0) * (wmax - wmin)  # commanded rotor speeds, rpm
        wc2 = wmin + 0.5 * (N[1] + 1.0) * (wmax - wmin)
        wc3 = wmin + 0.5 * (N[2] + 1.0) * (wmax - wmin)
        wc4 = wmin + 0.5 * (N[3] + 1.0) * (wmax - wmin)
        dw1 = (wc1 - w1) / tau  # first-order rotor dynamics
        dw2 = (wc2 - w2) / tau
        dw3 = (wc3 - w3) / tau
        dw4 = (wc4 - w4) / tau
        cph, sph = phi.cos(), phi.sin()
        cth, sth = theta.cos(), theta.sin()
        cps, sps = psi.cos(), psi.sin()
        R11 = cth * cps  # R = Rz(psi) Ry(theta) Rx(phi), body -> world
        R12 = sph * sth * cps - cph * sps
        R13 = cph * sth * cps + sph * sps
        R21 = cth * sps
        R22 = sph * sth * sps + cph * cps
        R23 = cph * sth * sps - sph * cps
        R31 = -sth
        R32 = sph * cth
        R33 = cph * cth
        vbx = R11 * vx + R21 * vy + R31 * vz  # body-frame velocity R^T v
        vby = R12 * vx + R22 * vy + R32 * vz
        vbz = R13 * vx + R23 * vy + R33 * vz
        wsum = w1 + w2 + w3 + w4
        T = -P["kw"] * (w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4) - P["kh"] * (vbx * vbx + vby * vby) \
            - P["kz"] * vbz * wsum
        Dx = -P["kx"] * vbx * wsum
        Dy = -P["ky"] * vby * wsum
        Mx = P["kp"] * (w1 * w1 - w2 * w2 - w3 * w3 + w4 * w4) + P["kpv"] * vby
        My = P["kq"] * (w1 * w1 + w2 * w2 - w3 * w3 - w4 * w4) + P["kqv"] * vbx
        Mz = P["kr1"] * (-w1 + w2 - w3 + w4) + P["kr2"] * (-dw1 + dw2 - dw3 + dw4) - P["krr"] * r
        Ix, Iy, Iz = P["Ix"], P["Iy"], P["Iz"]
        return [vx, vy, vz,
                R11 * Dx + R12 * Dy + R13 * T,
                R21 * Dx + R22 * Dy + R23 * T,
                P["g"] + R31 * Dx + R32 * Dy + R33 * T,
                p + (sph * q + cph * r) * sth / cth,
                cph * q - sph * r,
                (sph * q + cph * r) / cth,
                (Mx - (Iz - Iy) * q * r) / Ix,  # I w' = M - w x I w
                (My - (Ix - Iz) * p * r) / Iy,
                (Mz - (Iy - Ix) * p * q) / Iz,
                dw1, dw2, dw3, dw4]


def load_peer(case_path, order: int | None = None, matvec: str = "weighted"):
    """(case, BebopPeer) for gate.yaml; ettcli only loads the case file and the weights."""
    from ettcli import load_case
    from ettcli.model.networks import load_weights

    case = load_case(case_path)
    if order is not None:
        case.model.expansion.order = int(order)
    c = case.model
    if c.name != "drone_racing_gate":
        raise SystemExit("the DA peer is written for cases/drone_racing/gate.yaml only")
    spec = c.networks["N"]
    return case, BebopPeer(c, load_weights(spec, case.resolve(spec.weights), "N"), matvec)


def run_dace(case_path: str, out: str, order: int, tol: float = DA_TOL, matvec: str = "weighted") -> dict:
    """The DA map of gate.yaml's crossing at ``order``; written to ``out`` as an EttMap."""
    t_all = time.perf_counter()
    import daceypy
    from daceypy import DA, array

    from ettcli import build_system
    from ettcli.algebra.polynomial import basis
    from ettcli.engine.cache import IntegratorCache
    from ettcli.engine.ettmap import EttMap
    from ettcli.engine.integrators import find_event
    from ettcli.io.ettfile import write_ett
    from ettcli.model.problem import problem_from_case

    t_imports = time.perf_counter() - t_all
    t = time.perf_counter()
    case, peer = load_peer(case_path, order, matvec)
    t_load = time.perf_counter() - t
    c = case.model
    t = time.perf_counter()
    system = build_system(case)  # only to find the nominal crossing time, as bench/expand.py
    T0 = find_event(system, problem_from_case(system), IntegratorCache(enabled=False))[0] - system.t0
    t_event = time.perf_counter() - t
    names = list(c.expansion.variables)
    k = c.expansion.order
    m = len(names)

    t = time.perf_counter() - t_load  # the build: loading the case and weights, DA set-up
    DA.init(k, m + 1)  # the m expansion variables, then dT
    DA.setEps(1e-40)
    T = T0 + DA(m + 1)
    n_eval = [0]

    class Loop(daceypy.integrator_optimized):
        def __init__(self):
            super().__init__(stateType=array)

        def f(self, s, tau):  # d s / d tau = T f(s): the system in rescaled time
            n_eval[0] += 1
            return T * array(peer.rhs(s))

    x0 = [float(c.initial_state[s]) for s in c.state]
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
    # the event g = x - gx at tau = 1, a polynomial in (d, dT); (d, dT) -> (d, g - g0) is inverted
    # and g = 0 imposed (g0, the residual of the DA nominal at T0, is ~1e-13 m)
    g = xf[STATE.index("x")] - c.parameters["gx"]
    g0 = g.cons()
    M = array([DA(i + 1) for i in range(m)] + [g - g0])
    Minv = M.invert()
    dT = Minv[m].plug(m + 1, -g0)
    args = array([DA(i + 1) for i in range(m)] + [dT])
    xe = xf.eval(args)
    t_inv = time.perf_counter() - t
    b = basis(m, k)
    outs = list(case.outputs)
    coeffs = np.zeros((len(outs), b.n_terms))
    for j, o in enumerate(outs):
        poly = (dT + (T0 + system.t0)) if o == "t" else xe[STATE.index(o)]
        for ti, ex in enumerate(b.exponents):
            coeffs[j, ti] = poly.getCoefficient(list(map(int, ex)) + [0])
    nominal_in = np.array([c.initial_state[v] for v in names], dtype=np.float64)
    write_ett(EttMap("event", k, names, outs, nominal_in, coeffs[:, 0].copy(), coeffs,
                     attrs={"engine": "daceypy RK78 (bench/drone_expand.py)", "da_tol": tol}), out, force=True)
    return {"variant": "dace" if matvec == "weighted" else "dace-matmul", "order": k, "imports": t_imports,
            "event": t_event, "setup": t_setup, "integrate": t_int, "invert": t_inv, "rhs_evals": n_eval[0], "T0": T0, "g0": g0,
            "wall": time.perf_counter() - t_all}


def dace_rate(case_path: str, order: int, evals: int = 13) -> dict:
    """Seconds per right-hand-side evaluation in DA of ``order`` (6 variables + dT) at a state with
    full polynomials, for each matvec of :class:`BebopPeer`."""
    from daceypy import DA, array

    res = {"variant": "dace-rate", "order": int(order)}
    for matvec in ("weighted", "matmul"):
        case, peer = load_peer(case_path, order, matvec)
        c = case.model
        names = list(c.expansion.variables)
        m = len(names)
        DA.init(int(order), m + 1)
        DA.setEps(1e-40)
        s = array([DA(float(c.initial_state[n])) + (DA(names.index(n) + 1) if n in names else 0.0) for n in c.state])
        T = 2.9 + DA(m + 1)
        s = s + 1e-3 * T * array(peer.rhs(s))  # every component a full polynomial, as during the integration
        t = time.perf_counter()
        for _ in range(evals):
            T * array(peer.rhs(s))
        res[matvec] = (time.perf_counter() - t) / evals
    return res


# --------------------------------------------------------------------------- children
def child(args) -> None:
    if args.child.startswith("dace"):
        from expand import _cold_means_compiled, _start_as_the_cli

        _start_as_the_cli()  # as bench/expand.py's run_ett does for ett's variants
        _cold_means_compiled()
    if args.child in ("dace", "dace-matmul"):
        res = run_dace(args.case, args.out, args.order, matvec="weighted" if args.child == "dace" else "matmul")
    elif args.child == "dace-rate":
        res = dace_rate(args.case, args.order)
    else:
        import expand  # bench/expand.py's ett variants (cold, warm: new point and weights)

        res = expand.run_ett(args.case, args.cache, args.child, args.out, order=args.order)
    print("BENCH " + json.dumps(res), flush=True)


def spawn(variant: str, order: int, case: str, cache: str, out: str) -> dict:
    """One fresh child process; its result with process wall, CPU time, peak RSS and the load average."""
    cmd = [sys.executable, __file__, "--child", variant, "--order", str(order), "--case", case, "--cache", cache,
           "--out", out]
    load = os.getloadavg()[0]
    print(f"running {variant} (order {order}, load {load:.2f}) ...", file=sys.stderr, flush=True)
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=fo, stderr=fe, text=True, env=child_env(PYTHONHASHSEED="0"))
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        fo.seek(0)
        fe.seek(0)
        stdout, stderr = fo.read(), fe.read()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{variant} (order {order}) failed:\n{stderr[-3000:]}")
    res = json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("BENCH "))[6:])
    res.update(process_wall=wall, cpu=ru.ru_utime + ru.ru_stime, peak_mb=ru.ru_maxrss / 1024.0, load=load)
    return res


# --------------------------------------------------------------------------- checks
def rel_diff(a: np.ndarray, ref: np.ndarray) -> float:
    """max over outputs of max |a - ref| / max |ref| (each output's largest coefficient)."""
    return float(np.max(np.abs(a - ref).max(axis=1) / np.abs(ref).max(axis=1)))


def direct_errors(maps: dict, case_path: str, fractions=(0.01, 0.1), n: int = 16, seed: int = 11) -> dict:
    """Each map's max |map - direct integration| per output at ``n`` starts uniform in
    ``fraction`` x the case's box (ettcli.simulate: the full closed loop by heyoka, machine
    tolerance), the same seeded starts for every map: {variant: {fraction: (n_out,)}}."""
    from ettcli import build_system, load_case, simulate
    from ettcli.model.problem import problem_from_case

    case = load_case(case_path)
    system = build_system(case)
    pb = problem_from_case(system)
    hw = np.array([case.model.uncertainty[v].half_width for v in pb.variables])
    rng = np.random.default_rng(seed)
    unit = rng.uniform(-1.0, 1.0, (n, len(hw)))
    res = {v: {} for v in maps}
    for f in fractions:
        d = unit * hw * f
        ref, hit = simulate(pb, d)
        if not hit.all():
            raise SystemExit(f"direct integration: {int((~hit).sum())} of {n} starts at {f:.0%} of the box miss the gate plane")
        for v, mp in maps.items():
            res[v][f] = np.abs(mp.evaluate(d) - ref).max(axis=0)
    return res


# --------------------------------------------------------------------------- tables
COLS = [("imports", "imports"), ("setup", "setup"), ("event", "T0 search"), ("build", "build"), ("integrate", "integrate"), ("invert", "invert"),
        ("peak_mb", "peak RSS MiB"), ("process_wall", "process wall"), ("cpu", "CPU")]


def _get(r: dict, key: str):
    if key == "setup" and "system" in r:  # ett: case -> heyoka system (weights included)
        return r["system"]
    if key == "build" and "build" not in r:  # ett: symbolic formulation + JIT compilation
        return r.get("formulate", 0.0) + r.get("compile", 0.0) if "compile" in r else None
    if key == "integrate" and "integrate" not in r:
        return r.get("total_expand")
    if key == "invert" and "expand_event" in r:  # ett: the event map's composition + inversion
        return r["expand_event"] + r.get("invert", 0.0)
    if key == "event" and r.get("variant", "").startswith("ett"):
        return r.get("event")
    return r.get(key)


def table(results: list, maps: dict, errors: dict, outputs: list, order: int, note: str) -> str:
    base = next((r for r in results if r["variant"] == "dace"), None)
    ref = maps.get("ett-cold")
    head = ["variant", "load at start"] + [h for _, h in COLS] + ["wall / DA", "CPU / DA", "map vs ett-cold"]
    lines = [f"Order {order}, 6 variables (x, y, z, vx, vy, vz), 16 states, 2,788-parameter SIREN; "
             f"{os.cpu_count()} cores, {platform.machine()}. Times in s.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        v = r["variant"]
        cells = [v, f"{r['load']:.2f}"]
        for key, _ in COLS:
            x = _get(r, key)
            cells.append(f"{x:.2f}" if isinstance(x, (int, float)) else "-")
        for key in ("process_wall", "cpu"):
            cells.append(f"{r[key] / base[key]:.2f}" if base else "-")
        if v == "ett-warm":
            cells.append("(another point)")
        elif ref is not None and v in maps:
            cells.append(f"{rel_diff(maps[v], ref):.1e}")
        else:
            cells.append("-")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Columns: setup = ett's case -> heyoka system (build_system), DA's case, weights and DA "
              "set-up; T0 search = the nominal crossing by heyoka (DA: ettcli's build_system + find_event, as "
              "bench/expand.py); build = ett's symbolic formulation + JIT compilation (warm: the cache load); "
              "invert = the event map (ett: expand_event + invert; DA: DACE inversion + composition). "
              "process wall and CPU (user + system, all threads) of the child process, imports included.",
              "", "Map vs ett-cold: max over outputs of max |coefficient - ett-cold's| / ett-cold's largest "
              "coefficient of that output. Ratios: to this run's dace child (the faster DA). ett-warm expands about another point "
              "(+1e-3 on every state) with other weights (x1.01), so its map is not compared.", ""]
    if errors:
        fr = sorted(next(iter(errors.values())).keys())
        head = ["map"] + [f"{o} at {f:.0%}" for f in fr for o in outputs]
        lines += ["Max |map - direct integration| over 16 seeded starts uniform in 1% and 10% of the box "
                  "(ettcli.simulate, machine tolerance; units m, m/s, s):", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for v, e in errors.items():
            lines.append("| " + " | ".join([v] + [f"{e[f][j]:.1e}" for f in fr for j in range(len(outputs))]) + " |")
        lines.append("")
    lines.append(note)
    return "\n".join(lines) + "\n"


def provenance(case_path: str, results: list) -> str:
    """Versions, file hashes, date and the children's raw results (JSON), for the results file."""
    import hashlib
    from importlib.metadata import version

    def sha(p):
        return hashlib.sha256(Path(p).read_bytes()).hexdigest()[:16]

    from ettcli import load_case

    case = load_case(case_path)
    spec = case.model.networks["N"]
    vers = ", ".join(f"{n} {version(n)}" for n in ("ettcli", "heyoka", "daceypy", "numpy"))
    lines = ["", f"Provenance: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; Python "
             f"{platform.python_version()}, {vers}; {Path(case_path).name} sha256 {sha(case_path)}..., "
             f"{spec.weights} sha256 {sha(case.resolve(spec.weights))}...; accuracy starts seed 11.", "",
             "Raw results of the children (JSON, times in s):", "", "```"]
    lines += [json.dumps(r, sort_keys=True) for r in results]
    return "\n".join(lines + ["```", ""])


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_set(variants, order, case, tmp, tag):
    from ettcli.io.ettfile import read_ett

    cache = os.path.join(tmp, f"cache-{tag}")
    results, maps, ett_maps = [], {}, {}
    for v in variants:
        out = os.path.join(tmp, f"{tag}-{v}.h5")
        results.append(spawn(v, order, case, cache, out))
        mp = read_ett(out)
        ett_maps[v] = mp
        maps[v] = mp.coefficients
    return results, maps, ett_maps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(CASE))
    ap.add_argument("--smoke", action="store_true", help="order 2 only, with the DA/ett agreement check")
    ap.add_argument("--skip-dace", action="store_true", help="ett variants only (no ratios)")
    ap.add_argument("--da-budget", type=float, default=1800.0,
                    help="largest estimated DA time (s) at the full order; past it a lower order is run")
    ap.add_argument("--output", default=None, help="the results table (default bench/results/drone_expand[_smoke].md)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--order", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    precompile()

    from ettcli import load_case

    case_order = load_case(args.case).model.expansion.order
    outputs = list(load_case(args.case).outputs)
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    notes = []
    with tempfile.TemporaryDirectory() as tmp:
        ett_variants = ["ett-cold", "ett-warm"]
        if args.skip_dace:
            order = 2 if args.smoke else case_order
            results, maps, ett_maps = run_set(ett_variants, order, args.case, tmp, "run")
            notes.append("DA skipped (--skip-dace): no ratios.")
        else:
            # correctness first: DA and ett at order 2 must agree
            first = ["dace", "dace-matmul", *ett_variants] if args.smoke else ["dace", "ett-cold"]
            results, maps, ett_maps = run_set(first, 2, args.case, tmp, "smoke")
            d2 = rel_diff(maps["dace"], maps["ett-cold"])
            smoke = next(r for r in results if r["variant"] == "dace")
            print(f"smoke (order 2): DA vs ett-cold {d2:.1e} of each output's largest coefficient (need < "
                  f"{SMOKE_RTOL:g}); DA {smoke['rhs_evals']} right-hand-side evaluations, integrate "
                  f"{smoke['integrate']:.1f} s", flush=True)
            if not d2 < SMOKE_RTOL:
                raise SystemExit(f"DA and ett disagree at order 2 ({d2:.1e} > {SMOKE_RTOL:g}): decide which is "
                                 "right by direct integration before timing anything")
            n_eval = smoke["rhs_evals"]
            notes.append(f"Smoke check (order 2): DA vs ett-cold {d2:.1e} (< {SMOKE_RTOL:g}). DA took {n_eval} "
                         f"right-hand-side evaluations ({n_eval / 13:.0f} RK78 steps of 13 stages, rejected ones "
                         f"included), {smoke['integrate'] / n_eval * 1e3:.1f} ms each at order 2.")
            order = 2
            if not args.smoke:
                order = None
                for k in range(case_order, 2, -1):
                    rate = spawn("dace-rate", k, args.case, "", os.path.join(tmp, "rate.h5"))
                    est = (rate["weighted"] + rate["matmul"]) * n_eval
                    notes.append(f"Estimated DA integration at order {k} (the step control reads constant parts "
                                 f"only, so the steps are the smoke run's): {n_eval} evaluations x "
                                 f"({rate['weighted'] * 1e3:.1f} + {rate['matmul'] * 1e3:.1f} ms, dace + dace-matmul) "
                                 f"= {est:.0f} s (budget {args.da_budget:.0f} s).")
                    if est <= args.da_budget:
                        order = k
                        break
                if order is None:
                    order = 2
                    notes.append("No order above 2 fits the DA budget: the table is the order-2 check's.")
                else:
                    if order < case_order:
                        notes.append(f"**Order {order}, not the case's {case_order}**: DA at order {case_order} "
                                     "would exceed the budget; ett and DA both run at this stated smaller order.")
                    results, maps, ett_maps = run_set(["dace", "dace-matmul", *ett_variants], order, args.case,
                                                      tmp, "full")
        errors = direct_errors({v: mp for v, mp in ett_maps.items() if v != "ett-warm"}, args.case)
    load1 = os.getloadavg()
    notes.append(f"Load average (1, 5, 15 min): {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f} at the start, "
                 f"{load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f} at the end; the whole run took "
                 f"{time.perf_counter() - t_start:.0f} s. Peak RSS goal < 4096 MiB. DA tolerance {DA_TOL:g} "
                 "(absolute and relative), RK78. heyoka's own disk cache off in every child (cold = compiled; "
                 "bench/expand.py _cold_means_compiled).")
    text = "# bench/drone_expand.py" + (" --smoke" if args.smoke else "") + "\n\n" + \
        table(results, maps, errors, outputs, order, "\n\n".join(notes)) + provenance(args.case, results)
    print(text)
    _write(Path(args.output) if args.output else RESULTS / ("drone_expand_smoke.md" if args.smoke else "drone_expand.md"),
           text)


if __name__ == "__main__":
    main()
