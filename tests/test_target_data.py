"""The sampled-target data generators (ettcli.generators.sampled): `kind: function` and
`kind: surface_distance`, each against an independent closed form, and their bad inputs."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml

from cli_harness import assert_bad_input, run
from ettcli import load_case
from ettcli.generators.sampled import FunctionSpec, SurfaceDistanceSpec, generate, signed_distance

#: a cube [-H, H]^3 as 12 outward triangles (counter-clockwise seen from outside)
H = 0.7
CUBE_V = np.array([[x, y, z] for x in (-H, H) for y in (-H, H) for z in (-H, H)])
CUBE_T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def cube_sdf(p):
    """The closed form of a box's signed distance: |max(q, 0)| + min(max_i q_i, 0), q = |p| - H."""
    q = np.abs(p) - H
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _case(tmp_path, generator, net=None, **extra):
    """A point falling onto z = 0 whose network h (inputs x, y, z) is cloned from ``generator``."""
    (tmp_path / "v.csv").write_text("x,y,z\n" + "\n".join(",".join(repr(float(c)) for c in v) for v in CUBE_V) + "\n")
    (tmp_path / "t.csv").write_text("i,j,k\n" + "\n".join(",".join(str(c) for c in t) for t in CUBE_T) + "\n")
    c = {"name": "drop", "state": ["x", "y", "z", "vz"], "parameters": {"R": 1.2},
         "networks": {"h": {"inputs": ["x", "y", "z"], "hidden": [8], "outputs": 1, "activation": "tanh",
                            "input_bounds": [[-2, 2], [-2, 2], [-2, 2]], "weights": "h.h5", **(net or {})}},
         "dynamics": {"x": "0", "y": "0", "z": "vz", "vz": "-1"},
         "initial_state": {"x": 0.1, "y": 0.2, "z": 1.5, "vz": 0.0},
         "event": {"expression": "h[0]", "direction": "decreasing", "t_max": 5.0},
         "expansion": {"variables": ["z"], "order": 2},
         "training": {"mode": "cloning", "data": {"file": "pairs.h5", "generator": generator}, "epochs": 2,
                      "batch_size": 64}, **extra}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(c, sort_keys=False))
    return p


CUBE_GEN = {"kind": "surface_distance", "vertices": "v.csv", "triangles": "t.csv", "offset": 0.25, "scale": 2.0,
            "points": 3000, "seed": 4}
BALL_GEN = {"kind": "function", "expression": "sqrt(x**2 + y**2 + z**2) - R", "points": 2500,
            "keep": [-0.5, 0.8], "seed": 2, "chunk": 1000}


def test_signed_distance_of_a_cube_equals_its_closed_form():
    """Inside, outside, near faces, edges and corners: the mesh's signed distance (exact
    point-to-triangle distance, sign by winding number) equals the box's closed form to
    rounding (1e-15 relative to the distances of order 1)."""
    from ettcli.model.polyhedron import Mesh

    rng = np.random.default_rng(0)
    p = np.r_[rng.uniform(-2, 2, (2000, 3)), rng.uniform(-H, H, (200, 3)) * 0.999,
              [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [H + 0.1, 0.0, 0.0], [0.0, H + 0.3, H + 0.4]]]
    d = signed_distance(Mesh(CUBE_V.astype(float), CUBE_T), p)
    np.testing.assert_allclose(d, cube_sdf(p), rtol=0, atol=1e-14)
    assert (d < 0).sum() > 200  # the inside points do have a negative distance


def test_surface_distance_generator_writes_offset_and_scaled_distances(tmp_path):
    """The file holds (point, (sdf - offset) / scale) with points uniform in the network's
    input_bounds, seeded: the same spec gives the same bytes of data, another seed other data."""
    case = load_case(_case(tmp_path, CUBE_GEN))
    spec = SurfaceDistanceSpec(**CUBE_GEN)
    s = generate(case, spec, tmp_path / "a.h5")
    assert s["pairs"] == 3000
    with h5py.File(tmp_path / "a.h5") as f:
        X, Y = f["inputs"][()], f["outputs"][()]
        assert f.attrs["generator"] == "surface_distance" and f.attrs["case_sha256"] == case.sha256
        assert "vertices_sha256" in json.loads(f.attrs["spec"])
    assert X.shape == (3000, 3) and Y.shape == (3000, 1)
    assert X.min() >= -2 and X.max() <= 2
    np.testing.assert_allclose(Y[:, 0], (cube_sdf(X) - 0.25) / 2.0, rtol=0, atol=1e-14)
    generate(case, spec, tmp_path / "b.h5")
    generate(case, SurfaceDistanceSpec(**{**CUBE_GEN, "seed": 5}), tmp_path / "c.h5")
    with h5py.File(tmp_path / "b.h5") as f, h5py.File(tmp_path / "c.h5") as g:
        assert np.array_equal(f["inputs"][()], X) and not np.array_equal(g["inputs"][()], X)


def test_function_generator_keeps_the_band_and_evaluates_the_expression(tmp_path):
    """`kind: function`: the expression of the network's inputs and the case's parameters at
    their nominal values (R = 1.2), only where it lies in `keep`; chunking only changes how the
    draws are evaluated, not which points are kept first."""
    case = load_case(_case(tmp_path, BALL_GEN))
    generate(case, FunctionSpec(**BALL_GEN), tmp_path / "a.h5")
    with h5py.File(tmp_path / "a.h5") as f:
        X, Y = f["inputs"][()], f["outputs"][()][:, 0]
    np.testing.assert_allclose(Y, np.linalg.norm(X, axis=1) - 1.2, rtol=0, atol=1e-15)
    assert len(Y) == 2500 and Y.min() >= -0.5 and Y.max() <= 0.8
    assert Y.min() < -0.49 and Y.max() > 0.79  # the band is filled


