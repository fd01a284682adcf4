"""Reading and writing ETT files (HDF5, format versions 1 and 2; spec: ``docs/ett-format.md``).

A single map is written as version 1 (its layout has not changed since, so an older ett reads
it); a piecewise map (``ett expand`` with a split tolerance, :class:`~ettcli.splitting.split.PiecewiseMap`)
is version 2, ``kind = "piecewise"``. Files of both versions read unchanged.

``path`` may be ``"-"``: writing then goes to stdout, reading comes from stdin, so that
``ett expand case.yaml -o - | ett propagate -`` works in a pipe.
"""

from __future__ import annotations

import io
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..jsonout import jsonable
from ..algebra.polynomial import basis
from ..atomic import atomic_path, note_input
from ..engine.ettmap import EttMap
from ..errors import FileFormatError
from .config import validate_uncertainty
from ..hdf5_safety import check_self_contained, check_shape

__all__ = ["FORMAT", "FORMAT_VERSION", "write_ett", "read_ett", "ett_bytes"]

FORMAT = "ett"
FORMAT_VERSION = 2  # what this ett writes, and the newest version it reads
PIECEWISE_VERSION = 2  # the version that introduced the piecewise kind
SINGLE_MAP_VERSION = 1  # single maps: the layout has not changed since version 1

_ROOT_ATTRS = ("case_name", "case_sha256", "created", "ettcli_version", "heyoka_version")


def _str_array(values):
    import h5py

    return np.array([str(v) for v in values], dtype=h5py.string_dtype())


def _write_header(f, m, version: int, kind: str) -> None:
    """What every kind shares: the root attributes, the names and the nominal values."""
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = version
    f.attrs["kind"] = kind
    f.attrs["order"] = int(m.order)
    for k in _ROOT_ATTRS:
        f.attrs[k] = str(m.attrs.get(k, ""))
    f.create_dataset("variables", data=_str_array(m.variables))
    f.create_dataset("outputs", data=_str_array(m.outputs))
    g = f.create_group("nominal")
    g.create_dataset("inputs", data=np.asarray(m.nominal_inputs, dtype=np.float64))
    g.create_dataset("outputs", data=np.asarray(m.nominal_outputs, dtype=np.float64))


def _write_metadata(f, attrs: dict) -> None:
    """``/metadata``: every attribute that is not a root attribute; dicts and lists as JSON; an
    attribute that was not computed (None, e.g. ``root_separation`` at order 1) is absent."""
    meta = f.create_group("metadata")
    for k, v in attrs.items():
        if k in _ROOT_ATTRS or k in ("boundary_solution", "_extra") or v is None:
            continue
        # valid JSON (docs/ett-format.md): inf and NaN as null, not json's Infinity (a split map's
        # tolerance for an output it does not check is inf; strict parsers refused the file)
        meta.attrs[k] = json.dumps(jsonable(v), allow_nan=False) if isinstance(v, (dict, list)) else v


def _splitting_attr(raw, n_out: int, where: str, rewrite: str) -> dict:
    """``/metadata`` ``splitting`` of a piecewise file: a JSON object whose ``tolerance_absolute``
    (what validate checks each output's error against) holds one number or null (an output not
    checked: inf) per output. Anything else was an internal error in propagate or validate (a
    review: a list there was an AttributeError, three tolerances for two outputs a broadcast
    error, one tolerance broadcast silently)."""
    sp = json.loads(raw) if isinstance(raw, str) else raw
    if not isinstance(sp, dict):
        raise FileFormatError(f"{where}: /metadata attribute splitting must be a JSON object, got "
                              f"{type(sp).__name__}; {rewrite}")
    tol = sp.get("tolerance_absolute")
    if tol is not None:
        ok = isinstance(tol, list) and len(tol) == n_out and all(
            t is None or (isinstance(t, (int, float)) and not isinstance(t, bool) and t > 0) for t in tol)
        if not ok:
            raise FileFormatError(f"{where}: /metadata splitting: tolerance_absolute must list one positive number "
                                  f"(or null: not checked) per output ({n_out}), got {str(tol)[:80]}; {rewrite}")
        sp["tolerance_absolute"] = [math.inf if t is None else float(t) for t in tol]
    return sp


def _read_uncertainty_and_attrs(f, where: str) -> tuple[dict | None, dict]:
    """What both kinds share on reading: ``/uncertainty`` (validated, or None) and the root and
    ``/metadata`` attributes as one dict (strings decoded)."""
    import h5py

    unc = None
    if "uncertainty" in f:
        ds = f["uncertainty"]
        if (not isinstance(ds, h5py.Dataset) or ds.shape != () or h5py.check_string_dtype(ds.dtype) is None
                or ds.dtype.itemsize > MAX_CASE_BYTES):  # before it is read: a 13 KB file declared 1.5 GB here
            raise FileFormatError(f"{where}: /uncertainty must be one JSON string (at most {MAX_CASE_BYTES} bytes)")
        raw = ds[()]
        unc = validate_uncertainty(json.loads(raw.decode() if isinstance(raw, bytes) else raw), f"{where}: /uncertainty")
    attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    for k, v in f["metadata"].attrs.items() if "metadata" in f else ():
        attrs[k] = v.decode() if isinstance(v, bytes) else v
    return unc, attrs


