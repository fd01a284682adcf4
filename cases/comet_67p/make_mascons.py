"""Write the comet's mascon model: ``python cases/comet_67p/make_mascons.py [--spacing 200]``.

The homogeneous 67P mesh (shape/) with GM = 666.2 m^3/s^2 is filled with mascons by
:func:`ettcli.model.polyhedron.mascon_grid` (a cubic grid of the given spacing, boundary cells
split into 4^3 sub-cells so that their mascon has the inside part's mass and centroid) and
written to ``shape/mascons.csv`` (x_m, y_m, z_m, GM_m3_s2). Deterministic: no random numbers.
Takes about 4 minutes at 200 m on one core.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ettcli.atomic import atomic_path
from ettcli.model.polyhedron import load_mesh, mascon_grid

HERE = Path(__file__).resolve().parent
GM = 666.2  # m^3/s^2


def main(argv=None) -> None:
    """Build the mascons and write them atomically."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacing", type=float, default=200.0, help="grid spacing in metres (default 200)")
    ap.add_argument("--out", type=Path, default=HERE / "shape" / "mascons.csv")
    a = ap.parse_args(argv)
    mesh = load_mesh(HERE / "shape" / "vertices.csv", HERE / "shape" / "triangles.csv")
    pos, gm = mascon_grid(mesh, a.spacing, GM)
    with atomic_path(a.out, force=True) as tmp:
        np.savetxt(tmp, np.c_[pos, gm], delimiter=",", fmt="%.17g", header="x_m,y_m,z_m,GM_m3_s2", comments="")
    print(f"wrote {a.out}: {len(gm)} mascons")


if __name__ == "__main__":
    main()