def test_ett_train_samples_the_target_then_clones_and_reuses_the_file(tmp_path):
    """`ett train` writes the pairs first, trains on them, reuses them with the same spec and
    refuses a file made by another spec."""
    p = _case(tmp_path, BALL_GEN)
    r = run("train", p, "-q")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "h.h5").exists()
    with h5py.File(tmp_path / "pairs.h5") as f:
        assert f.attrs["generator"] == "function" and f["inputs"].shape == (2500, 3)
    mtime = (tmp_path / "pairs.h5").stat().st_mtime_ns
    r = run("train", p, "-q", "--force")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "pairs.h5").stat().st_mtime_ns == mtime
    p = _case(tmp_path, {**BALL_GEN, "seed": 3})
    assert_bad_input(["train", p, "--force"], 2, ["training.data.file", "not generated by this generator spec"])
    # the same spec on another version of the case: the target's R, or the network's box (the
    # sampled inputs), changed - the pairs are stale
    p = _case(tmp_path, BALL_GEN, parameters={"R": 1.5})
    assert_bad_input(["train", p, "--force"], 2, ["training.data.file", "stale"])
    p = _case(tmp_path, BALL_GEN, net={"input_bounds": [[-5, 5], [-5, 5], [-5, 5]]})
    assert_bad_input(["train", p, "--force"], 2, ["training.data.file", "stale"])
    assert (tmp_path / "pairs.h5").stat().st_mtime_ns == mtime


@pytest.mark.parametrize("gen,net,words", [
    ({"kind": "surfac_distance"}, None, ["training.data.generator.kind", "'surfac_distance'", "surface_distance"]),
    ({**BALL_GEN, "point": 3}, None, ["training.data.generator", "point"]),
    ({**BALL_GEN, "expression": "sqrt(x**2 + q**2)"}, None, ["training.data.generator.expression", "q"]),
    ({**BALL_GEN, "keep": [0.5, 0.1]}, None, ["training.data.generator.keep", "low < high"]),
    ({**BALL_GEN, "keep": [50.0, 60.0]}, None, ["training.data.generator.keep", "widen"]),
    ({**BALL_GEN, "box": [[-1, 1], [-1, 1]]}, None, ["training.data.generator.box", "3 inputs"]),
    ({**BALL_GEN, "box": [[-1, 1], [1, -1], [0, 1]]}, None, ["training.data.generator.box[1]", "min < max"]),
    (BALL_GEN, {"input_bounds": None}, ["training.data.generator.box", "missing"]),
    (BALL_GEN, {"outputs": 2}, ["training.data.generator.network", "2 outputs"]),
    (BALL_GEN, {"inputs": ["x", "y", "2*z"]}, ["training.data.generator.expression", "'2*z'", "not a name"]),
    ({**CUBE_GEN, "vertices": "nope.csv"}, None, ["training.data.generator.vertices", "nope.csv", "not found"]),
    (CUBE_GEN, {"inputs": ["x", "y"], "input_bounds": [[-2, 2], [-2, 2]]},
     ["training.data.generator.kind", "3 inputs"]),
])
def test_bad_generator_specs_are_one_line_errors(tmp_path, gen, net, words):
    """Every bad spec is exit 2 with one line naming the YAML path, and leaves no pairs file."""
    p = _case(tmp_path, gen, net)
    assert_bad_input(["train", p], 2, words, outputs=[tmp_path / "pairs.h5", tmp_path / "h.h5"])


def test_ett_generate_samples_a_target_with_its_overrides(tmp_path):
    """`ett generate` runs a sampled-target generator too: -n overrides the points, --seed the
    seed, and the file's values are the target's closed form at its inputs."""
    p = _case(tmp_path, BALL_GEN)
    r = run("generate", p, "-o", tmp_path / "g.h5", "-n", 700, "--seed", 9, "-q")
    assert r.exit_code == 0, r.output
    assert "700 points of the target" in r.stdout
    with h5py.File(tmp_path / "g.h5") as f:
        X, Y = f["inputs"][()], f["outputs"][()][:, 0]
        assert json.loads(f.attrs["spec"])["seed"] == 9 and f.attrs["generator"] == "function"
    assert len(Y) == 700
    np.testing.assert_allclose(Y, np.linalg.norm(X, axis=1) - 1.2, rtol=0, atol=1e-15)
    # a sampled target runs in this process: an executor option is refused, not ignored
    for flags in (["--workers", "2"], ["--threads", "2"]):
        r = run("generate", p, "-o", tmp_path / "w.h5", "-n", 10, "-q", *flags)
        assert r.exit_code == 2 and flags[0] in r.output and "only kind collocation and bgoe" in r.output, r.output
        assert not (tmp_path / "w.h5").exists()


def test_a_target_not_finite_in_the_box_is_one_line_without_numpys_warning(tmp_path):
    """log(x) over a box with x <= 0: the one-line error, and no RuntimeWarning line from numpy
    before it (the case's file and line leaked onto stderr)."""
    import subprocess
    import sys

    p = _case(tmp_path, {**BALL_GEN, "expression": "log(x)"})
    # a process of its own: in-process, pytest would catch the warning before stderr
    r = subprocess.run([sys.executable, "-m", "ettcli", "generate", str(p), "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and "not finite" in r.stderr and "RuntimeWarning" not in r.stderr, r.stderr
    assert len([l for l in r.stderr.splitlines() if l.strip()]) == 1, r.stderr