def _write(f, m: EttMap, extra: dict | None = None) -> None:
    import h5py

    # a single map keeps the version-1 layout, so it is written as version 1: an older ett reads it
    _write_header(f, m, SINGLE_MAP_VERSION, m.kind)
    f.create_dataset("exponents", data=m.exponents.astype(np.int32))
    f.create_dataset("coefficients", data=np.asarray(m.coefficients, dtype=np.float64))
    if m.uncertainty:
        doc = {k: v.model_dump(exclude_none=True) for k, v in m.uncertainty.items()}
        f.create_dataset("uncertainty", data=json.dumps(doc), dtype=h5py.string_dtype())
    bs = m.attrs.get("boundary_solution")
    if bs:
        g = f.create_group("boundary")
        g.create_dataset("outputs", data=_str_array(bs["outputs"]))
        g.create_dataset("coefficients", data=np.asarray(bs["coefficients"], dtype=np.float64))
    _write_metadata(f, m.attrs)
    for k, v in (extra or {}).items():
        f.create_dataset(k, data=v, dtype=h5py.string_dtype() if isinstance(v, str) else None)


def _write_piecewise(f, m, extra: dict | None = None) -> None:
    """Format version 2, ``kind = "piecewise"``: the boxes and their sub-maps (docs/ett-format.md)."""
    import h5py

    _write_header(f, m, PIECEWISE_VERSION, "piecewise")
    f.attrs["map_kind"] = m.kind
    f.create_dataset("exponents", data=m.basis.exponents.astype(np.int32))
    lat = f.create_group("latent")
    lat.attrs["k_sigma"] = float(m.k_sigma)
    lat.attrs["tail_mass"] = float(m.tail_mass)
    lat.create_dataset("labels", data=_str_array(m.latent_labels))
    lat.create_dataset("kinds", data=_str_array(m.latent_kinds))
    lat.create_dataset("A", data=np.asarray(m.A, dtype=np.float64).reshape(len(m.variables), len(m.latent_kinds)))
    lat.create_dataset("c", data=np.asarray(m.c, dtype=np.float64))
    bx = f.create_group("boxes")
    bs = m.boxes
    bx.attrs["count"] = len(bs)
    bx.create_dataset("labels", data=_str_array([b.label for b in bs]))
    bx.create_dataset("depth", data=np.array([b.depth for b in bs], dtype=np.int32))
    for name in ("lo", "hi"):
        bx.create_dataset(f"latent_{'low' if name == 'lo' else 'high'}", data=np.array([getattr(b, name) for b in bs]))
    bx.create_dataset("open_low", data=np.array([b.open_lo for b in bs], dtype=np.int8))
    bx.create_dataset("open_high", data=np.array([b.open_hi for b in bs], dtype=np.int8))
    lows, highs = m.input_bounds()
    bx.create_dataset("inputs_low", data=lows)
    bx.create_dataset("inputs_high", data=highs)
    bx.create_dataset("nominal_inputs", data=np.array([b.nominal_inputs for b in bs]))
    bx.create_dataset("nominal_outputs", data=np.array([b.coefficients[:, 0] for b in bs]))
    bx.create_dataset("coefficients", data=np.array([b.coefficients for b in bs]))
    bx.create_dataset("estimated_error", data=np.array([b.estimate for b in bs]))
    if m.uncertainty:
        doc = {k: v.model_dump(exclude_none=True) for k, v in m.uncertainty.items()}
        f.create_dataset("uncertainty", data=json.dumps(doc), dtype=h5py.string_dtype())
    _write_metadata(f, m.attrs)
    for k, v in (extra or {}).items():
        f.create_dataset(k, data=v, dtype=h5py.string_dtype() if isinstance(v, str) else None)


def ett_bytes(m: EttMap, extra: dict | None = None) -> bytes:
    import h5py

    bio = io.BytesIO()
    with h5py.File(bio, "w") as f:
        if getattr(m, "piecewise", False):
            _write_piecewise(f, m, extra)
        else:
            _write(f, m, extra)
    return bio.getvalue()


