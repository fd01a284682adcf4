"""BGOE speed on the comet case: (state -> optimal control) pairs per second.

    python bench/bgoe.py [--arcs 256] [--points 200]

Builds the Pontryagin system of cases/comet_67p/descent.yaml (2,973 mascons; the costate
equations hold their Hessian) once, then times ettcli.generators.bgoe.generate writing arcs x points
pairs (building and compiling are reported apart, not counted in the rate). Goal (issue 13):
>= 1e5 pairs/s on 2 cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ettcli.generators import bgoe as _bgoe
from ettcli.io.case import load_case

ROOT = Path(__file__).resolve().parents[1]
SITE = {"x": -573.194, "y": -1823.62366667, "z": 1086.90733333, "vx": 0.0, "vy": 0.0, "vz": 0.0}


def comet_spec(arcs: int, points: int) -> _bgoe.BgoeSpec:
    """The comet's BGOE problem: land at rest on the head-lobe site; 20-minute arcs, stopped
    (backwards) where the mascon potential exceeds 1.02 x its value at the site: a crude
    stand-in for "inside the body" (an arc diving through the comet meets the mascons' 1/r
    singularities and crawls) until the neural altitude surface of item 5 exists."""
    import numpy as np

    from ettcli.model.polyhedron import mascon_field

    m = np.loadtxt(ROOT / "cases" / "comet_67p" / "shape" / "mascons.csv", delimiter=",", skiprows=1)
    u_site = float(mascon_field(m[:, :3], m[:, 3], [[SITE["x"], SITE["y"], SITE["z"]]])[0][0])
    return _bgoe.BgoeSpec(throttle="u", direction=["ix", "iy", "iz"], mass="m", mass_flow="Tmax/(Isp*g0)",
                          target=SITE, final_mass=(90.0, 100.0), duration=1200.0, epsilon=0.1,
                          points_per_arc=points, costate_std=3e-5, scale_max=10.0,
                          region=f"{1.02 * u_site!r} - U", arcs=arcs, seed=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arcs", type=int, default=256)
    ap.add_argument("--points", type=int, default=200)
    a = ap.parse_args()
    case = load_case(ROOT / "cases" / "comet_67p" / "descent.yaml")
    spec = comet_spec(a.arcs, a.points)
    t = time.perf_counter()
    prob = _bgoe.build_problem(case, spec)
    ta = _bgoe.batch_integrator(prob)
    build = time.perf_counter() - t
    orig_build, orig_int = _bgoe.build_problem, _bgoe.batch_integrator
    _bgoe.build_problem = lambda *args, **kw: prob  # reuse the compiled system inside generate
    _bgoe.batch_integrator = lambda *args, **kw: ta
    try:
        with tempfile.TemporaryDirectory() as d:
            r = _bgoe.generate(case, spec, Path(d) / "bgoe.h5")
    finally:
        _bgoe.build_problem, _bgoe.batch_integrator = orig_build, orig_int
    print(f"bgoe comet_67p: build+compile {build:.1f} s; {r['pairs']} pairs from {r['arcs']} arcs "
          f"({r['rejected']} final conditions redrawn) in {r['seconds']:.2f} s: {r['pairs_per_second']:.3g} pairs/s "
          f"(goal 1e5)")


if __name__ == "__main__":
    main()
