"""``ett info``: an ETT file's metadata (what it maps, where it came from), as text or JSON."""

from __future__ import annotations

import json

import numpy as np

from ..engine.ettmap import EttMap

__all__ = ["file_info", "info_table"]

_PROVENANCE = ("case_name", "case_sha256", "created", "ettcli_version", "heyoka_version")
_ROOT = ("format", "format_version", "kind", "order") + _PROVENANCE


def _plain(v):
    """numpy scalars to Python; JSON strings of the metadata (lists, objects) decoded; what JSON
    cannot hold (bytes, byte-string arrays, complex numbers, object references, empty values:
    attributes other writers leave, which readers ignore) as text, so that ``info`` prints any
    file it reads (a review: a fixed-length string array crashed both outputs)."""
    if isinstance(v, (bytes, np.bytes_)):
        return bytes(v).decode("utf-8", "backslashreplace")
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, np.ndarray):
        if v.dtype.kind in "SO":  # byte strings, variable-length values: item by item
            return [_plain(x) for x in v.ravel().tolist()]
        return v.tolist() if v.dtype.kind in "biufU" else repr(v)
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except ValueError:
            return v
    if v is None or isinstance(v, (bool, int, float, str, list, dict)):
        return v
    return repr(v)


def _printable(text: str) -> str:
    """A string from the file as one line of plain text: control characters (terminal escapes,
    newlines that would forge lines of the table) escaped (a review)."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))


def file_info(ett: EttMap, source: str) -> dict:
    """Everything ``ett info`` reports about the map ``ett`` read from ``source``."""
    a = ett.attrs
    meta = {k: _plain(v) for k, v in sorted(a.items()) if k not in _ROOT and not k.startswith("_")
            and k != "boundary_solution"}
    return {
        "file": source,
        "format": str(a.get("format", "ett")),
        "format_version": int(a.get("format_version", 1)),
        "kind": ett.kind,
        "order": int(ett.order),
        "terms": int(ett.coefficients.shape[1]),
        "variables": list(ett.variables),
        "nominal_inputs": dict(zip(ett.variables, np.asarray(ett.nominal_inputs, dtype=float).tolist())),
        "outputs": list(ett.outputs),
        "nominal_outputs": dict(zip(ett.outputs, np.asarray(ett.nominal_outputs, dtype=float).tolist())),
        "uncertainty": ({k: v.model_dump(exclude_none=True) for k, v in ett.uncertainty.items()}
                        if ett.uncertainty else None),
        "provenance": {k: str(a.get(k, "")) for k in _PROVENANCE},
        "case_yaml_embedded": "case/yaml" in a.get("_extra", {}),
        "boundary_unknowns": list(a["boundary_solution"]["outputs"]) if a.get("boundary_solution") else None,
        "metadata": meta,
    }


def info_table(info: dict) -> str:
    """The readable form of :func:`file_info`."""
    p = info["provenance"]
    lines = [f"{info['file']}: ETT file, format {info['format']} version {info['format_version']}",
             f"  {info['kind']} map of order {info['order']}, {len(info['variables'])} variables, "
             f"{len(info['outputs'])} outputs, {info['terms']} terms per output",
             "  variables (nominal values):"]
    lines += [f"    {k:12s} {v:.17g}" for k, v in info["nominal_inputs"].items()]
    lines.append("  outputs (nominal values):")
    lines += [f"    {k:12s} {v:.17g}" for k, v in info["nominal_outputs"].items()]
    if info["uncertainty"]:
        lines.append("  uncertainty: " + json.dumps(info["uncertainty"]))
    else:
        lines.append("  uncertainty: none stored (propagate needs an uncertainty file)")
    lines.append(f"  case {p['case_name']!r}, sha256 {_printable(p['case_sha256'] or '-')}"
                 + (" (case YAML embedded)" if info["case_yaml_embedded"] else ""))
    lines.append(f"  written {_printable(p['created'] or '-')} by ettcli {_printable(p['ettcli_version'] or '-')} "
                 f"with heyoka {_printable(p['heyoka_version'] or '-')}")
    if info["boundary_unknowns"]:
        lines.append("  boundary-value unknowns: " + ", ".join(info["boundary_unknowns"]))
    if info["metadata"]:
        lines.append("  metadata:")
        lines += [f"    {_printable(k)}: {_printable(json.dumps(v) if isinstance(v, (dict, list)) else v)}"
                  for k, v in info["metadata"].items()]
    return "\n".join(lines)
