"""Gravity fields that a case names with a ``gravity:`` block (docs/case-format.md).

``kind: mascons`` reads point masses from a CSV file (a header row, then the columns x, y,
z, GM in the case's units) and defines, for the field point given by ``position`` (three
expressions, usually the position states), the names listed in ``acceleration`` (the three
components of g = grad U) and optionally ``potential`` (U = sum_k GM_k / |r - r_k| > 0).
The frame's terms (rotation) are written in the case's dynamics, not here.

**The expressions, and why not heyoka's ``model.mascon``.** With ``d_k = p - r_k`` (the field
point ``p`` relative to mascon ``k``), ``P_k = |d_k|^-3`` and mass-centred coordinates
(``p' = p - c``, ``r'_k = r_k - c``, ``c`` the mascons' centre of mass):

    g = sum_k GM_k (r_k - p) P_k = sum_k (GM_k r'_k) P_k - p' sum_k GM_k P_k

which is the same sum, regrouped: per mascon one sum of squares and one power are the only
operations between two series; the products by ``GM_k r'_k`` are products by numbers, and
``p'`` multiplies one sum. In a Taylor integrator (and the directional jets) a product of two
series costs ``O(p^2)`` at order ``p`` and a product by a number ``O(p)``: heyoka's
``model.mascon`` form, ``GM_k (r_k - p) P_k`` component by component, has three more series
products per mascon. The regrouping's rounding is that of the larger terms: about
``max_k |r'_k| / |d_k|`` times a few ulps of ``|g|``. Measured against a long-double sum (a
review's protocol, the worst point confirmed with mpmath) at 20,000 points 1.5-5 km from the
centre and at least 150 m from every mascon: at most 185 ulps of the largest component
(3.9e-14) for the comet case's 262 mascons (185 at 150-200 m from a mascon, 45 at 200-300 m,
7 beyond 500 m) and 21 for its 2,973, where heyoka's form has a few; the median is 0.6 ulp.
The bound scales with the body: the same field scaled 20x (a 50 km body) reached 932 ulps
(2.1e-13) at 150-200 m. That is far below any mascon model's own error (~1e-3 on the comet,
case README); tests/test_mascon_closed_forms.py holds the 262-mascon field to 1e-13.

:func:`mascon_hessian_product` gives ``psi^T dg/dp`` (the gravity-gradient tensor, which is
symmetric, times a vector of expressions) in closed form, for Pontryagin's costate equations
(:mod:`ettcli.generators.bgoe`): with ``Q_k = |d_k|^-5`` and ``a_k = psi . (r_k - p)``,

    psi^T dg/dp = -psi sum_k GM_k P_k + 3 [sum_k (GM_k r'_k) a_k Q_k - p' sum_k GM_k a_k Q_k]

(from ``dg/dp = sum_k GM_k (3 Q_k (r_k - p)(r_k - p)^T - P_k I)``): one more power and one
series product per mascon. Symbolic differentiation of heyoka's form gives ~13 series
products per mascon instead: the comet case's 262-mascon BGOE system had 18 operations between
two series per mascon (sums of squares and powers included) and has 4 (its Taylor
decomposition: 789 powers and sums of squares and 3,963 products before, 789 and 300 now).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import note_input
from ..errors import InputError

__all__ = ["load_mascons", "mascon_expressions", "mascon_hessian_product"]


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


def _terms(positions: np.ndarray, GMs: np.ndarray, point):
    """The shared pieces: ``(GM_k, r'_k, |d_k|^2, p', sum_k GM_k P_k)`` (see the module docstring)."""
    import heyoka as hy

    pos = np.asarray(positions, dtype=np.float64)
    gm = np.asarray(GMs, dtype=np.float64)
    c = (gm[:, None] * pos).sum(axis=0) / gm.sum()
    rel = pos - c
    p = [hy.expression(e) if not isinstance(e, hy.expression) else e for e in point]
    pc = [p[i] - float(c[i]) for i in range(3)]
    # d_k from the *original* coordinates: p - r_k is exact to one rounding of each term
    rho2 = [hy.sum([(p[i] - float(r[i])) ** 2 for i in range(3)]) for r in pos]
    S = hy.sum([float(m) * r2 ** -1.5 for m, r2 in zip(gm, rho2)])  # sum_k GM_k P_k
    return gm, rel, rho2, pc, S


def mascon_expressions(positions: np.ndarray, GMs: np.ndarray, point) -> tuple[list, object]:
    """heyoka expressions ``([gx, gy, gz], U)`` of point masses at the field point ``point``
    (three heyoka expressions): g = sum_k GM_k (r_k - p) / |r_k - p|^3, U = sum_k GM_k / |r_k - p|,
    regrouped as the module docstring says."""
    import heyoka as hy

    gm, rel, rho2, pc, S = _terms(positions, GMs, point)
    g = [hy.sum([float(m * r[i]) * r2 ** -1.5 for m, r, r2 in zip(gm, rel, rho2)]) - pc[i] * S for i in range(3)]
    U = hy.sum([float(m) * r2 ** -0.5 for m, r2 in zip(gm, rho2)])
    return g, U


def mascon_hessian_product(positions: np.ndarray, GMs: np.ndarray, point, psi) -> list:
    """``psi^T dg/dp`` (three heyoka expressions) for the field of :func:`mascon_expressions`
    at ``point``, ``psi`` three expressions: the closed form of the module docstring."""
    import heyoka as hy

    gm, rel, rho2, pc, S = _terms(positions, GMs, point)
    psi_p = hy.sum([psi[i] * pc[i] for i in range(3)])  # psi . p'
    aQ = [(hy.sum([float(r[i]) * psi[i] for i in range(3)]) - psi_p) * r2 ** -2.5 for r, r2 in zip(rel, rho2)]
    T = hy.sum([float(m) * q for m, q in zip(gm, aQ)])
    return [-psi[i] * S + 3.0 * (hy.sum([float(m * r[i]) * q for m, r, q in zip(gm, rel, aQ)]) - pc[i] * T)
            for i in range(3)]
