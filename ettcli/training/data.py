"""Training data: observed trajectories (CSV or HDF5 arcs) and cloning pairs (HDF5)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError


@dataclass
class Arc:
    name: str
    t: np.ndarray  # (n,)
    x: np.ndarray  # (n, n_states), in the case's state order


def load_arcs(path: Path, spec, states: list[str], where: str) -> list[Arc]:
    """Arcs of observations of every state. CSV: one arc, columns named by ``spec.states``;
    HDF5: groups ``/arcs/<name>`` with a dataset ``t`` and one dataset per state."""
    if not path.is_file():
        raise InputError(f"{where}.file", f"{str(path)!r} not found (relative paths are relative to the case file)")
    cols = spec.states or {s: s for s in states}
    missing = [s for s in states if s not in cols]
    if missing:
        raise InputError(f"{where}.states", f"no column for state(s) {missing}; trajectory training needs every "
                                            "state observed")
    if path.suffix.lower() == ".csv":
        table = read_csv(path, f"{where}.file")
        names = list(table)
        for col in [spec.time, *cols.values()]:
            if col not in names:
                raise InputError(f"{where}", f"column {col!r} not in {path} (columns: {', '.join(names)})")
        t = table[spec.time] - spec.time_offset
        x = np.stack([table[cols[s]] for s in states], axis=1)
        arcs = [Arc(path.stem, t, x)]
    elif path.suffix.lower() in (".h5", ".hdf5"):
        import h5py

        with h5py.File(path, "r") as f:
            if "arcs" not in f:
                raise InputError(f"{where}.file", f"{path} has no group /arcs; write /arcs/<name>/t and one dataset "
                                                  "per state")
            arcs = []
            for name in sorted(f["arcs"], key=_natural):
                g = f["arcs"][name]
                for key in ["t", *cols.values()]:
                    if key not in g:
                        raise InputError(f"{where}.file", f"{path}: /arcs/{name} has no dataset {key!r}")
                arcs.append(Arc(name, g["t"][()] - spec.time_offset,
                                np.stack([g[cols[s]][()] for s in states], axis=1)))
    else:
        raise InputError(f"{where}.file", f"{str(path)!r}: use a .csv table or an .h5 file of arcs")
    for a in arcs:
        if len(a.t) < 2 or not np.all(np.diff(a.t) > 0):
            raise InputError(f"{where}.file", f"arc {a.name!r}: times must increase and have at least 2 points")
        if not np.all(np.isfinite(a.x)):
            raise InputError(f"{where}.file", f"arc {a.name!r}: non-finite observations")
    return arcs


def read_csv(path: Path, where: str) -> dict[str, np.ndarray]:
    """A numeric CSV table: '#' comment lines, one header row, then numbers."""
    import csv

    with path.open(newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.reader(line for line in fh if line.strip() and not line.lstrip().startswith("#"))]
    if len(rows) < 2:
        raise InputError(where, f"{path}: expected a header row and data rows")
    header = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=np.float64)
    except ValueError as exc:
        raise InputError(where, f"{path}: not a numeric table ({exc})") from None
    if data.shape[1] != len(header):
        raise InputError(where, f"{path}: {data.shape[1]} values per row for {len(header)} columns")
    return {h: data[:, i] for i, h in enumerate(header)}


def _natural(s: str):
    return (0, int(s)) if s.isdigit() else (1, s)


def pairs(arcs: list[Arc]):
    """Consecutive observation pairs of every arc: ``(t0, x0, t1, x1)``."""
    t0, x0, t1, x1 = [], [], [], []
    for a in arcs:
        t0.append(a.t[:-1])
        x0.append(a.x[:-1])
        t1.append(a.t[1:])
        x1.append(a.x[1:])
    return np.concatenate(t0), np.concatenate(x0), np.concatenate(t1), np.concatenate(x1)


def load_cloning(path: Path, spec, n_in: int, n_out: int, where: str, with_groups: bool = False):
    """(X, Y) of a cloning file, or (X, Y, groups) with ``with_groups`` (groups None without
    ``spec.groups``). ``spec.logit_outputs`` columns are returned as log(y / (1 - y))."""
    import h5py

    if not path.is_file():
        raise InputError(f"{where}.file", f"{str(path)!r} not found (relative paths are relative to the case file)")
    try:
        with h5py.File(path, "r") as f:
            for k in (spec.inputs, spec.outputs):
                if k not in f:
                    raise InputError(f"{where}", f"{path} has no dataset {k!r}")
            X = f[spec.inputs][()].astype(np.float64)
            Y = f[spec.outputs][()].astype(np.float64)
            groups = None
            if getattr(spec, "groups", None) is not None:
                if spec.groups not in f:
                    raise InputError(f"{where}.groups", f"{path} has no dataset {spec.groups!r}; name the dataset "
                                                        "of each row's group (BGOE writes 'arc') or remove 'groups'")
                groups = f[spec.groups][()]
    except OSError as exc:
        raise InputError(f"{where}.file", f"{path}: not an HDF5 file ({exc})") from None
    if X.ndim != 2 or X.shape[1] != n_in:
        raise InputError(f"{where}.inputs", f"dataset has shape {X.shape}, the network takes {n_in} inputs")
    if Y.ndim != 2 or Y.shape[1] != n_out or len(Y) != len(X):
        raise InputError(f"{where}.outputs", f"dataset has shape {Y.shape}, expected ({len(X)}, {n_out})")
    if groups is not None and groups.shape != (len(X),):
        raise InputError(f"{where}.groups", f"dataset has shape {groups.shape}, expected ({len(X)},)")
    for k in getattr(spec, "logit_outputs", []):
        if not 0 <= k < n_out:
            raise InputError(f"{where}.logit_outputs", f"column {k} is not an output column (0..{n_out - 1})")
        col = Y[:, k]
        if not np.all((col > 0) & (col < 1)):
            raise InputError(f"{where}.logit_outputs", f"output column {k} has values outside (0, 1) (range "
                                                       f"[{col.min():.6g}, {col.max():.6g}]); a logit needs 0 < y < 1")
        Y[:, k] = np.log(col / (1.0 - col))
    return (X, Y, groups) if with_groups else (X, Y)
