"""Closed-loop gate accuracy of the cloned G&CNET (gate.yaml), from held-out initial states.

Initial positions and velocities uniform in the ETT box (+-0.5 m, +-1 m/s about gate.yaml's
nominal start), drawn with a seed other than the training data's; each flight integrated by
heyoka (tolerance 1e-12) to the gate plane (x = gx crossed increasing) or to event.t_max.
Printed: misses, the distance to the gate centre at the crossing (median, 90%, max), the
fraction within 10 cm and inside the 1 m square gate, and the nominal flight's crossing.

Usage: ``python cases/drone_racing/closed_loop.py [--samples 200] [--seed 7]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def fly(system, x0s: np.ndarray, t_max: float, tol: float = 1e-12) -> np.ndarray:
    """Crossing states (n, 16) and times at the gate plane; NaN rows for misses."""
    import heyoka as hy

    ix = system.state_names.index("x")
    gx = system.par_values[system.par_names.index("gx")]
    ev = hy.t_event(system.state_vars[ix] - hy.par[system.par_names.index("gx")], direction=hy.event_direction.positive)
    ta = hy.taylor_adaptive(system.ode, x0s[0], pars=system.par_values, tol=tol, t_events=[ev])
    out = np.full((len(x0s), 17), np.nan)
    for i, x0 in enumerate(x0s):
        ta.state[:] = x0
        ta.time = 0.0
        oc = ta.propagate_until(t_max)[0]
        if int(oc) == -1 and abs(ta.state[ix] - gx) < 1e-9:
            out[i, :16], out[i, 16] = ta.state, ta.time
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(HERE / "gate.yaml"))
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()

    from ettcli import build_system, load_case

    case = load_case(args.case)
    system = build_system(case)
    rng = np.random.default_rng(args.seed)
    x0 = system.x0
    X0 = np.tile(x0, (args.samples, 1))
    X0[:, 0:3] += rng.uniform(-0.5, 0.5, (args.samples, 3))
    X0[:, 3:6] += rng.uniform(-1.0, 1.0, (args.samples, 3))
    res = fly(system, np.vstack([x0, X0]), float(case.model.event.t_max))
    nom, res = res[0], res[1:]
    hit = np.isfinite(res[:, 0])
    d = np.hypot(res[hit, 1], res[hit, 2])
    print(f"nominal: crossing at y = {nom[1]:.4f} m, z = {nom[2]:.4f} m, v = ({nom[3]:.3f}, {nom[4]:.3f}, "
          f"{nom[5]:.3f}) m/s, t = {nom[16]:.3f} s")
    print(f"{args.samples} held-out starts (seed {args.seed}): {np.sum(~hit)} missed the gate plane")
    if hit.any():
        print(f"distance to the gate centre: median {np.median(d):.4f} m, 90% {np.quantile(d, 0.9):.4f} m, "
              f"max {d.max():.4f} m; within 10 cm: {np.mean(d < 0.1):.3f}, within 0.5 m (inside the 1 m gate): "
              f"{np.mean((np.abs(res[hit, 1]) < 0.5) & (np.abs(res[hit, 2]) < 0.5)):.3f}")
        v = res[hit, 3:6] - [2.0, 0.0, 0.0]
        print(f"crossing velocity error (vs (2, 0, 0) m/s): median {np.median(np.linalg.norm(v, axis=1)):.4f} m/s")


if __name__ == "__main__":
    main()
