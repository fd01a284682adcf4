"""``ett eval``: read deviation points (CSV, NPY or HDF5), evaluate the map, write the outputs.

Formats, chosen by the file's suffix:

* ``.csv``: a header naming every variable of the map once (any order), then one point
  per row. Written with the outputs as the header and 17 significant digits, so values
  read back bit for bit.
* ``.npy``: a 2-D real array ``(N, n_vars)``, columns in the file's ``/variables`` order
  (read as data only: ``allow_pickle=False``). Written as ``(N, n_out)`` float64.
* ``.h5`` / ``.hdf5``: dataset ``points`` ``(N, n_vars)``; an optional string dataset
  ``variables`` names its columns. Written with datasets ``values`` ``(N, n_out)``,
  ``outputs``, ``points`` and ``variables``.

Points are *deviations* from the nominal inputs, as for the points of ``ett propagate``; the outputs are the
map's values (not changes).
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np

from ..atomic import note_input
from ..engine.ettmap import EttMap
from ..errors import InputError, NonFiniteValues

__all__ = ["FORMATS", "output_format", "read_points", "evaluate_points", "write_values", "values_bytes"]

FORMATS = {".csv": "csv", ".npy": "npy", ".h5": "hdf5", ".hdf5": "hdf5"}


def _format(path: str, where: str) -> str:
    if path == "-" and where != "output":
        raise InputError(where, "'-': points are not read from stdin (the map may be); give a .csv, .npy or .h5 file")
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise InputError(where, f"{path!r} has suffix {Path(path).suffix or '(none)'!r}; use .csv, .npy, .h5 or "
                                ".hdf5" + (", or '-' for CSV on stdout" if where == "output" else ""))
    return fmt


def output_format(path: str) -> str:
    """The format ``ett eval -o PATH`` writes (``-``: CSV on stdout)."""
    return "csv" if path == "-" else _format(path, "output")


def _check_array(a, variables: list[str], where: str) -> np.ndarray:
    if a.dtype.kind not in "fiu":
        what = {"b": "booleans", "c": "complex numbers", "O": "strings or Python objects", "U": "strings", "S": "bytes"}
        raise InputError(where, f"holds {what.get(a.dtype.kind, a.dtype.str)} (dtype {a.dtype}); the points must be "
                                "real numbers (float or integer)")
    if a.ndim != 2:
        raise InputError(where, f"has shape {a.shape}; give a 2-D array (points, {len(variables)} variables: "
                                f"{', '.join(variables)}), e.g. reshape(-1, {len(variables)})")
    if a.shape[1] != len(variables):
        raise InputError(where, f"has {a.shape[1]} columns but the map has {len(variables)} variables "
                                f"({', '.join(variables)}); give one column per variable, in that order")
    if a.shape[0] == 0:
        raise InputError(where, "holds no points; give at least one row")
    return np.asarray(a, dtype=np.float64)


#: A number as ett writes and reads it: decimal digits, an optional sign, point and exponent, or
#: nan / inf (refused later as not finite). ``float`` alone also took '1_0' as 10 and
#: full-width digits (a review).
_PLAIN_NUMBER = re.compile(r"^[+-]?(([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|nan|inf|infinity)$", re.IGNORECASE)


def _check_npy_size(p: Path, where: str) -> None:
    """A .npy header declares the array's shape: refuse one that declares more bytes than the
    file holds before numpy allocates them (a 192-byte file declaring (1e11, 2) was reported as
    out of memory, exit 3)."""
    try:
        with p.open("rb") as fh:
            fmt = np.lib.format
            version = fmt.read_magic(fh)
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(fh)
            offset = fh.tell()
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise InputError(where, f"is not a valid .npy file ({' '.join(str(exc).split())[:120]}); write it with "
                                "numpy.save") from None
    need = int(np.prod(shape, dtype=object)) * int(dtype.itemsize)
    have = p.stat().st_size - offset
    if need > have:
        raise InputError(where, f"is not a valid .npy file: its header declares shape {tuple(shape)} ({need} bytes), "
                                f"the file holds {have}; write it with numpy.save")


def _reorder(a: np.ndarray, names: list[str], variables: list[str], where: str) -> np.ndarray:
    """Columns named ``names`` -> the map's variable order; every variable exactly once."""
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(where, f"names {', '.join(dup)} more than once; name each variable once")
    unknown = [n for n in names if n not in variables]
    if unknown:
        raise InputError(where, f"{', '.join(map(repr, unknown))} {'is' if len(unknown) == 1 else 'are'} not a "
                                f"variable of the map; its variables are {', '.join(variables)}")
    missing = [v for v in variables if v not in names]
    if missing:
        raise InputError(where, f"has no column for {', '.join(missing)}; name every variable of the map "
                                f"({', '.join(variables)}; a deviation of 0 is written as 0)")
    return a[:, [names.index(v) for v in variables]]