def _check_writable_map(m, path, force, extra) -> None:
    """Refuse, before anything is written, what would make a file that no reader accepts."""
    from ..errors import InputError, NonFiniteValues, fmt_value, require_flag, require_path

    if not isinstance(m, EttMap) and not getattr(m, "piecewise", False):
        raise InputError("m", f"got {fmt_value(m)} ({type(m).__name__}); give a map from ettcli.expand or "
                              "ettcli.read_ett")
    require_path(path, "path", "a file path (a str or a pathlib.Path), or '-' for stdout")
    require_flag(force, "force")
    if extra is not None:
        if not isinstance(extra, dict):
            raise InputError("extra", f"got {fmt_value(extra)}; give a mapping from dataset names to strings")
        for k, v in extra.items():
            if not isinstance(k, str) or not k or k.startswith("/") or not isinstance(v, str):
                raise InputError(f"extra[{k!r}]", f"got {fmt_value(v)}; give string datasets under relative names, "
                                                  "e.g. {'case/yaml': text}")
            if k.split("/")[0] in RESERVED_DATASETS:
                raise InputError(f"extra[{k!r}]", f"{k.split('/')[0]!r} is a dataset of the format itself "
                                                  f"({', '.join(sorted(RESERVED_DATASETS))}); name it otherwise")
    coeffs = [m.coefficients] if isinstance(m, EttMap) else [b.coefficients for b in m.boxes]
    for c in coeffs:
        bad = int(np.size(c) - np.count_nonzero(np.isfinite(c)))
        if bad:
            raise NonFiniteValues(f"{path}: the map holds {bad} non-finite coefficient(s); an ETT file holds "
                                  "finite ones (read_ett refuses others): nothing written")


#: the top-level names of formats 1 and 2 (docs/ett-format.md), which ``extra`` may not take
RESERVED_DATASETS = frozenset({"coefficients", "exponents", "variables", "outputs", "nominal", "uncertainty",
                               "metadata", "boundary", "latent", "boxes"})


def write_ett(m: EttMap, path: str | Path, force: bool = False, extra: dict | None = None, flag: str = "`force`") -> None:
    """Write ``m`` to ``path`` atomically, or to stdout for ``"-"``.

    Args:
        m: the map.
        path: the ETT (HDF5) file (``docs/ett-format.md``); ``"-"``: stdout.
        force: overwrite an existing file.
        extra: string datasets to add (e.g. ``{"case/yaml": text}`` for provenance).
        flag: how the error for an existing file names the option that overwrites.

    Returns:
        None; the file is complete or absent (never half-written).

    Example:
        >>> import ettcli, tempfile, os
        >>> pb = ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                          event={"time": 1.0}, variables=["x"], order=2)
        >>> path = os.path.join(tempfile.mkdtemp(), "x.h5")
        >>> ettcli.write_ett(ettcli.expand(pb), path)
        >>> ettcli.read_ett(path).order
        2
    """
    _check_writable_map(m, path, force, extra)
    try:
        data = ett_bytes(m, extra)
    except (ValueError, TypeError) as exc:  # h5py: an extra name that is not a valid or free HDF5 path
        from ..errors import InputError

        raise InputError("extra", f"cannot be written with the map ({exc}); give string datasets under distinct "
                                  "relative names, e.g. {'case/yaml': text}") from None
    try:  # the bytes read back as read_ett reads a file: nothing is written that it would refuse
        _read_source(io.BytesIO(data), str(path), getattr(m, "piecewise", False))
    except FileFormatError as exc:
        from ..errors import InputError

        raise InputError("m", f"this map would make a file that read_ett refuses ({exc}): nothing written") from None
    if str(path) == "-":
        from ..atomic import write_stdout

        write_stdout(data)
        return
    with atomic_path(Path(path), force=force, flag=flag) as tmp:
        tmp.write_bytes(data)


def _real(data, name: str, where: str) -> np.ndarray:
    """A dataset that must hold real numbers (float or integer dtype; not strings, booleans or complex)."""
    a = np.asarray(data)
    if a.dtype.kind not in "fiu":
        raise FileFormatError(f"{where}: {name} must hold real numbers, got dtype {a.dtype}; rewrite the file with "
                              "'ett expand'")
    return a.astype(np.float64)


#: the most names a dataset of names may hold (ett's maps have at most tens)
MAX_NAMES = 10_000
#: the longest fixed-length string dataset read from ``/case`` (a larger declared size is skipped)
MAX_CASE_BYTES = 16 * 2**20


def _names(ds, dataset: str, where: str, rewrite: str) -> list[str]:
    """A 1-D dataset of non-empty strings (shape and type checked before it is read)."""
    import h5py

    if not isinstance(ds, h5py.Dataset):
        raise FileFormatError(f"{where}: {dataset} is not a dataset; {rewrite}")
    if h5py.check_string_dtype(ds.dtype) is None:
        raise FileFormatError(f"{where}: {dataset} must hold strings, got dtype {ds.dtype}; {rewrite}")
    check_shape(ds, (None,), lambda text: f"{where}: {text} (a list of names); {rewrite}", FileFormatError, dataset)
    if ds.shape[0] > MAX_NAMES:
        raise FileFormatError(f"{where}: {dataset} declares {ds.shape[0]} names (at most {MAX_NAMES}); {rewrite}")
    names = [v.decode() if isinstance(v, bytes) else str(v) for v in ds[()]]
    if any(not n.strip() for n in names):
        raise FileFormatError(f"{where}: {dataset} holds an empty name; {rewrite}")
    import unicodedata

    from ..model.expressions import RESERVED_FOR_MAPS

    for n in names:  # expressions (nominal.<name>, `prob`) read names in this form: 'ｙ' would read y's
        folded = unicodedata.normalize("NFKC", n)
        if folded != n:
            raise FileFormatError(f"{where}: {dataset} holds {n!r}, which expressions read as {folded!r} (Unicode "
                                  f"NFKC); {rewrite}")
        if n in RESERVED_FOR_MAPS:
            raise FileFormatError(f"{where}: {dataset} holds {n!r}, which expressions read as the constant or "
                                  f"function of that name, not this column; {rewrite}")
    return names


