"""The altitude network of manifold.yaml against the mesh's true signed distance.

    python cases/comet_67p/manifold_fit.py [POINTS] [SEED]

prints the error of the fitted altitude (1 km * h + 250 m) against the exact signed
distance to the 1,828-triangle mesh (ettcli.model.polyhedron: point-to-triangle distances, sign
by winding number):

* over the region of interest: POINTS (default 4000) points drawn uniformly in the network's
  input_bounds with a seed other than the training data's (1), kept where the true altitude
  is 0 - 5 km (as the training data were);
* on the 250 m level set: the centroid of every face inside the box's footprint, moved 250 m
  along the face's outward normal (its true altitude is then computed, not assumed: 250 m
  where the surface is flat on that scale), with the height error of the fitted 250 m surface
  there, |h| / |grad h| (the distance from the point to the network's zero, to first order).

tests/test_neural_event.py::test_comet_altitude_network_against_the_mesh runs fit_errors and
checks the README's numbers.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def fit_errors(points: int = 4000, seed: int = 7) -> dict:
    from ettcli import load_case
    from ettcli.model.networks import load_weights, numpy_forward
    from ettcli.model.polyhedron import load_mesh
    from ettcli.generators.sampled import signed_distance

    case = load_case(HERE / "manifold.yaml")
    spec = case.model.networks["h"]
    layers = load_weights(spec, case.resolve(spec.weights), "h")
    mesh = load_mesh(HERE / "shape" / "vertices.csv", HERE / "shape" / "triangles.csv")
    lo, hi = np.array(spec.input_bounds).T

    def altitude(p):  # the network's altitude, m
        return 1000.0 * numpy_forward(spec, layers, p)[:, 0] + 250.0

    rng = np.random.default_rng(seed)
    P = rng.uniform(lo, hi, size=(int(points * 1.4), 3))
    d = signed_distance(mesh, P)
    keep = (d >= 0) & (d <= 5000)
    P, d = P[keep][:points], d[keep][:points]
    e = altitude(P) - d
    # the 250 m level set: face centroids in the footprint, 250 m out along their normals
    c = mesh.corners.mean(axis=1) + 250.0 * mesh.normals
    c = c[np.all((c >= lo) & (c <= hi), axis=1)]
    dc = signed_distance(mesh, c)
    hc = altitude(c)
    step = 1.0  # m: central differences of the network (its scale of variation is ~100 m)
    grad = np.stack([(altitude(c + step * u) - altitude(c - step * u)) / (2 * step) for u in np.eye(3)], axis=1)
    height = (hc - 250.0) / np.linalg.norm(grad, axis=1) - (dc - 250.0)  # fitted zero vs the true 250 m surface
    return {"points": len(P), "max": float(np.abs(e).max()), "rms": float(np.sqrt(np.mean(e**2))),
            "altitude_range": (float(d.min()), float(d.max())),
            "level_points": len(c), "level_max": float(np.abs(hc - dc).max()),
            "level_rms": float(np.sqrt(np.mean((hc - dc) ** 2))), "level_height_max": float(np.abs(height).max()),
            "level_true_altitude": (float(dc.min()), float(dc.max()))}


if __name__ == "__main__":
    r = fit_errors(*(int(a) for a in sys.argv[1:3]))
    print(f"region 0-5 km ({r['points']} points, true altitudes {r['altitude_range'][0]:.0f} - "
          f"{r['altitude_range'][1]:.0f} m): max |error| {r['max']:.1f} m, rms {r['rms']:.2f} m")
    print(f"250 m level set ({r['level_points']} points, true altitudes {r['level_true_altitude'][0]:.0f} - "
          f"{r['level_true_altitude'][1]:.0f} m): max |error| {r['level_max']:.1f} m, rms {r['level_rms']:.2f} m; "
          f"fitted 250 m surface off the true one by at most {r['level_height_max']:.1f} m")
