"""How far can the truncated map be trusted over the given uncertainty?

For each output, the root-mean-square size of each homogeneous order of the map over the
input distribution, ``r_j = sqrt(E[P_j(d)^2])``, is exact (:func:`~ettcli.uncertainty.moments.homogeneous_rms`).
If the Taylor series converges over the uncertainty region its terms shrink roughly
geometrically, ``r_j ~ r_1 rho^(j-1)``. ett estimates the rate ``rho`` conservatively, as the
largest of ``(r_k / r_j)^(1/(k-j))`` over the lower orders ``j`` with ``r_j > 0``, and
predicts the first neglected order:

    truncation_rms  ~  r_k * rho.

Meaning: an estimate of the RMS error of the order-``k`` map against the true event map
over the uncertainty. Reported relative to the output's standard deviation; ``rho >= 1``
means the terms do not decrease: the series is not converging over this uncertainty and the
map must not be trusted (shrink the uncertainty, raise the order, or move the nominal).

Limits: it is a ratio test on a handful of terms, not a bound. It cannot see a singularity
that shows only at orders above ``k`` (a nearly grazing event, a sharp feature of a network
outside the sampled region), and it is blind where an output depends on the inputs only
through orders above ``k``. ``ett validate`` prints it beside the measured error so the two
can be compared case by case. ``docs/trust.md`` says how to read it, how accurate it was on the
shipped cases and when it fails, with examples.
"""

from __future__ import annotations

import numpy as np

from ..algebra.polynomial import Basis
from .distributions import InputModel
from .moments import homogeneous_rms


def trust_estimate(coeffs: np.ndarray, b: Basis, model: InputModel, std: np.ndarray) -> dict:
    r = homogeneous_rms(coeffs, b, model)  # (n_out, k+1)
    k = b.order
    n_out = r.shape[0]
    rate = np.full(n_out, np.nan)
    est = np.full(n_out, np.nan)
    for o in range(n_out):
        rk = r[o, k]
        cands = [(rk / r[o, j]) ** (1.0 / (k - j)) for j in range(1, k) if r[o, j] > 0]
        if rk == 0.0:
            rate[o], est[o] = 0.0, 0.0
        elif cands:
            rate[o] = max(cands)
            est[o] = rk * rate[o]
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(std > 0, est / std, np.nan)
    return {
        "order_rms": r[:, 1:].tolist(),
        "rate": rate.tolist(),
        "estimated_truncation_rms": est.tolist(),
        "relative_to_std": rel.tolist(),
        "converging": [bool(x < 1.0) if np.isfinite(x) else None for x in rate],
    }
