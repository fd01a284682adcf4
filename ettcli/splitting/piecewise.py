"""Piecewise maps: boxes of the input domain, each with its own ETT; their exact moments."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ..algebra.polynomial import Basis, basis
from ..engine.ettmap import EttMap, as_deviations
from ..errors import InputError
from ..uncertainty.distributions import InputModel, input_model
from ..uncertainty.moments import _moment_of, higher_central_moments, raw_and_shape, to_latent

#: Default K: the smallest multiple of 0.1 with a neglected normal tail mass at most this.
TAIL_TARGET = 1e-10


#: Normal box moments are Gauss-Legendre sums over pieces of at most this width (in sigma) with
#: GL_NODES nodes each: on a piece of width 0.5 the density's Taylor remainder at degree 2*24
#: is below (18 * 0.25)^48 / 48! ~ 1e-30 even at 18 sigma, so the sums are exact to rounding.
GL_WIDTH = 0.5


GL_NODES = 24


#: An infinite end of a normal box is cut this many sigma beyond its finite end: the mass
#: lost, relative to the box's, is below exp(-K * 12 - 72) < 1e-31.
TAIL_CUT = 12.0


def tail_mass(k_sigma: float, n_normal: int) -> float:
    """Probability that one of ``n_normal`` independent standard normals lies outside ``[-K, K]``."""
    if n_normal == 0:
        return 0.0
    outside = math.erfc(k_sigma / math.sqrt(2.0))  # P(|z| > K) for one coordinate
    return float(-math.expm1(n_normal * math.log1p(-outside)))


def default_k_sigma(n_normal: int) -> float:
    """The smallest ``K`` (a multiple of 0.1) with ``tail_mass(K, n_normal) <= TAIL_TARGET``."""
    k = 1.0
    while tail_mass(k, n_normal) > TAIL_TARGET:
        k = round(k + 0.1, 10)
    return k


@dataclass
class Box:
    """One sub-domain: latent intervals ``[lo, hi]`` (finite: clipped at +-K for normal
    coordinates) and its map, expanded at the centre."""

    lo: np.ndarray
    hi: np.ndarray
    depth: int
    label: str  # "r" the root, then "0"/"1" per halving (low/high half): a path in the tree
    open_lo: np.ndarray = None  # bool per latent: the box extends to -inf (a normal tail)
    open_hi: np.ndarray = None
    nominal_inputs: np.ndarray = None
    coefficients: np.ndarray = None  # (n_out, n_terms) in d - nominal_inputs
    estimate: np.ndarray = None  # (n_out,) the error estimate of the module docstring
    attrs: dict = field(default_factory=dict)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def half(self) -> np.ndarray:
        return 0.5 * (self.hi - self.lo)


@dataclass
class PiecewiseMap:
    """A piecewise polynomial map: boxes in latent coordinates, each with an order-k map.

    Routing: a latent point belongs to the box with ``lo <= z < hi`` (open ends infinite; the
    top end of a uniform coordinate included). Duck-types the parts of :class:`EttMap` that
    ``propagate`` needs (``kind``, ``order``, ``variables``, ``outputs``, ``nominal_*``,
    ``evaluate``, ``pinned``, ``uncertainty``, ``attrs``).
    """

    kind: str  # "event" or "time": the kind of every sub-map
    order: int
    variables: list[str]
    outputs: list[str]
    nominal_inputs: np.ndarray  # the case's nominal point
    nominal_outputs: np.ndarray  # the root box's nominal outputs (at the case's nominal)
    latent_labels: list[str]
    latent_kinds: list[str]  # "normal" | "uniform"
    A: np.ndarray
    c: np.ndarray
    k_sigma: float
    boxes: list[Box]
    uncertainty: dict | None = None
    attrs: dict = field(default_factory=dict)

    piecewise = True

    @property
    def basis(self) -> Basis:
        return basis(len(self.variables), self.order)

    @property
    def tail_mass(self) -> float:
        return tail_mass(self.k_sigma, sum(k == "normal" for k in self.latent_kinds))

    @property
    def pinned(self) -> dict[str, float]:
        names = self.attrs.get("pinned_outputs") or []
        return {o: float(self.nominal_outputs[self.outputs.index(o)]) for o in names if o in self.outputs}

    def with_pinned_exact(self) -> "PiecewiseMap":
        """The same map with the pinned outputs' degree >= 1 terms set to 0 in every box."""
        boxes = []
        for b in self.boxes:
            cf = np.array(b.coefficients, copy=True)
            for o in self.pinned:
                cf[self.outputs.index(o), 1:] = 0.0
            boxes.append(dataclasses.replace(b, coefficients=cf))
        return dataclasses.replace(self, boxes=boxes)

    def sub_map(self, i: int) -> EttMap:
        """Box ``i``'s map as an :class:`EttMap` (deviations from the box's own nominal)."""
        b = self.boxes[i]
        return EttMap(self.kind, self.order, list(self.variables), list(self.outputs), b.nominal_inputs,
                      b.coefficients[:, 0].copy(), b.coefficients, self.uncertainty, dict(self.attrs))

    def model(self) -> InputModel:
        from ..uncertainty.distributions import Latent

        lat = []
        for j, (lab, kind) in enumerate(zip(self.latent_labels, self.latent_kinds)):
            if kind == "uniform":
                lo = min(b.lo[j] for b in self.boxes)
                hi = max(b.hi[j] for b in self.boxes)
                lat.append(Latent(lab, "uniform", low=lo, high=hi))
            else:
                lat.append(Latent(lab, "normal"))
        return InputModel(list(self.variables), lat, self.A, self.c)

    def route(self, z: np.ndarray) -> np.ndarray:
        """The box index of each latent point ``z`` ``(N, q)``; -1 outside every box."""
        z = np.atleast_2d(z)
        out = np.full(len(z), -1, dtype=np.int64)
        for i, b in enumerate(self.boxes):
            lo = np.where(b.open_lo, -np.inf, b.lo)
            hi = np.where(b.open_hi, np.inf, b.hi)
            top = self._top_closed(b)
            inside = np.all((z >= lo) & ((z < hi) | (top & (z <= hi))), axis=1) & (out < 0)
            out[inside] = i
        return out

    def _top_closed(self, b: Box) -> np.ndarray:
        """Per latent: whether the box's upper face is the domain's (a uniform's ``high``: included)."""
        if "_top" not in self.__dict__:
            self.__dict__["_top"] = np.array([max(bb.hi[j] for bb in self.boxes) for j in range(len(self.latent_kinds))])
        return (np.asarray(self.latent_kinds) == "uniform") & (b.hi >= self.__dict__["_top"])

    def latent_of(self, d: np.ndarray) -> np.ndarray:
        """Latent coordinates of deviations ``d`` ``(N, n_vars)`` (least squares through ``A``)."""
        d = np.atleast_2d(np.asarray(d, dtype=np.float64))
        z, *_ = np.linalg.lstsq(self.A, (d - self.c[None, :]).T, rcond=None)
        return z.T

    def evaluate_routed(self, d: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Outputs at deviations ``d`` (from the case's nominal) with box indices ``idx``."""
        d = np.atleast_2d(np.asarray(d, dtype=np.float64))
        out = np.full((len(d), len(self.outputs)), np.nan)
        for i in np.unique(idx):
            if i < 0:
                continue
            sel = idx == i
            b = self.boxes[i]
            shift = b.nominal_inputs - self.nominal_inputs
            out[sel] = self.sub_map(int(i)).evaluate(d[sel] - shift[None, :])
        return out

    def evaluate(self, deviations: np.ndarray) -> np.ndarray:
        """Outputs at ``nominal_inputs + deviations``, each point by the map of its box; a point
        outside a uniform input's range goes to the nearest box (extrapolated, as a single map
        is outside its box). ``deviations``: finite, ``(N, n_vars)`` (an InputError otherwise)."""
        d = as_deviations(deviations, list(self.variables))
        z = self.latent_of(d)
        lo, hi = _domain_bounds(self)
        uni = np.asarray(self.latent_kinds) == "uniform"
        z = np.where(uni[None, :], np.clip(z, lo[None, :], hi[None, :]), z)
        return self.evaluate_routed(d, self.route(z))

    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Each box in the expansion variables, ``(low, high)`` ``(n_boxes, n_vars)``: the values
        ``nominal + c + A z`` over the box (exact for independent inputs, the bounding box of the
        parallelotope for correlated ones; infinite along an open normal tail)."""
        lows, highs = [], []
        absA = np.abs(self.A)
        for b in self.boxes:
            mid = self.nominal_inputs + self.c + self.A @ b.centre
            half = absA @ b.half
            pos, neg = (self.A > 0).astype(float), (self.A < 0).astype(float)
            olo, ohi = np.asarray(b.open_lo, dtype=float), np.asarray(b.open_hi, dtype=float)
            down = (pos @ olo + neg @ ohi) > 0  # z_j -> -inf with A_ij > 0 (or +inf with A_ij < 0)
            up = (pos @ ohi + neg @ olo) > 0
            lows.append(np.where(down, -np.inf, mid - half))
            highs.append(np.where(up, np.inf, mid + half))
        return np.array(lows), np.array(highs)

    def describe_box(self, i: int) -> str:
        return describe_box(self.boxes[i], self.latent_labels, self.latent_kinds,
                            latent_offsets(self.latent_kinds, self.A, self.c))


def latent_offsets(kinds, A: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Per latent, what turns its coordinate into its variable's deviation: ``c`` of the variable
    for a uniform (``d = c + z``, centred: :mod:`ettcli.uncertainty.distributions`; 0 in files
    written before the uniforms were centred), 0 for a standard normal (its coordinate is in sigma)."""
    A = np.asarray(A, dtype=np.float64)
    return np.array([float(A[:, j] @ np.asarray(c)) / float(A[:, j] @ A[:, j]) if k == "uniform" else 0.0
                     for j, k in enumerate(kinds)])


def describe_box(b: Box, labels, kinds, offsets=None) -> str:
    """``box 0110 (depth 4): deviation of theta in [-0.8, -0.4], omega's standard-normal coordinate
    in [-inf, 0]``: the box's latent intervals (a uniform's as deviations: ``offsets``, see
    :func:`latent_offsets`)."""
    parts = []
    off = np.zeros(len(kinds)) if offsets is None else np.asarray(offsets, dtype=np.float64)
    for j, (lab, kind) in enumerate(zip(labels, kinds)):
        lo = "-inf" if b.open_lo is not None and b.open_lo[j] else f"{b.lo[j] + off[j]:.6g}"
        hi = "inf" if b.open_hi is not None and b.open_hi[j] else f"{b.hi[j] + off[j]:.6g}"
        name = f"deviation of {lab}" if kind == "uniform" else f"{lab}'s standard-normal coordinate"
        parts.append(f"{name} in [{lo}, {hi}]")
    return f"box {b.label} (depth {b.depth}): " + ", ".join(parts)


# --------------------------------------------------------------------------- error estimate
def local_latent(coeffs: np.ndarray, b: Basis, A: np.ndarray) -> tuple[np.ndarray, Basis]:
    """``P(A u)``: a box's map in its local latent coordinates ``u = z - centre`` (exact)."""
    q = A.shape[1]
    model = InputModel([], [], A, np.zeros(A.shape[0]))
    model.latents = [None] * q  # only n_latent, A, c are read by to_latent
    return to_latent(coeffs, b, model)


def box_error(coeffs: np.ndarray, b: Basis, A: np.ndarray, half: np.ndarray):
    """``(estimate, order_bounds, contributions)`` of a box's map (module docstring, point 2).

    ``order_bounds`` ``(n_out, k+1)``: ``B_j``; ``contributions`` ``(n_out, q)``:
    ``sum_{|a|=k} a_v |p_a| h^a``, which picks the coordinate to halve.
    """
    L, lb = local_latent(coeffs, b, A)
    k = b.order
    hpow = np.prod(np.asarray(half, dtype=np.float64)[None, :] ** lb.exponents, axis=1) if lb.nvars else np.ones(1)
    mag = np.abs(L) * hpow[None, :]
    B = np.stack([mag[:, lb.degree_slices[j]].sum(axis=1) for j in range(k + 1)], axis=1)
    top = lb.degree_slices[k]
    contrib = mag[:, top] @ lb.exponents[top]
    est = np.zeros(len(L))
    for o in range(len(L)):
        if B[o, k] == 0.0:
            continue
        cands = [(B[o, k] / B[o, j]) ** (1.0 / (k - j)) for j in range(1, k) if B[o, j] > 0]
        rho = max(cands) if cands else 1.0
        est[o] = B[o, k] * rho / (1.0 - rho) if rho < 1.0 else np.inf
    return est, B, contrib


# --------------------------------------------------------------------------- exact moments
def _gl_moments(a: float, b: float, centre: float, nmax: int) -> np.ndarray:
    """``int_a^b (z - centre)^n phi(z) dz``, ``n = 0..nmax`` (phi the standard normal density)."""
    x, w = np.polynomial.legendre.leggauss(GL_NODES)
    pieces = max(1, int(math.ceil((b - a) / GL_WIDTH)))
    edges = np.linspace(a, b, pieces + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    z = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    wz = (half[:, None] * w[None, :]).ravel() * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    u = z - centre
    out = np.empty(nmax + 1)
    p = np.ones_like(u)
    for n in range(nmax + 1):
        out[n] = float(wz @ p)
        p = p * u
    return out


def box_tables(pm_kinds, box: Box, domain_lo: np.ndarray, domain_hi: np.ndarray, nmax: int):
    """``(mass, table)`` of a box: its probability per latent coordinate ``(q,)`` and the
    conditional raw moments ``E[u_v^n | box]`` of ``u = z - centre`` ``(q, nmax + 1)``.

    Uniform: exact (``h^n / (n + 1)`` for even ``n``). Normal: Gauss-Legendre (see GL_WIDTH)
    over the box, an open end cut TAIL_CUT sigma beyond the finite one.
    """
    q = len(pm_kinds)
    mass = np.ones(q)
    table = np.zeros((q, nmax + 1))
    n = np.arange(nmax + 1)
    for v, kind in enumerate(pm_kinds):
        h = 0.5 * (box.hi[v] - box.lo[v])
        if kind == "uniform":
            mass[v] = (box.hi[v] - box.lo[v]) / (domain_hi[v] - domain_lo[v])
            table[v] = np.where(n % 2 == 0, h ** n / (n + 1.0), 0.0)
        else:
            a = box.lo[v] - TAIL_CUT if box.open_lo[v] else box.lo[v]
            b = box.hi[v] + TAIL_CUT if box.open_hi[v] else box.hi[v]
            raw = _gl_moments(a, b, 0.5 * (box.lo[v] + box.hi[v]), nmax)
            mass[v] = raw[0]
            table[v] = raw / raw[0]
    return mass, table


def _domain_bounds(pm: PiecewiseMap):
    """``(low, high)`` per latent coordinate: the finite extent of all boxes together (a uniform
    latent's range; +-K for a normal one)."""
    dlo = np.array([min(b.lo[j] for b in pm.boxes) for j in range(len(pm.latent_kinds))])
    dhi = np.array([max(b.hi[j] for b in pm.boxes) for j in range(len(pm.latent_kinds))])
    return dlo, dhi


def piecewise_moments(pm: PiecewiseMap, max_moment: int = 4) -> dict:
    """Exact moments of a piecewise map: sums over boxes of box-conditional expectations.

    ``E[f] = sum_b P(b) E[f_b | b]``; each box's map is carried to its local latent coordinates
    exactly (``d - d_b = A u``) and its expectations use the box's conditional moments
    (:func:`box_tables`). Central moments are taken about the overall mean in every box.
    Returns the keys of :func:`ettcli.uncertainty.moments.moments` and ``box_weights``.
    """
    b = pm.basis
    k = pm.order
    need = max(2, max_moment) * k
    dlo, dhi = _domain_bounds(pm)
    per = []
    for box in pm.boxes:
        w, table = box_tables(pm.latent_kinds, box, dlo, dhi, need)
        L, lb = local_latent(box.coefficients, b, pm.A)
        per.append((float(np.prod(w)), table, L, lb))
    n_out = len(pm.outputs)
    mean = np.zeros(n_out)
    for w, table, L, lb in per:
        mean += w * (L @ _moment_of(lb.exponents, table))
    wsum = sum(p[0] for p in per)
    mean /= wsum  # 1 to rounding (and TAIL_CUT): the boxes cover the whole latent space
    cov = np.zeros((n_out, n_out))
    central = np.zeros((n_out, max_moment + 1))
    central[:, 0] = 1.0
    for w, table, L, lb in per:
        Q = L.copy()
        Q[:, 0] -= mean
        ex = lb.exponents
        e = ex[:, None, :] + ex[None, :, :]
        M = _moment_of(e.reshape(-1, lb.nvars), table).reshape(lb.n_terms, lb.n_terms)
        cov += w * (Q @ M @ Q.T)
        for o in range(n_out):
            nz = np.flatnonzero(Q[o])
            for r, v in higher_central_moments(ex[nz], Q[o, nz], table, max_moment).items():
                central[o, r] += w * v
    cov = 0.5 * (cov + cov.T) / wsum
    central[:, 3:] /= wsum
    var = np.clip(np.diag(cov), 0.0, None)
    std = np.sqrt(var)
    if max_moment >= 2:
        central[:, 2] = var
    raw, skew, kurt = raw_and_shape(mean, std, central, max_moment)
    return {"mean": mean, "covariance": cov, "std": std, "skewness": skew, "kurtosis": kurt, "central": central,
            "raw": raw, "box_weights": [p[0] for p in per]}


def piecewise_trust(pm: PiecewiseMap, std: np.ndarray) -> dict:
    """The trust estimate (:mod:`ettcli.uncertainty.trust`) per box under the box's conditional
    distribution, and overall: ``sqrt(sum_b P(b) est_b^2)``, the RMS over the whole input."""
    b = pm.basis
    k = pm.order
    dlo, dhi = _domain_bounds(pm)
    n_out = len(pm.outputs)
    total = np.zeros(n_out)
    rows = []
    converging = np.ones(n_out, dtype=bool)
    for box in pm.boxes:
        w, table = box_tables(pm.latent_kinds, box, dlo, dhi, 2 * k)
        w = float(np.prod(w))
        lb = basis(len(pm.latent_kinds), k)
        ex = lb.exponents
        e = ex[:, None, :] + ex[None, :, :]
        M = _moment_of(e.reshape(-1, lb.nvars), table).reshape(lb.n_terms, lb.n_terms)
        r = np.zeros((n_out, k + 1))
        for j in range(k + 1):
            part = np.zeros_like(box.coefficients)
            part[:, b.degree_slices[j]] = box.coefficients[:, b.degree_slices[j]]
            L, _ = local_latent(part, b, pm.A)
            r[:, j] = np.sqrt(np.clip(np.einsum("oa,ab,ob->o", L, M, L), 0.0, None))
        est = np.zeros(n_out)
        rate = np.zeros(n_out)
        for o in range(n_out):
            cands = [(r[o, k] / r[o, j]) ** (1.0 / (k - j)) for j in range(1, k) if r[o, j] > 0]
            if r[o, k] > 0:
                rate[o] = max(cands) if cands else np.inf
                est[o] = r[o, k] * rate[o] if rate[o] < 1 else np.inf
        converging &= rate < 1.0
        total += w * est ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(std > 0, est / std, np.nan)
        rows.append({"box": box.label, "depth": box.depth, "probability": w, "estimated_truncation_rms": est.tolist(),
                     "relative_to_std": rel.tolist(), "split_estimate": np.asarray(box.estimate).tolist()})
    overall = np.sqrt(total)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(std > 0, overall / std, np.nan)
    return {"estimated_truncation_rms": overall.tolist(), "relative_to_std": rel.tolist(),
            "converging": [bool(x) for x in converging], "rate": [None] * n_out, "order_rms": None, "boxes": rows}


# --------------------------------------------------------------------------- propagate
def same_uncertainty(pm: PiecewiseMap, uncertainty: dict, where: str) -> None:
    """A piecewise map's boxes are in the latent coordinates of the uncertainty it was split for:
    another uncertainty (the CLI's uncertainty file) would route samples to the wrong boxes. The
    same distributions listed in another order are the same uncertainty: they are compared in
    the order of the map's (a review: a reordered but identical file was refused). The samples
    are drawn from the map's own latents (``pm.model()``) either way."""
    if pm.uncertainty is not None and list(uncertainty) != list(pm.uncertainty) and set(uncertainty) == set(pm.uncertainty):
        uncertainty = {k: uncertainty[k] for k in pm.uncertainty}
    model = input_model(uncertainty, list(pm.variables), where)
    ok = (len(model.latents) == len(pm.latent_kinds) and [l.kind for l in model.latents] == pm.latent_kinds
          and np.allclose(model.A, pm.A, rtol=1e-15, atol=0))
    if ok:  # compared as deviations: a file split before the uniforms were centred has c = 0 there
        mine = pm.model()
        off_new, off_old = latent_offsets(pm.latent_kinds, model.A, model.c), latent_offsets(pm.latent_kinds, pm.A, pm.c)
        uni = np.asarray(pm.latent_kinds) == "uniform"
        A = np.asarray(pm.A)
        owned = (A[:, uni] != 0).any(axis=1) if uni.any() else np.zeros(len(pm.c), dtype=bool)
        # a uniform's variable: its interval as deviations, to rounding of the centring (-h + mid
        # rounds by ~1e-16 absolute: against a low of 1e-3 that is 1e-13 relative, a review found)
        ok = np.array_equal(np.asarray(model.c)[~owned], np.asarray(pm.c)[~owned]) and all(
            a.kind != "uniform" or np.allclose([a.low + off_new[j], a.high + off_new[j]],
                                               [b.low + off_old[j], b.high + off_old[j]], rtol=0,
                                               atol=1e-12 * (b.high - b.low))
            for j, (a, b) in enumerate(zip(model.latents, mine.latents)))
    if not ok:
        raise InputError(where.rstrip(":") or "uncertainty",
                         "differs from the uncertainty this piecewise map was split for (its boxes are in that "
                         "uncertainty's latent coordinates); drop `uncertainty`, or re-expand with 'ett expand "
                         "`split`' under the new uncertainty")
