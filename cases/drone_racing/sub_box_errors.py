"""How far a single gate map holds: the order-k map of a sub-box of the ETT box, expanded at
the sub-box's centre, against direct integration of the full closed loop at the sub-box's 64
corners and its 12 face centres (the corners are where a truncated series is worst).

A sub-box is given in fractions of the ETT box (+-0.5 m, +-1 m/s): ``--centre -0.75`` and
``--half 0.25`` is the sub-box [-1, -0.5] in every direction (the starts behind the nominal one
and moving away from the gate). Printed per sub-box: the map's error in the crossing point
(hypot of y and z) at the corners (largest, median) and at the face centres (largest), the
expansion's time, and the largest |roll| and |pitch| along the closed-loop flights from the
corners (sampled every 0.01 s: how far those flights are from the Euler angles' singularity
at 90 deg pitch). ``--scan`` also prints the crossing point along the line from the centre
through the worst corner out to twice its distance, flown at two tolerances: how smooth the
closed loop's outcome is where the map fails. This is the measurement behind the README's
statement of how many sub-domains piecewise maps would need over the issue's box.

Usage: ``python cases/drone_racing/sub_box_errors.py [--order 4] [--centre C] [--half H] ...``
(``--weights cases/drone_racing/weights/gcnet_gate.h5`` for the network the README's tables measured)
(several ``--centre``/``--half`` pairs measure several sub-boxes; the default set is the
README's).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BOX = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])  # the ETT box's half-widths: x, y, z (m), vx, vy, vz (m/s)
#: (centre, half-width) in fractions of the ETT box, the same in every direction
DEFAULT = [(0.0, 0.25), (0.0, 0.5), (0.0, 1.0), (-0.75, 0.25), (0.75, 0.25), (-0.875, 0.125)]


def sub_box_errors(problem, centre: float, half: float, order: int, cache=None) -> dict:
    """The errors of the order-``order`` map of one sub-box (see the module docstring)."""
    import ettcli

    c, h = centre * BOX, half * BOX
    x0 = np.array(problem.x0, dtype=float, copy=True)
    for name, v in zip(problem.variables, c):
        x0[problem.system.state_names.index(name)] += v
    local = dataclasses.replace(problem, x0=x0, order=order)
    t = time.perf_counter()
    ett = ettcli.expand(local, cache)
    seconds = time.perf_counter() - t
    corners = np.array([c + np.array(s) * h for s in itertools.product((-1.0, 1.0), repeat=6)])
    faces = np.array([c + s * h[i] * np.eye(6)[i] for i in range(6) for s in (-1.0, 1.0)])
    points = np.vstack([corners, faces])
    truth, hit = ettcli.simulate(problem, points, cache=cache)  # deviations from the case's own nominal start
    if not hit.all():
        raise SystemExit(f"sub-box centre {centre}, half {half}: {int((~hit).sum())} of its points miss the gate")
    got = ett.evaluate(points - c[None, :])
    iy, iz = problem.outputs.index("y"), problem.outputs.index("z")
    err = np.hypot(got[:, iy] - truth[:, iy], got[:, iz] - truth[:, iz])
    roll, pitch = _largest_attitude(problem, corners)
    worst = corners[int(np.argmax(err[:64]))]
    return {"centre": centre, "half": half, "order": order, "expand_s": round(seconds, 2),
            "worst_corner": ((worst - c) / h).round().astype(int).tolist(),
            "corner_max_m": float(err[:64].max()), "corner_median_m": float(np.median(err[:64])),
            "face_max_m": float(err[64:].max()), "max_roll_deg": roll, "max_pitch_deg": pitch}


def _fly():
    """closed_loop.py's heyoka flights of the full closed loop (the case folder's module)."""
    import sys

    sys.path.insert(0, str(HERE))
    from closed_loop import fly

    return fly


def _starts(problem, deviations: np.ndarray) -> np.ndarray:
    """Full initial states: the case's nominal start moved by ``deviations`` (one row per start,
    a column per expansion variable)."""
    X0 = np.tile(np.asarray(problem.x0, dtype=float), (len(deviations), 1))
    for j, name in enumerate(problem.variables):
        X0[:, problem.system.state_names.index(name)] += deviations[:, j]
    return X0


def _largest_attitude(problem, deviations) -> tuple[float, float]:
    """The largest |roll| and |pitch| (deg) along the closed-loop flights from ``deviations``
    of the case's nominal start (closed_loop.py's heyoka flights, states every 0.01 s)."""
    system = problem.system
    _, visited = _fly()(system, _starts(problem, deviations), float(problem.event.t_max), tol=1e-10, record_dt=0.01)
    states = np.vstack(visited)
    iphi, ith = system.state_names.index("phi"), system.state_names.index("theta")
    return float(np.degrees(np.abs(states[:, iphi]).max())), float(np.degrees(np.abs(states[:, ith]).max()))


def scan(problem, centre: float, half: float, signs, n: int = 25) -> list[dict]:
    """The crossing point along the line from a sub-box's centre through its corner ``signs``
    (±1 per variable) out to twice that corner: starts ``c + s h signs`` for ``s`` in [0, 2],
    flown by closed_loop.py's heyoka loop at tolerances 1e-10 and 1e-14 (their largest
    difference is reported: a roughness both agree on is the closed loop's, not the
    integrator's)."""
    system, fly = problem.system, _fly()
    c, h = centre * BOX, half * BOX
    ss = np.linspace(0.0, 2.0, n)
    X0 = _starts(problem, c + ss[:, None] * h * np.asarray(signs, dtype=float))
    coarse, fine = (fly(system, X0, float(problem.event.t_max), tol=tol) for tol in (1e-10, 1e-14))
    iy, iz = system.state_names.index("y"), system.state_names.index("z")
    def apart(a, b):  # a flight that crosses at one tolerance and not at the other: infinitely apart
        if np.isnan(a[0]) != np.isnan(b[0]):
            return float("inf")
        return float(np.max(np.abs(a[[iy, iz, 16]] - b[[iy, iz, 16]]))) if np.isfinite(a[0]) else 0.0

    return [{"s": float(s), "y": float(b[iy]), "z": float(b[iz]), "t": float(b[16]), "tolerance_difference": apart(a, b)}
            for s, a, b in zip(ss, coarse, fine)]


