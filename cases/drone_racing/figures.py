"""Figures of the drone-racing case (like the paper's drone figure):

* ``gate_crossings.png``: the Monte Carlo crossing points on the gate plane (y, z), coloured
  by their density (a 2D histogram's count at each point), with the 10 cm circle and the 1 m
  gate frame;
* ``trajectories.png``: closed-loop flights of the G&CNET from starts in the ETT box, in 3D
  with the gate (NED: z down, drawn up as -z).

Usage: ``python cases/drone_racing/figures.py SAMPLES.h5 OUTDIR [--weights W.h5] [--flights 40]``
where SAMPLES.h5 comes from ``ett validate cases/drone_racing/gate.yaml ETT.h5 --save-samples
SAMPLES.h5``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from closed_loop import BOX, held_out_starts  # noqa: E402

GATE_HALF = 0.5  # m: the 1 m square gate frame


def density(y: np.ndarray, z: np.ndarray, bins: int = 60) -> np.ndarray:
    """Each point's 2D-histogram count (a density estimate without scipy)."""
    H, ye, ze = np.histogram2d(y, z, bins=bins)
    iy = np.clip(np.searchsorted(ye, y, side="right") - 1, 0, bins - 1)
    iz = np.clip(np.searchsorted(ze, z, side="right") - 1, 0, bins - 1)
    return H[iy, iz]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("samples", type=Path)
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--weights", help="the network's weights (default: gate.yaml's)")
    ap.add_argument("--flights", type=int, default=40)
    args = ap.parse_args()

    import h5py
    import heyoka as hy
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ettcli import build_system, load_case
    from ettcli.io.case import override_weights

    with h5py.File(args.samples, "r") as f:
        outs = [o.decode() if isinstance(o, bytes) else o for o in f["outputs"][()]]
        mc = f["monte_carlo"][()][f["reached"][()]]
    y, z = mc[:, outs.index("y")], mc[:, outs.index("z")]
    d = np.hypot(y, z)
    args.outdir.mkdir(parents=True, exist_ok=True)

    # left: the gate and its surroundings; right: a zoom on the crossings (the 99.9% quantile of
    # the distance, x1.5), both coloured by the density of the crossing points
    fig, (ax, axz) = plt.subplots(1, 2, figsize=(13, 5.5), layout="constrained")
    lim = 0.75  # m; the few points beyond are counted in the title
    zoom = max(1.5 * float(np.quantile(d, 0.999)), 1e-3)
    th = np.linspace(0, 2 * np.pi, 200)
    g = GATE_HALF
    for a, L in ((ax, lim), (axz, zoom)):
        near = (np.abs(y) < L) & (np.abs(z) < L)
        rho = density(y[near], z[near])
        order = np.argsort(rho)
        sc = a.scatter(y[near][order], -z[near][order], c=rho[order], cmap="jet", s=2)
        a.set_xlim(-L, L)
        a.set_ylim(-L, L)
        a.plot(0.1 * np.cos(th), 0.1 * np.sin(th), "k-", lw=1, label="10 cm from the centre")
        a.plot([-g, g, g, -g, -g], [-g, -g, g, g, -g], color="0.3", lw=2, label="gate frame (1 m)")
        a.set_aspect("equal")
        a.set_xlabel("y [m]")
        a.set_ylabel("-z (up) [m]")
        fig.colorbar(sc, ax=a, label="points per histogram cell")
    ax.legend(fontsize=8, loc="upper right")
    near = (np.abs(y) < lim) & (np.abs(z) < lim)
    ax.set_title(f"gate crossings of {len(d)} Monte Carlo flights (+-0.5 m, +-1 m/s)\n"
                 f"P(within 10 cm) = {np.mean(d < 0.1):.4f}, median distance {np.median(d) * 1000:.1f} mm\n"
                 f"{np.sum(~near)} beyond the {lim} m frame of this plot",
                 fontsize=9)
    axz.set_title(f"zoom: +-{zoom * 1000:.0f} mm ({np.sum((np.abs(y) >= zoom) | (np.abs(z) >= zoom))} "
                  "points beyond it)", fontsize=9)
    fig.savefig(args.outdir / "gate_crossings.png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    case = load_case(HERE / "gate.yaml")
    override_weights(case, [f"N={args.weights}"] if args.weights else None)
    system = build_system(case)
    ix = system.state_names.index("x")
    ev = hy.t_event(system.state_vars[ix], direction=hy.event_direction.positive)
    ta = hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values, tol=1e-10, t_events=[ev],
                            compact_mode=True)
    X0 = np.vstack([system.x0, held_out_starts(system.x0, args.flights, 11)])
    fig = plt.figure(figsize=(9, 6))
    ax = fig.add_subplot(111, projection="3d")
    for i, x0 in enumerate(X0):
        ta.state[:] = x0
        ta.time = 0.0
        pts = [x0[:3].copy()]
        while ta.time < float(case.model.event.t_max):
            oc = ta.propagate_until(ta.time + 0.02)[0]
            pts.append(ta.state[:3].copy())
            if int(oc) == -1:
                break
        p = np.array(pts)
        ax.plot(p[:, 0], p[:, 1], -p[:, 2], color="tab:red" if i == 0 else "tab:blue", lw=2 if i == 0 else 0.6,
                alpha=1 if i == 0 else 0.6, label="nominal" if i == 0 else None)
    gy = np.array([-g, g, g, -g, -g])
    gz = np.array([-g, -g, g, g, -g])
    ax.plot(np.zeros(5), gy, gz, color="k", lw=3, label="gate")
    b = BOX
    x0 = system.x0
    for sy in (-1, 1):  # the start box (positions)
        for sz in (-1, 1):
            ax.plot([x0[0] - b[0], x0[0] + b[0]], [sy * b[1]] * 2, [sz * b[2]] * 2, color="0.6", lw=0.5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("-z (up) [m]")
    ax.legend(fontsize=8)
    ax.set_title(f"G&CNET closed loop: {args.flights} flights from the ETT box to the gate", fontsize=9)
    fig.savefig(args.outdir / "trajectories.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    print(f"figures in {args.outdir}: gate_crossings.png, trajectories.png")


if __name__ == "__main__":
    main()