def _case_group(f) -> dict:
    """``/case``'s scalar string datasets (``{"case/yaml": text}``). Anything else there - a
    group, an array, a number, a string declared larger than :data:`MAX_CASE_BYTES` - is an
    optional addition this reader does not know, and is skipped (docs/ett-format.md, *Versioning*)."""
    import h5py

    extra = {}
    g = f.get("case")
    if not isinstance(g, h5py.Group):
        return extra
    for k in g:
        ds = g.get(k)
        if not isinstance(ds, h5py.Dataset) or ds.shape != () or h5py.check_string_dtype(ds.dtype) is None:
            continue
        if ds.dtype.itemsize > MAX_CASE_BYTES:
            continue
        raw = ds[()]
        try:
            extra[f"case/{k}"] = raw.decode() if isinstance(raw, bytes) else str(raw)
        except UnicodeDecodeError:
            continue
    return extra


def _pinned_constant_rows(coeffs: np.ndarray, outputs: list[str], pinned: list[str], where: str, what: str) -> None:
    """A pinned output is constant on the event: its row's degree >= 1 coefficients are exactly 0
    (ett writes them so; a file that names an output pinned and varies it contradicts itself)."""
    for name in pinned:
        row = coeffs[..., outputs.index(name), 1:]
        if np.any(row != 0):
            raise FileFormatError(f"{where}: /metadata pinned_outputs names {name!r}, but {what} give it nonzero "
                                  "coefficients of degree >= 1 (a pinned output is constant on the event); fix or "
                                  "delete the attribute")


def _int_attr(attrs, name: str, where: str, default=None) -> int:
    """A root attribute that must be an integer (an int, or an integral float): else a FileFormatError."""
    if name not in attrs:
        if default is not None:
            return default
        raise FileFormatError(f"{where}: malformed ETT file (missing root attribute {name!r}); rewrite it with "
                              "'ett expand'")
    v = attrs[name]
    v = v.item() if isinstance(v, np.generic) else v
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer, float, np.floating)) or \
            not np.isfinite(v) or float(v) != int(v):
        raise FileFormatError(f"{where}: root attribute {name} = {v!r} is not an integer; rewrite the file with "
                              "'ett expand'")
    return int(v)


def read_ett(path: str | Path, where: str | None = None, piecewise: bool = False) -> EttMap:
    """Read an ETT file (``"-"``: from stdin).

    A piecewise (version 2) file is returned as a :class:`~ettcli.splitting.split.PiecewiseMap` when
    ``piecewise`` is true; otherwise it is refused with a message saying which commands read it.

    Args:
        path: the file written by :func:`write_ett` or ``ett expand``.
        where: how errors name it (default: the path).
        piecewise: accept a piecewise (version 2) map.

    Returns:
        The :class:`~ettcli.EttMap`, with its uncertainty and provenance attributes (a
        ``PiecewiseMap`` for a piecewise file read with ``piecewise=True``).

    Raises:
        FileFormatError: not an ETT file, or of an unsupported format version.

    Example:
        >>> import ettcli
        >>> ettcli.read_ett("tests/data/ett_format_v1.h5").kind
        'event'
    """
    import h5py

    from ..errors import require_flag, require_path

    require_path(path, "path", "an ETT file's path (a str or a pathlib.Path), or '-' for stdin")
    piecewise = require_flag(piecewise, "piecewise")
    where = where or str(path)
    if str(path) == "-":
        data = sys.stdin.buffer.read()
        if not data:
            raise FileFormatError(f"{where}: stdin is empty; pipe an ETT file, e.g. 'ett expand case.yaml -o - | ...'")
        src = io.BytesIO(data)
    else:
        p = Path(path)
        if p.is_dir():
            raise FileFormatError(f"{where}: is a directory; give an ETT file written by 'ett expand'")
        if not p.is_file():
            raise FileFormatError(f"{where}: file not found; give an ETT file written by 'ett expand'")
        note_input(p, "the ETT file")
        src = p
    try:
        return _read_source(src, where, piecewise)
    except OSError as exc:  # the file opened: a damaged chunk (a failing filter) or header, read as data
        raise FileFormatError(f"{where}: cannot be read ({' '.join(str(exc).split())[:150]}); the file is damaged: "
                              "expand the case again") from None


