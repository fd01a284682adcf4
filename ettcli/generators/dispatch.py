"""Training-data generators: one case key, ``training.data.generator``, four kinds.

Optimal control, for a G&CNET: ``kind: collocation`` solves the direct (Hermite-Simpson +
IPOPT) problem from sampled initial states (:mod:`ettcli.generators.collocation`); ``kind: bgoe``
integrates Pontryagin's state-costate system backwards from sampled final conditions
(:mod:`ettcli.generators.bgoe`). A known target, for a network that represents a function (a neural
event manifold): ``kind: surface_distance`` (a closed mesh's signed distance minus an offset)
and ``kind: function`` (a case expression), sampled over a box (:mod:`ettcli.generators.sampled`).
Each writes an HDF5 cloning file (``inputs``, ``outputs``, provenance with the spec that made it).
``ett generate`` makes the file on request; ``ett train`` (cloning mode) makes it first when
it is missing, and refuses a file that another spec made (an option is never silently
ignored).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError

__all__ = ["KINDS", "generator_kind", "ensure_generated", "generate"]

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


def ensure_generated(case, data, where: str, progress=None, network: str | None = None) -> None:
    """``training.data`` (a validated CloningData) with a ``generator``: write ``data.file``
    if it is missing; if it exists it must have been made by the same spec (else InputError).
    ``network``: the network being trained (whose inputs a sampled target is drawn over)."""
    kind = generator_kind(data.generator, f"{where}.generator")
    if kind == "bgoe":
        from .bgoe import ensure_generated as ensure
    elif kind == "collocation":
        from .collocation import ensure_generated as ensure
    else:
        from .sampled import ensure_generated as sampled

        return sampled(case, data, where, progress, network=network)
    ensure(case, data, where, progress)


def generate(case, block: dict, out: Path, where: str, *, count: int | None = None, seed: int | None = None,
             force: bool = False, progress=None, network: str | None = None) -> dict:
    """Run the generator ``block`` of ``case`` into ``out``; ``count`` overrides its number of
    trajectories (collocation), arcs (bgoe) or points (sampled targets), ``seed`` its seed.
    Returns a summary with ``kind``, ``file``, ``seconds`` and the kind's own counts."""
    kind = generator_kind(block, where)
    if kind in ("surface_distance", "function"):
        from .sampled import generate as run
        from .sampled import sampled_spec

        if count is not None and count < 1:
            raise InputError("trajectories", f"got {count}; give a positive number of points")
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
        res = run(case, spec, out, progress=progress, force=force)
        return {"kind": kind, "file": str(out), **res}
    from .collocation import generate as run

    res = run(case, out, trajectories=count, seed=seed, force=force, progress=progress)
    n = len(res.solutions) + len(res.failures)
    return {"kind": kind, "file": str(res.path), "requested": n, "solved": len(res.solutions),
            "failed": len(res.failures), "failure_reasons": sorted({f.reason for f in res.failures}),
            "seconds": res.seconds, "trajectories_per_second": res.rate}
