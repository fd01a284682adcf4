"""Cloning pairs sampled from a known target function: a surface's signed distance, or an expression.

A network that *represents* a known function (the paper's neural event manifold: the altitude
over an irregular body minus 250 m, whose zero is the event) is fitted in ``ett train``'s
cloning mode, on (inputs -> target) pairs that this module writes when the case's
``training.data.generator`` is one of

* ``{kind: surface_distance, vertices: V.csv, triangles: T.csv, offset: 250, ...}``: the
  **signed distance** to a closed triangle mesh (:mod:`ettcli.model.polyhedron`: the exact
  point-to-triangle distance, minimised over the faces; negative inside, by the winding
  number), minus ``offset``; the network's three inputs are the point's coordinates in the
  mesh's frame and units;
* ``{kind: function, expression: sqrt(x**2 + y**2) - R, ...}``: any case expression of the
  network's inputs (which must then be plain state or parameter names) and the case's
  parameters (at their nominal values), evaluated in numpy.

Either target is divided by ``scale`` (default 1): the zero set, which is all an event sees,
does not change, and a target of order one suits the mean-squared-error training better than
one in metres. Points are drawn uniformly in ``box`` (default: the network's
``input_bounds``), from their own seeded generator per chunk, and kept where the target lies
in ``keep`` (rejection sampling, e.g. a shell of altitudes). The file has ``inputs`` (N,
n_in), ``outputs`` (N, 1) and its provenance (spec, seed, case, the mesh files' SHA-256) as
attributes; an existing file made by another spec (or another mesh) is refused, as for BGOE.

:mod:`ettcli.generators.dispatch` dispatches ``training.data.generator`` by its ``kind`` (``bgoe``
and ``collocation`` are the optimal-control generators).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import Field

from ..atomic import atomic_path
from ..errors import InputError
from ..io.config import MAX_SEED, Expr, Strict, validate_model
from ..model.expressions import parse

__all__ = ["SurfaceDistanceSpec", "FunctionSpec", "sampled_spec", "spec_stamp", "generate", "signed_distance",
           "target"]


class _Sampled(Strict):
    """What both sampled targets share."""

    network: Optional[str] = None  # whose inputs are sampled (default: training.network)
    points: int = Field(20000, ge=1)  # pairs written
    box: Optional[list[tuple[float, float]]] = None  # [min, max] per network input (default: input_bounds)
    keep: Optional[tuple[float, float]] = None  # keep points whose (scaled) target lies in [lo, hi]
    scale: float = Field(1.0, gt=0)  # the target is divided by it
    seed: int = Field(1, ge=0, le=MAX_SEED)
    chunk: int = Field(4096, ge=1)  # points drawn (and evaluated) per round


class SurfaceDistanceSpec(_Sampled):
    """``kind: surface_distance``: (signed distance to a closed mesh - offset) / scale."""

    kind: Literal["surface_distance"]
    vertices: str  # CSV, a header row, then x, y, z per vertex (relative to the case file)
    triangles: str  # CSV, a header row, then zero-based i, j, k per face, outward
    offset: float = 0.0


class FunctionSpec(_Sampled):
    """``kind: function``: an expression of the network's inputs and the case's parameters."""

    kind: Literal["function"]
    expression: Expr


def sampled_spec(block: dict, where: str):
    """The validated spec of a ``surface_distance`` or ``function`` generator block."""
    model = SurfaceDistanceSpec if block.get("kind") == "surface_distance" else FunctionSpec
    return validate_model(model, block, where)


def spec_stamp(case, spec, where: str) -> str:
    """The spec as canonical JSON, with the mesh files' SHA-256 (what a reused file must match)."""
    d = spec.model_dump(mode="json")
    if isinstance(spec, SurfaceDistanceSpec):
        from ..model.networks import file_sha256

        for key in ("vertices", "triangles"):
            p = case.resolve(getattr(spec, key))
            if not p.is_file():
                raise InputError(f"{where}.{key}", f"{str(p)!r} not found (relative paths are relative to the case "
                                                   "file)")
            d[f"{key}_sha256"] = file_sha256(p)
    return json.dumps(d, sort_keys=True)


def signed_distance(mesh, points) -> np.ndarray:
    """Signed distance from each point (N, 3) to the closed ``mesh``: > 0 outside, < 0 inside."""
    from ..model.polyhedron import inside, surface_distance

    d = surface_distance(mesh, points)
    return np.where(inside(mesh, points), -d, d)


def _network_spec(case, spec, network: str | None, where: str):
    c = case.model
    name = spec.network or network
    if name is None:
        if len(c.networks) != 1:
            raise InputError(f"{where}.network", f"missing: name the network whose inputs are sampled "
                                                 f"({', '.join(c.networks) or 'the case has none'})")
        name = next(iter(c.networks))
    if name not in c.networks:
        raise InputError(f"{where}.network", f"{name!r} is not a network; networks are {', '.join(c.networks)}")
    return name, c.networks[name]


