"""Figures of the binary-asteroid case (the paper's Fig. 3 b, c):

* ``landing_points.png``: the landing points of the Monte Carlo on the 180 m event sphere
  about Dimorphos, coloured by their distance from the nominal landing point (metres);
* ``orbits.png``: the nominal descent with the two bodies (the primary's ellipsoid, Dimorphos,
  the event sphere) in the rotating frame, and the learned potential perturbation against
  the truth's along the descent.

Usage: ``python cases/binary_asteroid/figures.py SAMPLES.h5 OUTDIR [--weights W.h5]`` where
SAMPLES.h5 comes from ``ett validate cases/binary_asteroid/land.yaml ETT.h5 --save-samples
SAMPLES.h5``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
KM = 1190.0  # metres per length unit


def _truth():
    spec = importlib.util.spec_from_file_location("ba_truth", HERE / "truth.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ba_truth"] = mod
    spec.loader.exec_module(mod)
    return mod


def _sphere(ax, centre, radius, **kw):
    u, v = np.mgrid[0 : 2 * np.pi : 40j, 0 : np.pi : 20j]
    ax.plot_wireframe(centre[0] + radius[0] * np.cos(u) * np.sin(v), centre[1] + radius[1] * np.sin(u) * np.sin(v),
                      centre[2] + radius[2] * np.cos(v), **kw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("samples", type=Path)
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--weights", help="the network's weights (default: land.yaml's)")
    args = ap.parse_args()

    import h5py
    import heyoka as hy
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ettcli import build_system, load_case

    truth = _truth()
    with h5py.File(args.samples, "r") as f:
        outs = [o.decode() if isinstance(o, bytes) else o for o in f["outputs"][()]]
        mc = f["monte_carlo"][()][f["reached"][()]]
        nominal = f["nominal_outputs"][()]
    ix = [outs.index(c) for c in ("x", "y", "z")]
    pts = mc[:, ix]
    dev = KM * np.linalg.norm(pts - nominal[ix][None, :], axis=1)
    args.outdir.mkdir(parents=True, exist_ok=True)

    # landing points on the sphere, coloured by deviation, in metres about Dimorphos
    centre = truth.SECONDARY
    rel = (pts - centre) * KM
    R = 180.0
    q = np.quantile(dev, [0.1, 0.75, 0.9, 0.999])
    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(121, projection="3d")
    _sphere(ax, np.zeros(3), (R, R, R), color="0.8", lw=0.3)
    ax.scatter(*rel.mean(axis=0), color="r", s=40, label="the landing region")
    ax.set_box_aspect((1, 1, 1))
    ax.legend(fontsize=8)
    ax.set_title("the 180 m event sphere about Dimorphos", fontsize=9)
    ax = fig.add_subplot(122, projection="3d")
    half = 1.2 * np.abs(rel - rel.mean(axis=0)).max()
    mid = rel.mean(axis=0)
    # the piece of the sphere under the landing points
    n = mid / np.linalg.norm(mid)
    lat0, lon0 = np.arcsin(n[2]), np.arctan2(n[1], n[0])
    dang = half / R
    lat, lon = np.meshgrid(np.linspace(lat0 - dang, lat0 + dang, 15), np.linspace(lon0 - dang, lon0 + dang, 15))
    ax.plot_wireframe(R * np.cos(lat) * np.cos(lon), R * np.cos(lat) * np.sin(lon), R * np.sin(lat), color="0.75",
                      lw=0.4)
    order = np.argsort(dev)
    sc = ax.scatter(*rel[order].T, c=dev[order], cmap="jet", s=3)
    for i, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
        setter(mid[i] - half, mid[i] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x - x_D [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    fig.colorbar(sc, ax=ax, shrink=0.7, label="distance from the nominal landing point [m]")
    ax.set_title(f"the landing points ({len(dev)} Monte Carlo samples, +-3.5 m in x0 and y0)\n"
                 f"10% within {q[0]:.2f} m, 75% {q[1]:.2f} m, 90% {q[2]:.2f} m, 99.9% {q[3]:.2f} m", fontsize=9)
    fig.savefig(args.outdir / "landing_points.png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    # the nominal descent with the bodies, and the learned vs true perturbation along it
    from ettcli.io.case import override_weights

    case = load_case(HERE / "land.yaml")
    override_weights(case, [f"N={args.weights}"] if args.weights else None)
    system = build_system(case)
    ta = hy.taylor_adaptive(system.ode, system.x0, compact_mode=True)
    ta.pars[:] = system.par_values[: len(ta.pars)]
    t_end = float(nominal[outs.index("t")])
    grid = np.linspace(0.0, t_end, 400)
    sol = ta.propagate_grid(grid)[-1]
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(121, projection="3d")
    _sphere(ax, truth.PRIMARY * KM, truth.SEMI_AXES * KM, color="0.6", lw=0.3)
    _sphere(ax, truth.SECONDARY * KM, (179 / 2, 169 / 2, 115 / 2), color="0.3", lw=0.3)
    _sphere(ax, truth.SECONDARY * KM, (R, R, R), color="tab:orange", lw=0.2, alpha=0.5)
    ax.plot(*(sol[:, :3] * KM).T, color="tab:blue", lw=2, label="nominal descent (learned model)")
    ax.plot(*(sol[0, :3] * KM), "ko", label="release")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_box_aspect((1, 1, 1))
    lim = 900
    ax.set_xlim(-lim / 2, lim * 1.5)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.legend(fontsize=8)
    ax.set_title("rotating frame: Didymos (ellipsoid), Dimorphos, the 180 m event sphere", fontsize=9)
    ax2 = fig.add_subplot(122)
    net_cf = hy.cfunc([system.resolver.network("N", 0)], vars=system.state_vars[:3])
    learned = system.par_values[system.par_names.index("s")] * net_cf(np.ascontiguousarray(sol[:, :3].T),
                                                                     pars=np.repeat(system.par_values[:, None], len(sol),
                                                                                    axis=1)[: net_cf.nparams])[0]
    true = truth.perturbation_potential(sol[:, :3])
    ax2.plot(grid * 6830 / 60, true - true[0], label="truth (mascons - point mass)")
    ax2.plot(grid * 6830 / 60, learned - learned[0], "--", label="learned s N(q)")
    ax2.set_xlabel("time since release [min]")
    ax2.set_ylabel("perturbation potential, relative to release")
    ax2.legend(fontsize=8)
    ax2.set_title("the irregular field along the descent (a potential is defined up to a constant)", fontsize=9)
    fig.savefig(args.outdir / "orbits.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {args.outdir / 'landing_points.png'} and {args.outdir / 'orbits.png'}")


if __name__ == "__main__":
    main()
