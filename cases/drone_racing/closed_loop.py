"""Closed-loop gate accuracy of the cloned G&CNET (gate.yaml), from held-out initial states.

Initial positions and velocities uniform in the ETT box (+-0.5 m, +-1 m/s about gate.yaml's
nominal start), drawn with a seed other than the training data's; each flight integrated by
heyoka (tolerance 1e-12) to the gate plane (x = gx crossed increasing) or to event.t_max.
Printed: misses, the distance to the gate centre at the crossing (median, 90%, max), the
fraction within 10 cm and inside the 1 m square gate, and the nominal flight's crossing.

Usage: ``python cases/drone_racing/closed_loop.py [--samples 200] [--seed 8] [--weights W.h5]``
(seed 7 is the monitor flights' on which the DAgger (dagger.yaml) and closed-loop trainings select
the network: refused)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TUMBLE = np.deg2rad(80.0)  # |roll| or |pitch| beyond which a flight counts as lost
BOX = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])  # the ETT box: half-widths of x, y, z (m), vx, vy, vz (m/s)


def held_out_starts(x0: np.ndarray, n: int, seed: int, scale: float = 1.0) -> np.ndarray:
    """``n`` full initial states: ``x0`` with x..vz uniform in ``scale`` times the ETT box."""
    rng = np.random.default_rng(seed)
    X0 = np.tile(x0, (n, 1))
    X0[:, :6] += rng.uniform(-1.0, 1.0, (n, 6)) * BOX * scale
    return X0


def fly(system, x0s: np.ndarray, t_max: float, tol: float = 1e-12, record_dt: float | None = None):
    """Crossing states (n, 16) and times (column 16) at the gate plane; NaN rows for misses
    (heyoka reports terminal event i as outcome -1 - i: -1 the gate, -2, -3 a tumble).

    With ``record_dt``, also the states visited every ``record_dt`` seconds before the crossing
    (a list of (m, 16) arrays, one per flight): where the closed loop actually goes.
    """
    import heyoka as hy

    ix = system.state_names.index("x")
    gx = system.par_values[system.par_names.index("gx")]
    ev = hy.t_event(system.state_vars[ix] - hy.par[system.par_names.index("gx")], direction=hy.event_direction.positive)
    # a tumbling drone is a miss: stop at |roll| or |pitch| = 80 deg (the Euler rates are
    # singular at 90 deg pitch, where the integration would crawl)
    crash = [hy.t_event(system.state_vars[system.state_names.index(a)] ** 2 - TUMBLE**2) for a in ("phi", "theta")]
    ta = hy.taylor_adaptive(system.ode, x0s[0], pars=system.par_values, tol=tol, t_events=[ev, *crash])
    out = np.full((len(x0s), 17), np.nan)
    visited = []
    for i, x0 in enumerate(x0s):
        ta.state[:] = x0
        ta.time = 0.0
        seen = []
        if record_dt is None:
            oc = ta.propagate_until(t_max)[0]
        else:
            while True:
                seen.append(ta.state.copy())
                oc = ta.propagate_until(min(ta.time + record_dt, t_max))[0]
                if int(oc) in (-1, -2, -3) or ta.time >= t_max or not np.all(np.isfinite(ta.state)):
                    break
            visited.append(np.array(seen))
        if int(oc) == -1 and abs(ta.state[ix] - gx) < 1e-9:
            out[i, :16], out[i, 16] = ta.state, ta.time
    return (out, visited) if record_dt is not None else out


def summary(res: np.ndarray) -> dict:
    """Gate statistics of crossing rows from :func:`fly`."""
    hit = np.isfinite(res[:, 0])
    d = np.hypot(res[hit, 1], res[hit, 2])
    s = {"flights": int(len(res)), "missed_plane": int(np.sum(~hit))}
    if hit.any():
        v = np.linalg.norm(res[hit, 3:6] - [2.0, 0.0, 0.0], axis=1)
        s.update(median_distance_m=float(np.median(d)), q90_distance_m=float(np.quantile(d, 0.9)),
                 max_distance_m=float(d.max()), within_10cm=float(np.sum(d < 0.1) / len(res)),
                 inside_gate=float(np.sum((np.abs(res[hit, 1]) < 0.5) & (np.abs(res[hit, 2]) < 0.5)) / len(res)),
                 median_velocity_error=float(np.median(v)))
    return s


def validation_error(case, system, path: Path) -> dict:
    """The network's command error on held-out energy-optimal trajectories (an ``ett generate``
    file from a seed the training never used), evaluated by heyoka's compiled network."""
    import h5py
    import heyoka as hy

    from ettcli.model.networks import network_expression

    with h5py.File(path, "r") as f:
        X, U = f["inputs"][()], f["outputs"][()]
        n_traj = int(f.attrs["solved"])
    spec = case.model.networks["N"]
    xs = hy.make_vars(*[f"s{i}" for i in range(16)])
    cf = hy.cfunc(network_expression(spec, list(xs), 0), list(xs))
    i0 = system.par_names.index("N.0")  # the network's weights in the closed loop's parameters
    pars = system.par_values[i0:i0 + spec.n_parameters]
    pred = cf(np.ascontiguousarray(X.T), pars=np.repeat(pars[:, None], len(X), 1)).T
    mse = float(np.mean((pred - U) ** 2))
    return {"validation_trajectories": n_traj, "validation_pairs": int(len(X)), "validation_mse": mse,
            "validation_rms": float(np.sqrt(mse)), "command_std": float(np.std(U))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(HERE / "gate.yaml"))
    ap.add_argument("--weights", default=None, help="weights file (default: the case's)")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=8, help="held-out starts' seed (not 7: the monitor flights')")
    ap.add_argument("--validation", default=None, help="held-out optimal trajectories (ett generate) to score "
                                                     "the network's commands on")
    ap.add_argument("--json-file", default=None)
    args = ap.parse_args()
    if args.seed == 7:
        ap.error("--seed 7 draws the monitor flights the DAgger and closed-loop trainings select the network "
                 "on: they are not held out; give another seed (make drone uses 8)")

    from ettcli import build_system, load_case
    from ettcli.model.networks import load_weights

    case = load_case(args.case)
    w = None
    if args.weights:
        w = {"N": load_weights(case.model.networks["N"], Path(args.weights), "weights")}
    system = build_system(case, weights=w)
    extra = {}
    if args.validation:
        extra = validation_error(case, system, Path(args.validation))
        print(f"held-out optimal trajectories ({extra['validation_trajectories']}, {extra['validation_pairs']} "
              f"pairs): command rms error {extra['validation_rms']:.4g} (commands' std {extra['command_std']:.4g}), "
              f"mse {extra['validation_mse']:.4g}")
    X0 = held_out_starts(system.x0, args.samples, args.seed)
    res = fly(system, np.vstack([system.x0, X0]), float(case.model.event.t_max))
    nom, res = res[0], res[1:]
    s = summary(res)
    print(f"nominal: crossing at y = {nom[1]:.4f} m, z = {nom[2]:.4f} m, v = ({nom[3]:.3f}, {nom[4]:.3f}, "
          f"{nom[5]:.3f}) m/s, t = {nom[16]:.3f} s")
    print(f"{args.samples} held-out starts (seed {args.seed}): {s['missed_plane']} missed the gate plane")
    if "median_distance_m" in s:
        print(f"distance to the gate centre: median {s['median_distance_m']:.4f} m, 90% {s['q90_distance_m']:.4f} m, "
              f"max {s['max_distance_m']:.4f} m; within 10 cm: {s['within_10cm']:.3f}, inside the 1 m gate: "
              f"{s['inside_gate']:.3f}; crossing velocity error (vs (2, 0, 0) m/s): median "
              f"{s['median_velocity_error']:.4f} m/s")
    if args.json_file:
        s["nominal_crossing"] = nom.tolist()
        s.update(extra, seed=args.seed)
        Path(args.json_file).write_text(json.dumps(s, indent=1))


if __name__ == "__main__":
    main()