def _read_source(src, where: str, piecewise: bool):
    """The map in ``src`` (a path or a file object), every check of :func:`read_ett` applied."""
    import h5py

    try:
        f = h5py.File(src, "r")
    except OSError:
        raise FileFormatError(f"{where}: not an HDF5 file; give an ETT file written by 'ett expand'") from None
    with f:
        check_self_contained(f, lambda text: f"{where}: {text}", FileFormatError)
        fmt = f.attrs.get("format")
        if not isinstance(fmt, str) or fmt != FORMAT:  # (an array attribute compares elementwise)
            raise FileFormatError(f"{where}: not an ETT file (root attribute format = {fmt!r}, expected 'ett'); "
                                  "give a file written by 'ett expand'")
        version = _int_attr(f.attrs, "format_version", where)
        if version > FORMAT_VERSION:
            raise FileFormatError(f"{where}: ETT format version {version} is newer than this ett reads "
                                  f"({FORMAT_VERSION}); upgrade ettcli")
        if version < 1:
            raise FileFormatError(f"{where}: invalid format_version {version}")
        if str(f.attrs.get("kind", "")) == "piecewise":
            if version < PIECEWISE_VERSION:
                raise FileFormatError(f"{where}: kind 'piecewise' in a version-{version} file (it needs version "
                                      f"{PIECEWISE_VERSION}); rewrite it with 'ett expand `split`'")
            if not piecewise:
                raise FileFormatError(f"{where}: a piecewise map (format version 2, written by 'ett expand `split`'); "
                                      "this command reads single maps only: use 'ett propagate' on it, or expand "
                                      "the case without `split`")
            return _read_piecewise(f, where)
        rewrite = "rewrite the file with 'ett expand'"
        try:
            variables = _names(f["variables"], "/variables", where, rewrite)
            outputs = _names(f["outputs"], "/outputs", where, rewrite)
            order = _int_attr(f.attrs, "order", where)
            if not 1 <= order <= MAX_ORDER:
                raise FileFormatError(f"{where}: root attribute order = {order} is not an expansion order "
                                      f"(1..{MAX_ORDER}); {rewrite}")
            _check_names(variables, "/variables", where)
            _check_names(outputs, "/outputs", where)
            # every dataset's shape before anything is read (a declared 20,000 x 20,000 dataset reads 3 GB)
            n_terms = _n_terms(len(variables), order, where)
            shape_error = lambda text: f"{where}: {text}; {rewrite}"  # noqa: E731
            check_shape(f["exponents"], (n_terms, len(variables)), shape_error, FileFormatError)
            check_shape(f["coefficients"], (len(outputs), n_terms), shape_error, FileFormatError)
            check_shape(f["nominal/inputs"], (len(variables),), shape_error, FileFormatError)
            check_shape(f["nominal/outputs"], (len(outputs),), shape_error, FileFormatError)
            bnames = None
            if "boundary" in f:
                bnames = _names(f["boundary/outputs"], "/boundary/outputs", where, rewrite)
                _check_names(bnames, "/boundary/outputs", where)
                check_shape(f["boundary/coefficients"], (len(bnames), n_terms), shape_error, FileFormatError)
            exps = _integers(f["exponents"][()], "/exponents", where, rewrite)
            coeffs = _real(f["coefficients"][()], "/coefficients", where)
            nin = _real(f["nominal/inputs"][()], "/nominal/inputs", where)
            nout = _real(f["nominal/outputs"][()], "/nominal/outputs", where)
            kind = str(f.attrs["kind"])
            unc, attrs = _read_uncertainty_and_attrs(f, where)
            attrs["_extra"] = _case_group(f)
            if "pinned_outputs" in attrs:
                attrs["pinned_outputs"] = _pinned_attr(attrs["pinned_outputs"], outputs, where)
            if bnames is not None:
                attrs["boundary_solution"] = {
                    "outputs": bnames, "coefficients": _real(f["boundary/coefficients"][()], "/boundary/coefficients",
                                                             where)}
        except KeyError as exc:
            raise FileFormatError(f"{where}: malformed ETT file (missing {exc}); rewrite it with 'ett expand'") from None
        except (ValueError, TypeError, AttributeError, UnicodeDecodeError, RecursionError) as exc:  # wrong type
            raise FileFormatError(f"{where}: malformed ETT file ({type(exc).__name__}: {' '.join(str(exc).split())}); "
                                  "rewrite it with 'ett expand'") from None
    b = basis(len(variables), order)
    if exps.shape != b.exponents.shape or not np.array_equal(exps, b.exponents):
        # a writer may order terms differently (the shape was checked before reading): reorder to ett's graded order
        _check_exponents(exps, order, where)
        idx = b.index(exps)
        reordered = np.zeros_like(coeffs)
        reordered[:, idx] = coeffs
        coeffs = reordered
        if "boundary_solution" in attrs:  # "the same variables and exponents as /coefficients"
            bc = attrs["boundary_solution"]["coefficients"]
            reordered = np.zeros_like(bc)
            reordered[:, idx] = bc
            attrs["boundary_solution"]["coefficients"] = reordered
    if kind not in ("event", "time"):
        raise FileFormatError(f"{where}: kind {kind!r} is neither 'event' nor 'time'")
    _check_finite(coeffs, "/coefficients", where, outputs, b)
    _check_finite(nin[None, :], "/nominal/inputs", where, None, None, variables)
    _check_finite(nout[None, :], "/nominal/outputs", where, None, None, outputs)
    if "boundary_solution" in attrs:
        bs = attrs["boundary_solution"]
        _check_finite(bs["coefficients"], "/boundary/coefficients", where, bs["outputs"], b)
    if "pinned_outputs" in attrs:
        _pinned_constant_rows(coeffs, outputs, attrs["pinned_outputs"], where, "/coefficients")
    # the spec: /nominal/outputs equals coefficients[:, 0]. Both are read (nominal.<output>, `at`
    # and the nominal column use the first, moments the second): a file where they differ gave
    # P[y < nominal.y] = 1 for a true 0.47 (a review's hand-written file). ett writes them equal
    # bit for bit; another writer's rounding is allowed 1e-12 of the value
    c0 = coeffs[:, 0]
    off = np.flatnonzero(np.abs(nout - c0) > 1e-12 * np.maximum(np.abs(c0), np.abs(nout)))
    if off.size:
        i = int(off[0])
        raise FileFormatError(f"{where}: /nominal/outputs[{i}] ({outputs[i]}) is {float(nout[i])!r} but the constant "
                              f"coefficient of that output is {float(c0[i])!r}; the format requires them equal (the map's "
                              "value at zero deviation): rewrite the file with 'ett expand' or fix its writer")
    return EttMap(kind, order, variables, outputs, nin, nout, coeffs, unc, attrs)