def target(case, spec, net, where: str):
    """``f(X) -> (N,)``: the scaled target at points ``X`` (N, n_in) of the network's inputs."""
    if isinstance(spec, SurfaceDistanceSpec):
        from ..model.polyhedron import load_mesh

        if len(net.inputs) != 3:
            raise InputError(f"{where}.kind", f"surface_distance needs a network of 3 inputs (a point in the mesh's "
                                              f"frame), this one has {len(net.inputs)}")
        try:
            mesh = load_mesh(case.resolve(spec.vertices), case.resolve(spec.triangles))
        except (OSError, ValueError) as exc:
            raise InputError(f"{where}.vertices", f"the mesh could not be read ({' '.join(str(exc).split())[:200]}); "
                                                  "give CSV files with a header row: x, y, z and i, j, k") from None
        if mesh.triangles.min() < 0 or mesh.triangles.max() >= len(mesh.vertices):
            raise InputError(f"{where}.triangles", f"vertex indices span [{mesh.triangles.min()}, "
                                                   f"{mesh.triangles.max()}] for {len(mesh.vertices)} vertices; "
                                                   "indices are zero-based")
        return lambda X: (signed_distance(mesh, X) - spec.offset) / spec.scale
    expr = parse(spec.expression, f"{where}.expression")
    names = list(net.inputs)
    params = {k: float(v) for k, v in case.model.parameters.items()}
    for i, n in enumerate(names):
        if not n.isidentifier():
            raise InputError(f"{where}.expression", f"the network's input {i} is {n!r}, not a name; a function "
                                                    "target is an expression of plain input names")
    known = sorted(set(names) | set(params) | {"pi"})

    def f(X):
        cols = {n: X[:, i] for i, n in enumerate(names)}

        def resolve(name):
            if name in cols:
                return cols[name]
            if name in params:
                return params[name]
            raise KeyError(name)

        resolve.known = known
        with np.errstate(all="ignore"):  # a non-finite target is refused by the caller, with its count
            out = expr.evaluate(resolve, None, backend="numpy")
        return np.broadcast_to(np.asarray(out, dtype=np.float64), (len(X),)) / spec.scale

    return f


def generate(case, spec, out: Path, *, network: str | None = None, where: str = "training.data.generator",
             progress=None, force: bool = False) -> dict:
    """Sample ``spec.points`` pairs of the target and write them to ``out``; a summary dict."""
    import h5py

    from ..progress import bar

    name, net = _network_spec(case, spec, network, where)
    if net.outputs != 1:
        raise InputError(f"{where}.network", f"network {name!r} has {net.outputs} outputs; a sampled target "
                                             "fits a network of 1 output")
    box = spec.box if spec.box is not None else net.input_bounds
    if box is None:
        raise InputError(f"{where}.box", f"missing: give one [min, max] per input of network {name!r} (or set its "
                                         "input_bounds)")
    if len(box) != len(net.inputs):
        raise InputError(f"{where}.box", f"has {len(box)} pairs for the {len(net.inputs)} inputs of network "
                                         f"{name!r}; give one [min, max] per input")
    for i, (lo, hi) in enumerate(box):
        if not hi > lo:
            raise InputError(f"{where}.box[{i}]", f"[{lo}, {hi}] needs min < max")
        if not np.isfinite(float(hi) - float(lo)):
            raise InputError(f"{where}.box[{i}]", f"[{lo}, {hi}]: its width is not a finite number; give a box "
                                                  "the points can be drawn from uniformly")
    if spec.keep is not None and not spec.keep[1] > spec.keep[0]:
        raise InputError(f"{where}.keep", f"[{spec.keep[0]}, {spec.keep[1]}] needs low < high")
    lo, hi = np.array(box, dtype=np.float64).T
    f = target(case, spec, net, where)
    stamp = spec_stamp(case, spec, where)
    X = np.empty((spec.points, len(lo)))
    Y = np.empty(spec.points)
    n, drawn, rounds, t0 = 0, 0, 0, time.perf_counter()
    with bar(progress, "sampling the target", spec.points) as advance:
        while n < spec.points:
            # round k draws from its own generator (seed, k): the data do not depend on how they are evaluated
            P = np.random.default_rng((spec.seed, rounds)).uniform(lo, hi, size=(spec.chunk, len(lo)))
            rounds += 1
            drawn += len(P)
            v = f(P)
            if not np.all(np.isfinite(v)):
                raise InputError(f"{where}", f"the target is not finite at {int(np.sum(~np.isfinite(v)))} of "
                                             f"{len(P)} points in the box; shrink the box or fix the target")
            ok = np.ones(len(P), dtype=bool) if spec.keep is None else (v >= spec.keep[0]) & (v <= spec.keep[1])
            k = min(int(ok.sum()), spec.points - n)
            X[n : n + k] = P[ok][:k]
            Y[n : n + k] = v[ok][:k]
            n += k
            advance(k)
            if rounds >= 20 and n < 1e-3 * drawn:
                raise InputError(f"{where}.keep", f"kept {n} of {drawn} points drawn in the box; the target rarely "
                                                  "lies in 'keep' there: widen 'keep' or move the box")
    seconds = time.perf_counter() - t0
    from ..version import software_versions
    from .fingerprint import case_fingerprint

    with atomic_path(Path(out), force) as tmp, h5py.File(tmp, "w") as h:
        h.create_dataset("inputs", data=X)
        h.create_dataset("outputs", data=Y[:, None])
        h.attrs["generator"] = spec.kind
        h.attrs["spec"] = stamp
        h.attrs["case_fingerprint"] = case_fingerprint(case, network=name)
        h.attrs["seed"] = spec.seed
        h.attrs["case_name"] = case.name
        h.attrs["case_sha256"] = case.sha256
        h.attrs["network"] = name
        h.attrs["input_names"] = json.dumps(list(net.inputs))
        h.attrs["drawn"] = drawn
        h.attrs.update(software_versions())
    return {"pairs": int(n), "drawn": int(drawn), "seconds": seconds}
