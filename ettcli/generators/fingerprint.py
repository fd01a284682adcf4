"""What a generated cloning file was made from, besides its generator spec: the case's fingerprint.

A generator's pairs depend on its spec (compared as ``spec``) *and* on the case it reads: the
states, parameters, definitions, dynamics (or Hamiltonian), controls and gravity model, the
bytes of the gravity file, and any network the dynamics evaluate (its spec and weights file);
a sampled target also on the trained network's inputs and ``input_bounds`` (its box). Change
any of these and a file made before is stale: ``ett train`` must not reuse it.
:func:`case_fingerprint` is the SHA-256 of exactly those parts (not of the whole case file,
so that editing, say, the epochs or the uncertainty does not throw the data away); every
generator stores it as the ``case_fingerprint`` attribute and
:func:`~ettcli.generators.dispatch.ensure_generated` compares it.
"""

from __future__ import annotations

import hashlib
import json
import re

__all__ = ["case_fingerprint"]

#: the case keys a generator reads (the rest - event, expansion, uncertainty, training but for
#: the generator spec, stored apart, settings but for the seed - do not change its pairs)
READ_KEYS = ("state", "parameters", "definitions", "gravity", "dynamics", "hamiltonian", "controls")


def case_fingerprint(case, network: str | None = None, seed: int | None = None) -> str:
    """SHA-256 (hex) of what a generator reads from ``case`` besides its spec; ``network``: the
    network a sampled target is drawn for (its inputs and box count), ``seed``: the seed used
    when the spec gives none (``settings.seed``)."""
    from ..model.networks import file_sha256

    m = case.model
    doc: dict = {k: _dump(getattr(m, k)) for k in READ_KEYS}
    files: dict = {}
    if m.gravity is not None and getattr(m.gravity, "file", None):
        p = case.resolve(m.gravity.file)
        files["gravity.file"] = file_sha256(p) if p.is_file() else None
    text = json.dumps([doc["definitions"], doc["dynamics"], doc["hamiltonian"]], sort_keys=True)
    for name, net in sorted(m.networks.items()):
        if re.search(rf"(?<![A-Za-z0-9_.]){re.escape(name)}\s*\[", text):  # evaluated by the dynamics
            doc[f"networks.{name}"] = _dump(net)
            if net.weights:
                p = case.resolve(net.weights)
                files[f"networks.{name}.weights"] = file_sha256(p) if p.is_file() else None
    if network is not None and network in m.networks:
        net = m.networks[network]
        doc["trained_network"] = {"inputs": list(net.inputs), "input_bounds": _dump(net.input_bounds)}
    doc["files_sha256"] = files
    doc["seed"] = seed
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _dump(v):
    return v.model_dump(mode="json") if hasattr(v, "model_dump") else v
