"""Training-data generators: one case key, ``training.data.generator``, four kinds.

Optimal control, for a G&CNET: ``kind: collocation`` solves the direct (Hermite-Simpson +
IPOPT) problem from sampled initial states (:mod:`ettcli.generators.collocation`); ``kind: bgoe``
integrates Pontryagin's state-costate system backwards from sampled final conditions
(:mod:`ettcli.generators.bgoe`). A known target, for a network that represents a function (a neural
event manifold): ``kind: surface_distance`` (a closed mesh's signed distance minus an offset)
and ``kind: function`` (a case expression), sampled over a box (:mod:`ettcli.generators.sampled`).
Each writes an HDF5 cloning file (``inputs``, ``outputs``, provenance with the spec that made it).
``ett generate`` makes the file on request; ``ett train`` (cloning mode) makes it first when
it is missing, and refuses a file that another spec, or another version of the case, made
(an option is never silently ignored; stale pairs are never trained on:
:mod:`ettcli.generators.fingerprint`).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .fingerprint import case_fingerprint

__all__ = ["KINDS", "generator_kind", "check_generator", "check_network_columns", "ensure_generated", "generate"]

#: the generator kinds and what they are
KINDS = {"collocation": "direct optimal control (Hermite-Simpson collocation, IPOPT)",
         "bgoe": "backward generation of optimal examples (Pontryagin)",
         "surface_distance": "a closed mesh's signed distance minus an offset, sampled",
         "function": "a case expression of the network's inputs, sampled"}


def generator_kind(block, where: str) -> str:
    """The ``kind`` of a ``generator`` block, or an InputError naming the kinds."""
    kinds = ", ".join(f"'{k}' ({v})" for k, v in KINDS.items())
    if not isinstance(block, dict):
        raise InputError(where, f"expected a mapping with a 'kind' ({kinds}), got {block!r}")
    kind = block.get("kind")
    if kind is None:
        raise InputError(f"{where}.kind", f"missing: say which generator makes the data: {kinds}")
    if kind not in KINDS:
        raise InputError(f"{where}.kind", f"unknown generator {kind!r}; the kinds are {kinds}")
    return kind


def check_generator(case, block, where: str) -> str:
    """Validate a ``generator`` block for its kind before any work (the spec against the
    case's names; for collocation, that CasADi is installed); returns the kind. The BGOE
    problem itself (its symbolic state-costate system, costly for a large field) is built once,
    by the generator."""
    kind = generator_kind(block, where)
    if kind == "collocation":
        from .collocation import collocation_spec, load_casadi

        collocation_spec(case, where)
        load_casadi(where)
    elif kind == "bgoe":
        from ..io.config import validate_model
        from .bgoe import BgoeSpec

        validate_model(BgoeSpec, block, where)
    else:
        from .sampled import sampled_spec

        sampled_spec(block, where)
    return kind


def check_network_columns(case, block, network: str, where: str) -> None:
    """Before any generation: the network being trained takes the columns an optimal-control
    generator writes - inputs among the states (taken by name), and as many outputs as the
    controls (collocation) or the throttle and direction (BGOE). The sampled kinds check their
    network themselves."""
    kind = generator_kind(block, where)
    if kind not in ("bgoe", "collocation"):
        return
    net = case.model.networks[network]
    states = list(case.model.state)
    if kind == "bgoe":
        from ..io.config import validate_model
        from .bgoe import BgoeSpec

        spec = validate_model(BgoeSpec, block, where)
        n_out, what = 1 + len(spec.direction), f"the throttle and {len(spec.direction)} direction components"
    else:
        from .collocation import collocation_spec

        spec = collocation_spec(case, where)
        n_out, what = len(spec.controls), f"the controls {list(spec.controls)}"
    if net.outputs != n_out:
        raise InputError(case.at(f"networks.{network}.outputs"), f"got {net.outputs}; the {kind} generator writes "
                                                                  f"{n_out} output columns ({what})")
    others = [q for q in net.inputs if q not in states]
    if others:
        raise InputError(case.at(f"networks.{network}.inputs"), f"{others} {'is' if len(others) == 1 else 'are'} not "
                                                                 f"a state; the {kind} generator's input columns are "
                                                                 f"the states {states}")


def ensure_generated(case, data, where: str, progress=None, network: str | None = None) -> None:
    """``training.data`` (a validated CloningData) with a ``generator``: write ``data.file``
    if it is missing; if it exists it must have been made by the same spec (else InputError:
    options are never silently ignored). ``network``: the network being trained (whose inputs a
    sampled target is drawn over)."""
    gwhere = f"{where}.generator"
    kind = generator_kind(data.generator, gwhere)
    path = case.resolve(data.file)
    if kind == "bgoe":
        from ..io.config import validate_model
        from . import bgoe

        spec = validate_model(bgoe.BgoeSpec, data.generator, gwhere)
        stamp, make = bgoe.spec_json(spec), lambda: bgoe.generate(case, spec, path, progress=progress)
    elif kind == "collocation":
        from . import collocation

        spec = collocation.collocation_spec(case, gwhere)

        def make():
            collocation.load_casadi(gwhere)
            collocation.generate(case, path, progress=progress)

        stamp = collocation.spec_json(collocation.effective_spec(case, spec))
    else:
        from . import sampled

        spec = sampled.sampled_spec(data.generator, gwhere)
        stamp = sampled.spec_stamp(case, spec, gwhere)  # with the mesh files' hashes
        make = lambda: sampled.generate(case, spec, path, network=network, where=gwhere, progress=progress)
    if not path.exists():
        make()
        return
    made_spec, made_from = _file_stamps(path)
    if made_spec != stamp:
        raise InputError(f"{where}.file", f"{str(path)!r} exists but was not generated by this generator spec"
                                          f"{' (or its mesh changed)' if kind == 'surface_distance' else ''}; "
                                          "delete it to regenerate, or give another 'file'")
    sampled = kind in ("surface_distance", "function")  # a sampled target also depends on its network's box
    if made_from != case_fingerprint(case, network=network if sampled else None):
        raise InputError(f"{where}.file", f"{str(path)!r} was generated from another version of this case (its "
                                          "states, parameters, definitions, dynamics, gravity file or the networks "
                                          f"they use{', or the network inputs and input_bounds' if sampled else ''} "
                                          "differ, or the file predates this check): its pairs are stale; delete it "
                                          "to regenerate, or give another 'file'")


def _file_stamps(path: Path) -> tuple[str | None, str | None]:
    """The ``spec`` and ``case_fingerprint`` attributes a generator wrote into ``path`` (None
    where it is not such a file)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("spec"), f.attrs.get("case_fingerprint")
    except OSError:
        return None, None


def generate(case, block: dict, out: Path, where: str, *, count: int | None = None, seed: int | None = None,
             force: bool = False, progress=None, network: str | None = None, executor=None) -> dict:
    """Run the generator ``block`` of ``case`` into ``out``; ``count`` overrides its number of
    trajectories (collocation), arcs (bgoe) or points (sampled targets), ``seed`` its seed.
    ``executor`` (:mod:`ettcli.montecarlo.executor`) solves a collocation or BGOE generator's
    problems (None: the kind's default; the sampled kinds take none). Returns a summary with
    ``kind``, ``file``, ``seconds`` and the kind's own counts."""
    kind = generator_kind(block, where)
    if kind in ("surface_distance", "function"):
        from .sampled import generate as run
        from .sampled import sampled_spec

        if count is not None and count < 1:
            raise InputError("trajectories", f"got {count}; give a positive number of points")
        if executor is not None:
            raise InputError("executor", f"generator kind {kind!r} samples its points in this process and takes "
                                         "no executor; give none")
        spec = sampled_spec(block, where)
        update = {k: v for k, v in (("points", count), ("seed", seed)) if v is not None}
        spec = spec.model_copy(update=update) if update else spec
        res = run(case, spec, out, network=network, where=where, progress=progress, force=force)
        return {"kind": kind, "file": str(out), **res}
    if count is not None and count < 1:
        raise InputError("trajectories", f"got {count}; give a positive number of "
                                         f"{'arcs' if kind == 'bgoe' else 'trajectories'}")
    if kind == "bgoe":
        from ..io.config import validate_model
        from .bgoe import BgoeSpec
        from .bgoe import generate as run

        spec = validate_model(BgoeSpec, block, where)
        update = {k: v for k, v in (("arcs", count), ("seed", seed)) if v is not None}
        spec = spec.model_copy(update=update) if update else spec
        res = run(case, spec, out, progress=progress, force=force, executor=executor)
        return {"kind": kind, "file": str(out), **res}
    from .collocation import generate as run

    res = run(case, out, trajectories=count, seed=seed, force=force, progress=progress, executor=executor)
    n = len(res.solutions) + len(res.failures)
    return {"kind": kind, "file": str(res.path), "requested": n, "solved": len(res.solutions),
            "failed": len(res.failures), "failure_reasons": sorted({f.reason for f in res.failures}),
            "seconds": res.seconds, "trajectories_per_second": res.rate,
            "executor": executor.description if executor is not None else "this process (one chain at a time)"}