def _check_exponents(exps: np.ndarray, order: int, where: str) -> None:
    """Exponent rows (of a file whose terms are not in ett's order) must be distinct monomials
    of degree <= ``order``: a repeated row would leave another term out of the map silently."""
    bad = np.flatnonzero((exps < 0).any(axis=1) | (exps.sum(axis=1) > order))
    if bad.size:
        r = int(bad[0])
        raise FileFormatError(f"{where}: /exponents row {r} is {exps[r].tolist()}, not a monomial of degree 0..{order} "
                              "(negative or above the file's order); rewrite the file with 'ett expand'")
    _, first, counts = np.unique(exps, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        row = exps[first[np.flatnonzero(counts > 1)[0]]]
        rows = np.flatnonzero((exps == row).all(axis=1)).tolist()
        raise FileFormatError(f"{where}: /exponents rows {rows} are the same monomial {row.tolist()}; each monomial "
                              "must appear once (duplicate rows would leave terms out of the map); rewrite the file "
                              "with 'ett expand'")


def _check_finite(values: np.ndarray, dataset: str, where: str, rows=None, b=None, cols=None) -> None:
    """Refuse NaN/inf in a dataset: name the first bad entry (output and monomial, or variable)."""
    bad = np.argwhere(~np.isfinite(values))
    if not bad.size:
        return
    i, j = (int(v) for v in bad[0])
    if rows is not None:
        at = f"output {rows[i]!r}, term {j} (exponents {b.exponents[j].tolist()})"
    else:
        at = f"entry {j} ({cols[j]!r})" if cols is not None and j < len(cols) else f"entry {j}"
    raise FileFormatError(f"{where}: {dataset} holds {len(bad)} non-finite value(s), the first {values[i, j]!r} at "
                          f"{at}; ett computes nothing from NaN or inf: rewrite the file with 'ett expand'")


def _pinned_attr(raw, outputs: list[str], where: str) -> list[str]:
    """``/metadata`` ``pinned_outputs``: a JSON list of output names (see docs/ett-format.md)."""
    try:
        names = json.loads(raw) if isinstance(raw, str) else raw
    except json.JSONDecodeError:
        names = None
    if not isinstance(names, list) or not all(isinstance(n, str) and n in outputs for n in names):
        raise FileFormatError(f"{where}: /metadata attribute pinned_outputs is {str(raw)[:80]!r}, expected a JSON "
                              f"list of output names ({', '.join(outputs)}); fix or delete the attribute")
    return names


#: the highest order a file may declare (ett's engines reach ~12 in practice; the bound keeps a
#: file from asking for bases of absurd size before MAX_TERMS is even computed)
MAX_ORDER = 32
#: the most terms an ETT file may declare (10^7: 80 MB per output at float64; ett's own maps
#: have at most C(8 + 12, 12) = 125,970)
MAX_TERMS = 10**7


def _n_terms(n_vars: int, order: int, where: str) -> int:
    """C(n_vars + order, order), refused above :data:`MAX_TERMS` (before any basis is built)."""
    import math

    n = math.comb(n_vars + order, order)
    if n > MAX_TERMS:
        raise FileFormatError(f"{where}: {n_vars} variables at order {order} would be {n:.3g} terms (more than "
                              f"{MAX_TERMS:.0e}); not an ETT file ett writes: rewrite it with 'ett expand'")
    return n


def _check_names(names: list[str], dataset: str, where: str) -> None:
    """Variable and output names are unique (an expression naming a repeated output would read
    one of its columns silently)."""
    seen = set()
    for n in names:
        if n in seen:
            raise FileFormatError(f"{where}: {dataset} names {n!r} twice; each name must be unique: rewrite the "
                                  "file with 'ett expand'")
        seen.add(n)


def _check_tiling(lo: np.ndarray, hi: np.ndarray, where: str, rewrite: str) -> None:
    """The boxes (latent ``[lo, hi]``, (nb, q)) tile their hull: each is non-empty, no two
    overlap, and their volumes add up to the hull's - so every point is in exactly one box
    (boundaries aside). A file whose boxes overlap gave moments summed twice over the overlap."""
    if np.any(hi <= lo):
        i = int(np.flatnonzero(np.any(hi <= lo, axis=1))[0])
        raise FileFormatError(f"{where}: box {i} is empty (latent_high <= latent_low); {rewrite}")
    g_lo, g_hi = lo.min(axis=0), hi.max(axis=0)
    scale = g_hi - g_lo
    u_lo, u_hi = (lo - g_lo) / scale, (hi - g_lo) / scale  # the hull as the unit cube
    tol = 1e-12
    for i in range(len(lo) - 1):  # pairwise, vectorised over the later boxes
        inner = np.minimum(u_hi[i], u_hi[i + 1:]) - np.maximum(u_lo[i], u_lo[i + 1:])
        overlap = np.all(inner > tol, axis=1)
        if overlap.any():
            j = i + 1 + int(np.flatnonzero(overlap)[0])
            raise FileFormatError(f"{where}: boxes {i} and {j} overlap (every point must lie in one box); {rewrite}")
    covered = float(np.prod(u_hi - u_lo, axis=1).sum())
    if abs(covered - 1.0) > 1e-9:
        raise FileFormatError(f"{where}: the boxes cover {covered:.12g} of their hull, not all of it (a gap); {rewrite}")


def _integers(data, name: str, where: str, rewrite: str) -> np.ndarray:
    """A dataset of integers as int64 (integer dtype, or floats that are exact integers)."""
    a = np.asarray(data)
    if a.dtype.kind not in "iu" and not (a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a))):
        raise FileFormatError(f"{where}: {name} must hold integers, got dtype {a.dtype} with non-integral or "
                              f"non-finite entries; {rewrite}")
    return a.astype(np.int64)