def _read_csv(text: str, variables: list[str], where: str) -> np.ndarray:
    try:
        # a blank line (no cells, or spaces only) is skipped; a row of empty cells (",") is a point with no
        # values, refused below: it was dropped silently, and the outputs no longer lined up with the
        # input's rows (a review)
        rows = [r for r in csv.reader(io.StringIO(text)) if r and not (len(r) == 1 and not r[0].strip())]
    except csv.Error as exc:  # e.g. one stray quote makes the rest of the file one field
        raise InputError(where, f"is not valid CSV ({' '.join(str(exc).split())}); check for an unbalanced "
                                "double quote") from None
    if not rows:
        raise InputError(where, f"is empty; write a header naming the variables ({','.join(variables)}), then one "
                                "point per row")
    names = [c.strip() for c in rows[0]]
    try:
        [float(n) for n in names]
        numeric = not set(names) <= set(variables)  # variables named nan or inf are a header, not numbers
    except ValueError:
        numeric = False
    if numeric:
        raise InputError(where, f"first row {','.join(names)} is numbers, not a header; start with a header naming "
                                f"the variables, e.g. {','.join(variables)}")
    data = np.empty((len(rows) - 1, len(names)))
    for i, r in enumerate(rows[1:]):
        if len(r) != len(names):
            raise InputError(where, f"row {i + 1} has {len(r)} values but the header names {len(names)} columns")
        for j, c in enumerate(r):
            try:
                if not _PLAIN_NUMBER.match(c.strip()):  # float() also takes '1_0' (10) and full-width digits
                    raise ValueError
                data[i, j] = float(c)
            except ValueError:
                raise InputError(where, f"row {i + 1}, column {names[j]}: {c.strip()!r} is not a number") from None
    if len(data) == 0:
        raise InputError(where, "has a header but no points; add one row per point")
    return _reorder(data, names, variables, where)