def main() -> None:
    import ettcli

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(HERE / "gate.yaml"))
    ap.add_argument("--weights", default=None,
                    help="network N's weights (default: the case's; the README's tables: weights/gcnet_gate.h5)")
    ap.add_argument("--order", type=int, default=4)
    ap.add_argument("--centre", type=float, action="append", help="sub-box centre, fraction of the box")
    ap.add_argument("--half", type=float, action="append", help="sub-box half-width, fraction of the box")
    ap.add_argument("--scan", action="store_true",
                    help="also print the crossing along the line through each sub-box's worst corner")
    ap.add_argument("--json-file", default=None)
    a = ap.parse_args()
    if (a.centre is None) != (a.half is None) or (a.centre and len(a.centre) != len(a.half)):
        raise SystemExit("give --centre and --half in pairs")
    if a.half and min(a.half) <= 0:
        raise SystemExit(f"--half {min(a.half)!r}: a sub-box's half-width must be positive (a fraction of the box)")
    boxes = list(zip(a.centre, a.half)) if a.centre else DEFAULT
    from ettcli.io.case import override_weights

    case = ettcli.load_case(a.case)
    override_weights(case, [f"N={a.weights}"] if a.weights is not None else None, "--weights")
    problem = ettcli.load_problem(case)
    cache = ettcli.IntegratorCache(enabled=False)  # in memory: one build per order for every sub-box
    rows = []
    print(f"order-{a.order} maps of sub-boxes of the ETT box, error of the crossing point (m):")
    print(f"  {'centre':>7} {'half':>6} {'corner max':>11} {'corner median':>14} {'face max':>10} {'expand':>7}"
          f" {'max|roll|':>10} {'max|pitch|':>11}")
    for centre, half in boxes:
        r = sub_box_errors(problem, centre, half, a.order, cache)
        rows.append(r)
        print(f"  {centre:7.3f} {half:6.3f} {r['corner_max_m']:11.3g} {r['corner_median_m']:14.3g} "
              f"{r['face_max_m']:10.3g} {r['expand_s']:6.1f}s {r['max_roll_deg']:8.1f}deg {r['max_pitch_deg']:8.1f}deg",
              flush=True)
        if a.scan:
            r["scan"] = scan(problem, centre, half, r["worst_corner"])
            print(f"    along the line through its worst corner {r['worst_corner']} (s = 1 at the corner):")
            for q in r["scan"]:
                print(f"      s {q['s']:4.2f}  y {q['y']:+.5f} m  z {q['z']:+.5f} m  t {q['t']:.4f} s"
                      f"  (tolerance 1e-10 vs 1e-14: {q['tolerance_difference']:.1e})", flush=True)
    if a.json_file:
        Path(a.json_file).write_text(json.dumps({"case": a.case, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