def _flags(data, name: str, where: str) -> np.ndarray:
    """A dataset of 0/1 flags (int8 as ett writes them, or booleans)."""
    a = np.asarray(data)
    if a.dtype.kind not in "iub" or not np.all((a == 0) | (a == 1)):
        raise FileFormatError(f"{where}: {name} must hold 0 or 1, got dtype {a.dtype}"
                              + (f" with values {np.unique(a)[:5].tolist()}" if a.dtype.kind in "iuf" else "")
                              + "; rewrite the file with 'ett expand `split`'")
    return a.astype(bool)


def _check_open_ends(lo, hi, olo, ohi, kinds: list[str], where: str, rewrite: str) -> None:
    """Open ends extend the outermost boxes of a normal latent to -inf / +inf: a box may be open
    only along a normal latent and only at the hull's own bound there (an inner box open at its
    side would overlap the tail box: the tail probability counted twice), and every box at that
    bound must be open (else a sample in the tail lies in no box)."""
    normal = np.array([k == "normal" for k in kinds])
    for flags, bound, hull, side in ((olo, lo, lo.min(axis=0), "low"), (ohi, hi, hi.max(axis=0), "high")):
        at_hull = bound == hull[None, :]
        bad = flags & ~(at_hull & normal[None, :])
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise FileFormatError(f"{where}: box {i} is open_{side} along latent {j} ({kinds[j]}) but not at the "
                                  f"boxes' outer {side} bound of a normal latent; {rewrite}")
        missing = at_hull & normal[None, :] & ~flags
        if missing.any():
            i, j = (int(v) for v in np.argwhere(missing)[0])
            raise FileFormatError(f"{where}: box {i} lies at the outer {side} bound of normal latent {j} but is not "
                                  f"open_{side} there (the tail beyond it would lie in no box); {rewrite}")


