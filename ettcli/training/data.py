"""Training data: observed trajectories (CSV or HDF5 arcs) and cloning pairs (HDF5)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import note_input
from ..errors import InputError


@dataclass
class Arc:
    name: str
    t: np.ndarray  # (n,)
    x: np.ndarray  # (n, n_states), in the case's state order


def _check_data_file(path: Path, where: str) -> None:
    if path.exists() and not path.is_file():
        raise InputError(f"{where}.file", f"{str(path)!r} is not a regular file (a directory or a device); give the "
                                          "data file")
    if not path.is_file():
        raise InputError(f"{where}.file", f"{str(path)!r} not found (relative paths are relative to the case file)")


def load_arcs(path: Path, spec, states: list[str], where: str) -> list[Arc]:
    """Arcs of observations of every state. CSV: one arc, columns named by ``spec.states``;
    HDF5: groups ``/arcs/<name>`` with a dataset ``t`` and one dataset per state."""
    _check_data_file(path, where)
    note_input(path, f"the training data file ({where}.file)")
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

        from ..hdf5_safety import check_read_size, check_self_contained

        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise InputError(f"{where}.file", f"{path}: not an HDF5 file ({' '.join(str(exc).split())[:120]})") from None
        with f:
            check_self_contained(f, lambda text: f"{path}: {text}", lambda m: InputError(f"{where}.file", m))
            if not isinstance(f.get("arcs"), h5py.Group):
                raise InputError(f"{where}.file", f"{path} has no group /arcs; write /arcs/<name>/t and one dataset "
                                                  "per state")
            arcs = []
            running = [0.0]  # every arc's datasets together
            for name in sorted(f["arcs"], key=_natural):
                g = f["arcs"][name]
                if not isinstance(g, h5py.Group):
                    raise InputError(f"{where}.file", f"{path}: /arcs/{name} is not a group; write /arcs/<name>/t "
                                                      "and one dataset per state")
                cols_here = {}
                for key in ["t", *cols.values()]:
                    ds = g.get(key)
                    at = f"{path}: /arcs/{name}/{key}"
                    if ds is None:
                        raise InputError(f"{where}.file", f"{path}: /arcs/{name} has no dataset {key!r}")
                    if not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind not in "fiu":
                        what = "a group" if not isinstance(ds, h5py.Dataset) else f"{ds.ndim}-D of dtype {ds.dtype}"
                        raise InputError(f"{where}.file", f"{at} is {what}; each must be a 1-D dataset of real "
                                                          "numbers, one per observation")
                    check_read_size(ds, lambda text: f"{path}: {text}", lambda m: InputError(f"{where}.file", m),
                                    running=running)
                    if cols_here and len(ds) != len(cols_here["t"]):
                        raise InputError(f"{where}.file", f"{at} has {len(ds)} values for {len(cols_here['t'])} times; "
                                                          "give one value per observation time")
                    cols_here[key] = ds[()].astype(np.float64)
                arcs.append(Arc(name, cols_here["t"] - spec.time_offset,
                                np.stack([cols_here[cols[s]] for s in states], axis=1)))
            if not arcs:
                raise InputError(f"{where}.file", f"{path}: /arcs holds no arc; write /arcs/<name>/t and one dataset "
                                                  "per state")
    else:
        raise InputError(f"{where}.file", f"{str(path)!r}: use a .csv table or an .h5 file of arcs")
    for a in arcs:
        if not np.all(np.isfinite(a.t)):
            k = int(np.flatnonzero(~np.isfinite(a.t))[0])
            raise InputError(f"{where}.file", f"arc {a.name!r}: time {a.t[k]} at row {k} is not finite; give "
                                              "finite, increasing times")
        if len(a.t) < 2 or not np.all(np.diff(a.t) > 0):
            raise InputError(f"{where}.file", f"arc {a.name!r}: times must increase and have at least 2 points")
        if not np.all(np.isfinite(a.x)):
            raise InputError(f"{where}.file", f"arc {a.name!r}: non-finite observations")
    return arcs


def read_csv(path: Path, where: str) -> dict[str, np.ndarray]:
    """A numeric CSV table: '#' comment lines, one header row, then numbers."""
    import csv

    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(line for line in fh if line.strip() and not line.lstrip().startswith("#"))]
    except UnicodeDecodeError as exc:
        raise InputError(where, f"{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start}); "
                                "save the table as UTF-8") from None
    if len(rows) < 2:
        raise InputError(where, f"{path}: expected a header row and data rows")
    header = [h.strip() for h in rows[0]]
    seen = set()
    for h in header:  # a repeated name kept its last column silently
        if h in seen:
            raise InputError(where, f"{path}: the header names column {h!r} twice; name each column once")
        seen.add(h)
    values = []
    for k, r in enumerate(rows[1:], start=1):  # k: the data row (the header is row 0); rows name themselves
        if len(r) != len(header):
            raise InputError(where, f"{path}: data row {k} has {len(r)} values for {len(header)} columns "
                                    f"({', '.join(header)})")
        try:
            values.append([float(v) for v in r])
        except ValueError:
            bad = next(i for i, v in enumerate(r) if not _is_float(v))
            raise InputError(where, f"{path}: data row {k}, column {header[bad]!r}: {r[bad].strip()!r} is not a "
                                    "number") from None
    data = np.array(values, dtype=np.float64)
    bad = np.argwhere(~np.isfinite(data))
    if bad.size:
        k, i = (int(v) for v in bad[0])
        raise InputError(where, f"{path}: data row {k + 1}, column {header[i]!r} is not finite ({float(data[k, i])!r}; "
                                f"{len(bad)} non-finite value(s) in all); give finite numbers")
    return {h: data[:, i] for i, h in enumerate(header)}


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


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


def load_cloning(path: Path, spec, n_in: int, n_out: int, where: str, with_groups: bool = False,
                 inputs: list[str] | None = None, inputs_where: str = "networks.inputs"):
    """(X, Y) of a cloning file, or (X, Y, groups) with ``with_groups`` (groups None without
    ``spec.groups``). ``spec.logit_outputs`` columns are returned as log(y / (1 - y)).

    ``inputs``: the network's input names. A file that names its input columns (the
    generators do: ``input_names``, or collocation's ``states``) has them taken by name, in
    the network's order - a network whose inputs are the states in another order gets the
    right columns - and an input the file does not have is an error naming ``inputs_where``.
    An empty file, or a non-finite value, is an error naming the dataset."""
    import h5py

    _check_data_file(path, where)
    note_input(path, f"the training data file ({where}.file)")
    from ..hdf5_safety import check_read_size, check_self_contained

    try:
        with h5py.File(path, "r") as f:
            check_self_contained(f, lambda text: f"{path}: {text}", lambda m: InputError(f"{where}.file", m))
            for k in (spec.inputs, spec.outputs):
                if k not in f:
                    raise InputError(f"{where}", f"{path} has no dataset {k!r}")
                key = f"{where}.{'inputs' if k == spec.inputs else 'outputs'}"
                if not isinstance(f[k], h5py.Dataset) or f[k].ndim != 2:
                    raise InputError(key, f"{path}: {k!r} is not a 2-D dataset (rows of values)")
                if f[k].dtype.kind not in "fiu":  # strings were an internal error, complex lost its imaginary part
                    raise InputError(key, f"{path}: {k!r} holds {f[k].dtype} values, not real numbers; write "
                                          "floating-point (or integer) rows")
            running = [0.0]
            for k in (spec.inputs, spec.outputs):  # before reading: the rows are the user's
                check_read_size(f[k], lambda text: f"{path}: {text}", lambda m: InputError(f"{where}.file", m),
                                running=running)
            X = f[spec.inputs][()].astype(np.float64)
            Y = f[spec.outputs][()].astype(np.float64)
            names = _column_names(f, spec.inputs)
            groups = None
            if getattr(spec, "groups", None) is not None:
                if spec.groups not in f:
                    raise InputError(f"{where}.groups", f"{path} has no dataset {spec.groups!r}; name the dataset "
                                                        "of each row's group (BGOE writes 'arc') or remove 'groups'")
                if not isinstance(f[spec.groups], h5py.Dataset) or f[spec.groups].shape != (len(X),):
                    raise InputError(f"{where}.groups", f"{path}: {spec.groups!r} is not a dataset of shape "
                                                        f"({len(X)},): one group per row")
                if f[spec.groups].dtype.kind not in "iu":  # a float group 6.5 was reported as 6, NaN never held out
                    raise InputError(f"{where}.groups", f"{path}: {spec.groups!r} holds {f[spec.groups].dtype} "
                                                        "values; a group is an integer id per row (BGOE writes the "
                                                        "arc number): write integers")
                groups = f[spec.groups][()]
    except OSError as exc:
        raise InputError(f"{where}.file", f"{path}: not an HDF5 file ({exc})") from None
    if X.ndim == 2 and len(X) == 0:
        raise InputError(f"{where}.file", f"{path}: dataset {spec.inputs!r} has no rows; nothing to train on "
                                          "(regenerate the data, or name another file)")
    if names is not None and inputs is not None and X.ndim == 2 and X.shape[1] == len(names):
        missing = [q for q in inputs if q not in names]
        if missing:
            raise InputError(inputs_where, f"{missing} {'is' if len(missing) == 1 else 'are'} not among the data "
                                           f"file's input columns {names} ({path}); name the network's inputs "
                                           "from them, or generate data for these inputs")
        X = X[:, [names.index(q) for q in inputs]]
    if X.ndim != 2 or X.shape[1] != n_in:
        raise InputError(f"{where}.inputs", f"dataset has shape {X.shape}, the network takes {n_in} inputs")
    if Y.ndim != 2 or Y.shape[1] != n_out or len(Y) != len(X):
        raise InputError(f"{where}.outputs", f"dataset has shape {Y.shape}, expected ({len(X)}, {n_out})")
    if groups is not None and groups.shape != (len(X),):
        raise InputError(f"{where}.groups", f"dataset has shape {groups.shape}, expected ({len(X)},)")
    for key, A in ((spec.inputs, X), (spec.outputs, Y)):
        bad = ~np.isfinite(A)
        if bad.any():
            row, col = (int(v) for v in np.argwhere(bad)[0])
            raise InputError(f"{where}.file", f"{path}: dataset {key!r} has {int(bad.sum())} non-finite value(s) "
                                              f"(first: row {row}, column {col}: {A[row, col]}); remove those rows "
                                              "or regenerate the data")
    logits = list(getattr(spec, "logit_outputs", []))
    for k in logits:
        if logits.count(k) > 1:  # the logit was applied twice, and the data blamed
            raise InputError(f"{where}.logit_outputs", f"column {k} is listed {logits.count(k)} times; list each "
                                                       "output column once")
    for k in logits:
        if not 0 <= k < n_out:
            raise InputError(f"{where}.logit_outputs", f"column {k} is not an output column (0..{n_out - 1})")
        col = Y[:, k]
        if not np.all((col > 0) & (col < 1)):
            raise InputError(f"{where}.logit_outputs", f"output column {k} has values outside (0, 1) (range "
                                                       f"[{col.min():.6g}, {col.max():.6g}]); a logit needs 0 < y < 1")
        Y[:, k] = np.log(col / (1.0 - col))
    return (X, Y, groups) if with_groups else (X, Y)


def _column_names(f, dataset: str) -> list[str] | None:
    """The input columns' names a generator stored with ``dataset`` (``input_names``, or the
    collocation file's ``states``), or None."""
    import json

    if dataset != "inputs":
        return None
    for attr in ("input_names", "states"):
        raw = f.attrs.get(attr)
        if raw is None:
            continue
        try:
            names = json.loads(raw)
        except (TypeError, ValueError):
            return None
        if isinstance(names, list) and all(isinstance(q, str) for q in names):
            return names
    return None