def read_points(path: str, variables: list[str]) -> np.ndarray:
    """The deviation points in ``path`` as ``(N, n_vars)`` float64, columns in ``variables`` order."""
    where = f"POINTS {path}"
    fmt = _format(path, "POINTS")
    p = Path(path)
    if not p.is_file():
        raise InputError(where, "file not found; give a .csv, .npy or .h5 file of deviation points")
    note_input(p, "the POINTS file")
    if fmt == "csv":
        try:
            text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (Excel's UTF-8 CSV) is not part of the header
        except UnicodeDecodeError:
            raise InputError(where, "is not a text file; a .csv file must be UTF-8 text") from None
        a = _read_csv(text, variables, where)
    elif fmt == "npy":
        with p.open("rb") as fh:
            magic = fh.read(6)
        if magic != b"\x93NUMPY":  # numpy would take anything else for a pickle
            raise InputError(where, "is not a valid .npy file (no NumPy header); write it with numpy.save")
        _check_npy_size(p, where)
        try:
            raw = np.load(p, allow_pickle=False)
        except ValueError as exc:
            if "allow_pickle" in str(exc) or "Object arrays" in str(exc):
                raise InputError(where, "holds Python objects (a pickled array); save a float array with "
                                        "numpy.save") from None
            raise InputError(where, f"is not a valid .npy file ({' '.join(str(exc).split())}); write it with "
                                    "numpy.save") from None
        except (OSError, EOFError) as exc:
            raise InputError(where, f"is not a valid .npy file ({exc}); write it with numpy.save") from None
        a = _check_array(raw, variables, where)
    else:
        import h5py

        try:
            f = h5py.File(p, "r")
        except OSError:
            raise InputError(where, "is not an HDF5 file; write the points as dataset 'points'") from None
        with f:
            from ..hdf5_safety import check_read_size, check_self_contained

            check_self_contained(f, lambda text: text, lambda m: InputError(where, m))
            if "points" in f and f.get("points") is None:  # a soft link to nothing
                raise InputError(where, "/points is a link to nothing; store the points as a 2-D dataset /points, "
                                        f"shape (N, {len(variables)})")
            if "points" in f and not isinstance(f["points"], h5py.Dataset):
                raise InputError(where, "/points is a group, not a dataset; store the points as a 2-D dataset "
                                        f"/points, shape (N, {len(variables)})")
            if "points" not in f:
                raise InputError(where, f"has no dataset 'points' (it has: {', '.join(f) or 'nothing'}); store the "
                                        f"points as /points, shape (N, {len(variables)})")
            ds_points = f["points"]
            if ds_points.ndim == 2 and ds_points.shape[1] != len(variables):  # before reading (rows are the user's)
                raise InputError(f"{where}: /points", f"has {ds_points.shape[1]} columns, the map has "
                                                      f"{len(variables)} variables ({', '.join(variables)})")
            check_read_size(ds_points, lambda text: text, lambda m: InputError(f"{where}: /points", m), "it")
            try:
                raw = ds_points[()]
            except OSError as exc:  # a damaged chunk (a filter that fails) or an unreadable dataspace
                raise InputError(f"{where}: /points", f"cannot be read ({' '.join(str(exc).split())[:120]}); the "
                                                      "file is damaged: write it again") from None
            names = None
            if "variables" in f:
                ds = f.get("variables")
                if (not isinstance(ds, h5py.Dataset) or h5py.check_string_dtype(ds.dtype) is None or ds.ndim != 1
                        or (ds_points.ndim == 2 and ds.shape[0] != ds_points.shape[1])):  # checked before it is read
                    raise InputError(f"{where}: /variables", "must be a 1-D dataset of strings naming the columns of "
                                                             "/points, one per column")
                try:
                    names = [str(v) for v in ds.asstr()[()]]
                except (UnicodeDecodeError, OSError) as exc:
                    raise InputError(f"{where}: /variables", f"cannot be read as text ({type(exc).__name__}); write "
                                                             "the names as UTF-8 strings") from None
        a = np.asarray(raw)
        if a.dtype.kind in "fiu" and a.ndim == 2 and names is not None:
            if len(names) != a.shape[1]:
                raise InputError(f"{where}: /variables", f"names {len(names)} columns but /points has "
                                                         f"{a.shape[1]}")
            a = _reorder(np.asarray(a, dtype=np.float64), names, variables, where)
        a = _check_array(a, variables, f"{where}: /points")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        i, j = bad[0]
        raise InputError(where, f"row {i + 1}, variable {variables[j]}: {float(a[i, j])!r} is not finite ({len(bad)} such "
                                "value(s)); every deviation must be a finite number")
    return a


def evaluate_points(ett: EttMap, points: np.ndarray, where: str) -> np.ndarray:
    """The map at ``nominal_inputs + points``; a non-finite value is an error (exit 3)."""
    with np.errstate(all="ignore"):
        values = ett.evaluate(points)
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        i, j = bad[0]
        raise NonFiniteValues(f"{where}: the map gives {float(values[i, j])!r} for output {ett.outputs[j]} at row {i + 1} "
                              f"({len(bad)} non-finite value(s)); the deviations there are too large for the "
                              "polynomial (overflow): give points within the map's range")
    return values


def _csv_text(names: list[str], values: np.ndarray) -> str:
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerow(names)  # quoted where a name holds a comma, a quote or a newline
    for row in values:
        out.write(",".join(f"{v:.17g}" for v in row) + "\n")
    return out.getvalue()


def values_bytes(fmt: str, ett: EttMap, points: np.ndarray, values: np.ndarray) -> bytes:
    """The file ``ett eval`` writes, in format ``fmt``, as bytes."""
    if fmt == "csv":
        return _csv_text(list(ett.outputs), values).encode()
    if fmt == "npy":
        bio = io.BytesIO()
        np.save(bio, np.ascontiguousarray(values, dtype=np.float64), allow_pickle=False)
        return bio.getvalue()
    import h5py

    from ..version import derived_provenance

    bio = io.BytesIO()
    with h5py.File(bio, "w") as f:
        s = h5py.string_dtype()
        f.create_dataset("values", data=np.asarray(values, dtype=np.float64))
        f.create_dataset("outputs", data=np.array(list(ett.outputs), dtype=s))
        f.create_dataset("points", data=np.asarray(points, dtype=np.float64))
        f.create_dataset("variables", data=np.array(list(ett.variables), dtype=s))
        f.attrs["points_count"] = len(points)
        for key, value in derived_provenance(ett.attrs).items():
            f.attrs[key] = value
    return bio.getvalue()



def write_values(path: Path, data: bytes, force: bool) -> None:
    """Write ``data`` to ``path`` atomically (``force`` to overwrite)."""
    from ..atomic import write_bytes_atomic

    write_bytes_atomic(Path(path), data, force=force)