def _read_piecewise(f, where: str):
    """The :class:`~ettcli.splitting.split.PiecewiseMap` of an open version-2 piecewise file."""
    from ..splitting.piecewise import Box, PiecewiseMap

    rewrite = "rewrite the file with 'ett expand `split`'"
    try:
        variables = _names(f["variables"], "/variables", where, rewrite)
        outputs = _names(f["outputs"], "/outputs", where, rewrite)
        _check_names(variables, "/variables", where)
        _check_names(outputs, "/outputs", where)
        order = _int_attr(f.attrs, "order", where)
        if not 1 <= order <= MAX_ORDER:
            raise FileFormatError(f"{where}: root attribute order = {order} is not an expansion order "
                                  f"(1..{MAX_ORDER}); {rewrite}")
        n_terms = _n_terms(len(variables), order, where)
        kind = str(f.attrs["map_kind"])
        lat = f["latent"]
        labels = _names(lat["labels"], "/latent/labels", where, rewrite)
        kinds = _names(lat["kinds"], "/latent/kinds", where, rewrite)
        bx = f["boxes"]
        blabels = _names(bx["labels"], "/boxes/labels", where, rewrite)
        nb, q, nv, no = len(blabels), len(kinds), len(variables), len(outputs)
        # every dataset's shape before it is read (a declared 20,000 x 20,000 dataset reads 3 GB)
        shape_error = lambda text: f"{where}: {text}; {rewrite}"  # noqa: E731
        for ds, shape in ((f["exponents"], (n_terms, nv)), (lat["A"], (nv, q)), (lat["c"], (nv,)),
                          (lat["labels"], (q,)), (bx["depth"], (nb,)), (bx["latent_low"], (nb, q)),
                          (bx["latent_high"], (nb, q)), (bx["open_low"], (nb, q)), (bx["open_high"], (nb, q)),
                          (bx["nominal_inputs"], (nb, nv)), (bx["coefficients"], (nb, no, n_terms)),
                          (bx["estimated_error"], (nb, no)), (f["nominal/inputs"], (nv,)),
                          (f["nominal/outputs"], (no,))):
            check_shape(ds, shape, shape_error, FileFormatError)
        exps = _integers(f["exponents"][()], "/exponents", where, rewrite)
        A = _real(lat["A"][()], "/latent/A", where)
        c = _real(lat["c"][()], "/latent/c", where)
        k_sigma = float(lat.attrs["k_sigma"])
        depth = _integers(bx["depth"][()], "/boxes/depth", where, rewrite)
        lo, hi = _real(bx["latent_low"][()], "/boxes/latent_low", where), _real(bx["latent_high"][()],
                                                                                "/boxes/latent_high", where)
        olo, ohi = _flags(bx["open_low"][()], "/boxes/open_low", where), _flags(bx["open_high"][()],
                                                                                 "/boxes/open_high", where)
        nin_b = _real(bx["nominal_inputs"][()], "/boxes/nominal_inputs", where)
        coeffs = _real(bx["coefficients"][()], "/boxes/coefficients", where)
        est = _real(bx["estimated_error"][()], "/boxes/estimated_error", where)
        nin = _real(f["nominal/inputs"][()], "/nominal/inputs", where)
        nout = _real(f["nominal/outputs"][()], "/nominal/outputs", where)
        unc, attrs = _read_uncertainty_and_attrs(f, where)
        if "splitting" in attrs:
            attrs["splitting"] = _splitting_attr(attrs["splitting"], len(outputs), where, rewrite)
        if "pinned_outputs" in attrs:
            attrs["pinned_outputs"] = _pinned_attr(attrs["pinned_outputs"], outputs, where)
        attrs["_extra"] = _case_group(f)
    except (KeyError, json.JSONDecodeError, ValueError, TypeError, AttributeError, OverflowError,
            UnicodeDecodeError, RecursionError) as exc:
        raise FileFormatError(f"{where}: malformed piecewise ETT file ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:200]}); {rewrite}") from None
    b = basis(nv, order)
    if not np.array_equal(exps, b.exponents):
        raise FileFormatError(f"{where}: /exponents of a piecewise file must be in ett's graded order; {rewrite}")
    if kind not in ("event", "time") or any(k not in ("normal", "uniform") for k in kinds):
        raise FileFormatError(f"{where}: map_kind {kind!r} or latent kinds {kinds} not understood; {rewrite}")
    for name, arr in (("/boxes/coefficients", coeffs), ("/boxes/nominal_inputs", nin_b), ("/latent/A", A),
                      ("/latent/c", c), ("/nominal/inputs", nin), ("/nominal/outputs", nout),
                      ("/boxes/latent_low", lo), ("/boxes/latent_high", hi)):
        if not np.all(np.isfinite(arr)):
            raise FileFormatError(f"{where}: {name} holds non-finite values; ett computes nothing from NaN or inf: "
                                  f"{rewrite}")
    if not (np.isfinite(k_sigma) and k_sigma > 0):
        raise FileFormatError(f"{where}: /latent attribute k_sigma = {k_sigma!r}, expected a positive number; {rewrite}")
    if nb == 0 or np.any(depth < 0) or np.any(est < 0) or np.any(np.isnan(est)):
        raise FileFormatError(f"{where}: /boxes: no box, a negative depth or an invalid estimated_error; {rewrite}")
    _check_tiling(lo, hi, where, rewrite)
    _check_open_ends(lo, hi, olo, ohi, kinds, where, rewrite)
    if "pinned_outputs" in attrs:
        _pinned_constant_rows(coeffs, outputs, attrs["pinned_outputs"], where, "/boxes/coefficients")
    boxes = [Box(lo[i].astype(np.float64), hi[i].astype(np.float64), int(depth[i]), blabels[i], olo[i], ohi[i],
                 nin_b[i], coeffs[i], est[i]) for i in range(nb)]
    return PiecewiseMap(kind, order, variables, outputs, nin, nout, labels, kinds, A, c, k_sigma, boxes, unc, attrs)
