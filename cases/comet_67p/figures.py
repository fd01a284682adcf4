"""The comet case's figure (like the paper's 67P figure): ``python cases/comet_67p/figures.py
SAMPLES.h5 OUT.png``, SAMPLES.h5 from ``ett validate cases/comet_67p/landing.yaml ETT.h5
--save-samples SAMPLES.h5``.

Left: the nominal G&CNET descent over the 67P mesh in the body frame, and the Monte Carlo's
event points on the neural 250 m altitude manifold. Middle and right: those event points seen
along the site's normal (coordinates on the site's tangent plane, metres from the nominal event
point; the manifold patch they cover is within a few metres of flat), coloured by the density
of the points (a Gaussian kernel estimate) and by the relative velocity |v| there (m/s).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
NORMAL = np.array([-0.2791, -0.4385, 0.8543])
TARGET = np.array([-573.194, -1823.624, 1086.907])


def _density(p: np.ndarray) -> np.ndarray:
    """A Gaussian kernel density estimate at the points themselves (Scott's bandwidth per axis;
    numpy only: scipy is not a dependency), in points per square metre."""
    n = len(p)
    h = p.std(axis=0) * n ** (-1.0 / 6.0)
    out = np.empty(n)
    for s in range(0, n, 500):
        z = (p[s:s + 500, None, :] - p[None, :, :]) / h
        out[s:s + 500] = np.exp(-0.5 * np.sum(z * z, axis=2)).sum(axis=1)
    return out / (n * 2 * np.pi * h[0] * h[1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("samples", type=Path)
    ap.add_argument("out", type=Path)
    a = ap.parse_args(argv)

    import h5py
    import heyoka as hy
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ettcli import build_system, load_case
    from ettcli.model.polyhedron import load_mesh

    with h5py.File(a.samples, "r") as f:
        outs = [o.decode() if isinstance(o, bytes) else o for o in f["outputs"][()]]
        mc = f["monte_carlo"][()][f["reached"][()]]
        nominal = f["nominal_outputs"][()]
    ix = [outs.index(c) for c in ("x", "y", "z")]
    iv = [outs.index(c) for c in ("vx", "vy", "vz")]
    e1 = np.cross(NORMAL, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(NORMAL, e1)
    d = mc[:, ix] - nominal[ix]
    p = np.c_[d @ e1, d @ e2]
    speed = np.linalg.norm(mc[:, iv], axis=1)
    dens = _density(p)

    case = load_case(HERE / "landing.yaml")
    system = build_system(case)
    ta = hy.taylor_adaptive(system.ode, system.x0, compact_mode=True)
    ta.pars[:] = system.par_values[: len(ta.pars)]
    sol = ta.propagate_grid(np.linspace(0.0, float(nominal[outs.index("t")]), 300))[-1]
    mesh = load_mesh(HERE / "shape" / "vertices.csv", HERE / "shape" / "triangles.csv")

    fig = plt.figure(figsize=(19, 5.5))
    ax = fig.add_subplot(131, projection="3d")
    ax.plot_trisurf(*mesh.vertices.T, triangles=mesh.triangles, color="0.7", alpha=0.35, lw=0.1, edgecolor="0.5")
    ax.plot(*sol[:, :3].T, color="tab:blue", lw=2, label="nominal G&CNET descent")
    ax.plot(*sol[0, :3], "ko", label="start (BGOE arc 678, held out)")
    ax.plot(*TARGET, "r*", ms=10, label="landing site")
    ax.scatter(*mc[:, ix].T, s=1, color="tab:orange", label="event points (250 m manifold)")
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("67P body frame: the descent to the neural 250 m manifold", fontsize=9)
    fig.subplots_adjust(wspace=0.5)
    for k, (c, lab, cmap) in enumerate([(dens, "density of event points [1/m^2]", "viridis"),
                                        (speed, "relative velocity |v| at 250 m [m/s]", "jet")]):
        ax = fig.add_subplot(132 + k)
        order = np.argsort(c)
        sc = ax.scatter(p[order, 0], p[order, 1], c=c[order], s=3, cmap=cmap)
        ax.set_aspect("equal")
        ax.set_xlabel("along e1 (site's tangent plane) [m]")
        ax.set_ylabel("along e2 [m]")
        fig.colorbar(sc, ax=ax, shrink=0.8, label=lab)
        ax.set_title(f"{len(p)} Monte Carlo event points (+-25 m, +-0.1 kg)", fontsize=9)
    from ettcli.atomic import atomic_path

    a.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(a.out, force=True) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
