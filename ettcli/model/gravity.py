"""Gravity fields that a case names with a ``gravity:`` block (docs/case-format.md).

``kind: mascons`` reads point masses from a CSV file (a header row, then the columns x, y,
z, GM in the case's units) and defines, for the field point given by ``position`` (three
expressions, usually the position states), the names listed in ``acceleration`` (the three
components of g = grad U) and optionally ``potential`` (U = sum_k GM_k / |r - r_k| > 0).
The expressions are heyoka's ``model.mascon`` (with no rotation: the frame's terms are
written in the case's dynamics), so they are exactly the sums a mascon model integrates.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import note_input
from ..errors import InputError

__all__ = ["load_mascons", "mascon_expressions"]


def load_mascons(path: Path, where: str) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (N, 3), GM (N,))`` from a mascon CSV; InputError naming ``where`` if the
    file is missing, not 4 numeric columns, not finite or has a non-positive GM."""
    if not Path(path).is_file():
        raise InputError(where, f"file not found: {str(path)!r}; give a CSV with a header row and columns x, y, z, GM "
                                "(cases/comet_67p/make_mascons.py writes one)")
    note_input(path, f"the mascon file of {where}")
    import warnings

    with open(path, encoding="utf-8", errors="replace") as fh:
        first = fh.readline().strip()
    try:
        [float(v) for v in first.split(",")]
        numeric = bool(first)
    except ValueError:
        numeric = False
    if numeric:  # the header row is skipped: a file without one lost its first mascon silently (a review)
        raise InputError(where, f"{str(path)!r}: the first row {first[:60]!r} is numbers, not the header row; add a "
                                "header row 'x,y,z,GM' above the mascons")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # an empty file: reported below
            data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise InputError(where, f"{str(path)!r} is not a numeric CSV ({exc}); write a header row, then rows x, y, z, GM")
    if data.size == 0 or data.shape[1] != 4:
        raise InputError(where, f"{str(path)!r} has {data.shape[1] if data.size else 0} columns and {len(data) if data.size else 0} rows; need rows of 4 "
                                "columns x, y, z, GM")
    if not np.all(np.isfinite(data)):
        row = int(np.argwhere(~np.isfinite(data))[0, 0])
        raise InputError(where, f"{str(path)!r} row {row + 2} holds a non-finite value {data[row].tolist()}; fix the file")
    if np.any(data[:, 3] <= 0):
        row = int(np.argmax(data[:, 3] <= 0))
        raise InputError(where, f"{str(path)!r} row {row + 2} has GM = {float(data[row, 3])!r}; every mascon's GM must be > 0")
    return data[:, :3].copy(), data[:, 3].copy()


def mascon_expressions(positions: np.ndarray, GMs: np.ndarray, point) -> tuple[list, object]:
    """heyoka expressions ``([gx, gy, gz], U)`` of point masses at the field point ``point``
    (three heyoka expressions): g = sum_k GM_k (r_k - r) / |r_k - r|^3, U = sum_k GM_k / |r - r_k|."""
    import heyoka as hy

    x, y, z = hy.make_vars("x", "y", "z")
    kw = dict(Gconst=1.0, masses=[float(m) for m in GMs], positions=np.asarray(positions, dtype=np.float64),
              omega=[0.0, 0.0, 0.0])
    rhs = dict((str(v), r) for v, r in hy.model.mascon(**kw))
    sub = {"x": point[0], "y": point[1], "z": point[2]}
    g = [hy.subs(rhs[k], sub) for k in ("vx", "vy", "vz")]
    U = -hy.subs(hy.model.mascon_potential(**kw), sub)
    return g, U
