"""Automatic domain splitting: piecewise event maps that stay accurate over wide uncertainty.

An order-``k`` map converges only so far from its nominal point. ``ett expand`` with a split tolerance ``TOL``
(or ``settings.splitting.tolerance``) covers the uncertainty with boxes instead, each with its
own map expanded at the box centre (a :class:`~ettcli._problem.Problem` at a new nominal point:
its integrator is the cached one, so a sub-domain costs one integration):

1. boxes live in the *latent* coordinates ``z`` of :mod:`ettcli._distributions` (``d = c + A z``):
   a uniform input over its ``[low, high]``, a normal (or correlated normal) one in its
   standard-normal coordinate over ``[-K, K]`` (``settings.splitting.k_sigma``). The outermost
   boxes extend to infinity, so the piecewise map is defined everywhere; the probability mass
   outside ``[-K, K]`` per normal coordinate, where the error estimate was not checked, is
   stated as ``tail_mass`` (default K: the smallest with ``tail_mass <= 1e-10``);
2. each box's truncation error is estimated per output as the *sup bound of the top-order part
   over the box*, ``B_j = sum_{|a| = j} |p_a| h^a`` (``p_a``: the map's coefficients in the
   box's local latent coordinates ``u = z - centre``, ``h``: the box's half-widths), extrapolated
   geometrically past order ``k`` as in Wittig et al. (2015): ``rho = max_j (B_k / B_j)^(1/(k-j))``,
   ``error ~ B_k rho / (1 - rho)`` (infinite for ``rho >= 1``), and, because a ratio test on
   a handful of orders can underestimate (on ``cases/pendulum_wide`` one box's measured max
   error was 1.3x it), the error *measured* at the box's corners by direct integration of
   the full system (the corners are where a truncated series is worst; 2^q cheap nominal
   integrations, see :func:`corner_points`): the larger of the two decides. This, not the
   trust estimate, because the trust figure (:mod:`ettcli._trust`) is an RMS over the
   distribution: a box could meet it on average and miss TOL at its corners, while TOL here
   is a promise at every point of every box (the test checks random points of every box
   against direct integration);
3. a box whose estimate exceeds the tolerance (``TOL x`` the output's std, from the exact moments
   of the single map at the nominal point, or ``TOL`` in the output's units with
   ``mode: absolute``) is halved along the latent coordinate that contributes most to the
   top-order terms (``sum_a a_v |p_a| h^a``), breadth first, lowest index on ties: deterministic;
4. a box at ``max_depth`` still above the tolerance, more than ``max_boxes`` boxes, or a box
   centre or corner whose trajectory misses the event is an error naming the box.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ._distributions import InputModel, input_model
from ._errors import InputError, NumericalError
from ._ettmap import EttMap
from ._moments import _moment_of, higher_central_moments, to_latent
from ._polynomial import Basis, basis

__all__ = ["Box", "PiecewiseMap", "split_expand", "default_k_sigma", "tail_mass", "box_tables",
           "piecewise_moments", "piecewise_trust", "box_error"]

log = logging.getLogger("ett")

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
        from ._distributions import Latent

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
        is outside its box)."""
        d = np.atleast_2d(np.asarray(deviations, dtype=np.float64))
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
        return describe_box(self.boxes[i], self.latent_labels, self.latent_kinds)


def describe_box(b: Box, labels, kinds) -> str:
    """``box 0110 (depth 4): deviation of theta in [-0.8, -0.4], omega's standard-normal coordinate
    in [-inf, 0]``: the box's latent intervals."""
    parts = []
    for j, (lab, kind) in enumerate(zip(labels, kinds)):
        lo = "-inf" if b.open_lo is not None and b.open_lo[j] else f"{b.lo[j]:.6g}"
        hi = "inf" if b.open_hi is not None and b.open_hi[j] else f"{b.hi[j]:.6g}"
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


# --------------------------------------------------------------------------- splitting
def _latents(model: InputModel, where: str, k_sigma: float):
    kinds, lo, hi = [], [], []
    for l in model.latents:
        if l.kind == "uniform":
            kinds.append("uniform")
            lo.append(l.low)
            hi.append(l.high)
        elif l.kind == "normal":
            kinds.append("normal")
            lo.append(-k_sigma)
            hi.append(k_sigma)
        else:
            raise InputError(l.where, "a distribution given only by its raw moments has no domain to split; give it "
                                      "as normal or uniform, or expand without `split` / settings.splitting")
    return kinds, np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)


def split_expand(system, cache=None, progress=None, method: str | None = None, tolerance: float | None = None,
                 where: str = "settings.splitting.tolerance") -> PiecewiseMap:
    """Expand ``system``'s case as a piecewise map meeting ``tolerance`` (default: the setting)."""
    from ._expansion import _provenance, expand_problem
    from ._moments import moments
    from ._montecarlo import simulate
    from ._problem import problem_from_case

    case = system.case
    c = case.model
    s = case.settings.splitting
    tol = s.tolerance if tolerance is None else tolerance
    if tol is None or not (tol > 0 and math.isfinite(tol)):
        raise InputError(where, f"got {tol!r}; give a positive tolerance, e.g. `split` 0.01")
    if c.controls or c.boundary_conditions is not None:
        raise InputError(where, "splitting applies to cases without controls or boundary_conditions (their segment "
                                "structure may change across a box); expand this case without `split`")
    if not c.uncertainty:
        raise InputError(where, "splitting needs the case's 'uncertainty:' (it splits the input domain); add one, "
                                "e.g. uncertainty: {x: {distribution: uniform, half_width: 0.1}}")
    method = method or case.settings.engine.jets
    variables = list(c.expansion.variables)
    model = input_model(c.uncertainty, variables, case.at("uncertainty"))
    n_normal = sum(l.kind == "normal" for l in model.latents)
    k_sigma = float(s.k_sigma) if s.k_sigma is not None else default_k_sigma(n_normal)
    kinds, lo0, hi0 = _latents(model, case.at("uncertainty"), k_sigma)
    normal = np.asarray(kinds) == "normal"
    problem0 = problem_from_case(system)
    nominal = problem0.nominal_inputs(system)
    b = basis(len(variables), problem0.order)
    labels = [l.label for l in model.latents]

    def expand_box(box: Box) -> None:
        d_b = model.c + model.A @ box.centre
        prob = _problem_at(system, problem0, nominal + d_b)
        t = time.perf_counter()
        try:
            coeffs, attrs = expand_problem(system, prob, cache, None, method)
        except NumericalError as exc:
            raise NumericalError(f"{where}: the sub-domain {describe_box(box, labels, kinds)} cannot be expanded at "
                                 f"its centre ({_point_text(variables, nominal + d_b)}): {exc}; the uncertainty "
                                 "reaches where the map is not defined: shrink it (or its k_sigma)") from None
        box.nominal_inputs = nominal + d_b
        box.coefficients = coeffs
        box.attrs = {"t_event": attrs.get("t_event"), "grazing_cosine": attrs.get("grazing_cosine")}
        if not np.all(np.isfinite(coeffs)):
            raise NumericalError(f"{where}: the map of {describe_box(box, labels, kinds)} is not finite")
        box.estimate, _, _ = box_error(coeffs, b, model.A, box.half)
        # the error measured by direct integration at the box's corners (where a truncated
        # series is worst): the larger of the two decides
        zc = corner_points(box)
        dc = model.c[None, :] + zc @ model.A.T
        ref, hit = simulate(system, problem0, dc, cache=cache, batch=4, threads=1)
        if not hit.all():
            j = int(np.flatnonzero(~hit)[0])
            raise NumericalError(f"{where}: at a corner of the sub-domain {describe_box(box, labels, kinds)} "
                                 f"({_point_text(variables, nominal + dc[j])}) the trajectory misses the event "
                                 "before event.t_max; the uncertainty reaches where the map is not defined: shrink "
                                 "it (or its k_sigma), or raise event.t_max")
        shift = box.nominal_inputs - nominal
        measured = np.abs(b.evaluate(coeffs, dc - shift[None, :]) - ref).max(axis=0)
        box.attrs["corner_error"] = measured.tolist()
        box.estimate = np.maximum(box.estimate, measured)
        box.attrs["seconds"] = time.perf_counter() - t  # expansion, error estimate and corner checks

    t0 = time.perf_counter()
    root = Box(lo0.copy(), hi0.copy(), 0, "r", open_lo=normal.copy(), open_hi=normal.copy())
    expand_box(root)
    coeffs_root, root_attrs = expand_problem(system, problem0, cache, None, method)  # cached: attrs of the nominal
    mom = moments(coeffs_root, b, model, max_moment=2)
    std = np.asarray(mom["std"])
    if s.mode == "relative":
        tol_abs = np.where(std > 0, tol * std, np.inf)  # a constant output (std 0) has nothing to resolve
    else:
        tol_abs = np.full(len(std), float(tol))
    pinned = set(root_attrs.get("pinned_outputs") or [])
    tol_abs = np.where([o in pinned for o in problem0.outputs], np.inf, tol_abs)
    done, todo = [], [root]
    while todo:
        box = todo.pop(0)
        ratio = box.estimate / tol_abs
        if np.all(ratio <= 1.0):
            done.append(box)
            continue
        worst = int(np.argmax(ratio))
        if box.depth >= s.max_depth:
            raise NumericalError(
                f"{where}: {describe_box(box, labels, kinds)} reached max_depth {s.max_depth} with an estimated error "
                f"of {box.estimate[worst]:.3g} in output {problem0.outputs[worst]!r}, above the tolerance "
                f"{tol_abs[worst]:.3g} ({_tol_text(s.mode, tol)}); raise settings.splitting.max_depth, loosen the "
                "tolerance, raise expansion.order or shrink the uncertainty")
        if len(done) + len(todo) + 2 > s.max_boxes:
            raise NumericalError(
                f"{where}: more than max_boxes {s.max_boxes} sub-domains are needed ({describe_box(box, labels, kinds)} "
                f"still has an estimated error of {box.estimate[worst]:.3g} in output {problem0.outputs[worst]!r}, "
                f"above {tol_abs[worst]:.3g}); raise settings.splitting.max_boxes or loosen the tolerance")
        _, _, contrib = box_error(box.coefficients, b, model.A, box.half)
        v = int(np.argmax(contrib[worst]))
        mid = box.centre[v]
        for side in (0, 1):
            lo, hi = box.lo.copy(), box.hi.copy()
            olo, ohi = box.open_lo.copy(), box.open_hi.copy()
            if side == 0:
                hi[v], ohi[v] = mid, False
            else:
                lo[v], olo[v] = mid, False
            child = Box(lo, hi, box.depth + 1, (box.label if box.depth else "") + str(side), open_lo=olo, open_hi=ohi)
            expand_box(child)
            todo.append(child)
        log.debug("split %s along %s", box.label, labels[v])
    seconds = [bx.attrs["seconds"] for bx in done]
    attrs = {**_provenance(system, "taylor-coefficients"), "t0": problem0.t0, **root_attrs}
    if c.is_event:
        attrs["event_expression"] = c.event.expression
        attrs["event_direction"] = c.event.direction
    attrs["splitting"] = {
        "tolerance": float(tol), "mode": s.mode, "tolerance_absolute": [float(x) for x in tol_abs],
        "output_std": std.tolist(), "criterion": "top-order sup bound over the box, geometric extrapolation",
        "k_sigma": k_sigma, "tail_mass": tail_mass(k_sigma, n_normal), "max_depth": s.max_depth,
        "max_boxes": s.max_boxes, "boxes": len(done), "depth": max(bx.depth for bx in done),
        "seconds": time.perf_counter() - t0, "seconds_per_box": seconds}
    attrs.pop("timings", None)
    log.info("split into %d boxes (depth %d) meeting %s", len(done), attrs["splitting"]["depth"], _tol_text(s.mode, tol))
    done.sort(key=lambda bx: bx.label)
    return PiecewiseMap("event" if c.is_event else "time", problem0.order, variables, list(problem0.outputs),
                        nominal, coeffs_root[:, 0].copy(), labels, kinds, model.A, model.c, k_sigma, done,
                        c.uncertainty, attrs)


#: Up to this many latent coordinates every corner of a box is checked (2^q points); above it
#: the 2q face centres and the two extreme corners.
MAX_CORNER_DIMS = 6


def corner_points(box: Box) -> np.ndarray:
    """The latent points where a box's map is checked by direct integration (finite part)."""
    q = len(box.lo)
    if q <= MAX_CORNER_DIMS:
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * q, indexing="ij")).reshape(q, -1).T
    else:
        signs = np.vstack([np.eye(q), -np.eye(q), np.ones((1, q)), -np.ones((1, q))])
    return box.centre[None, :] + signs * box.half[None, :]


def _tol_text(mode: str, tol: float) -> str:
    return f"{tol:g} x each output's std" if mode == "relative" else f"{tol:g} absolute"


def _point_text(names, values) -> str:
    return ", ".join(f"{n} = {v:.9g}" for n, v in zip(names, values))


def _problem_at(system, problem, inputs: np.ndarray):
    """The same problem at a new nominal point ``inputs`` (values of the expansion variables)."""
    x0 = np.array(problem.x0, dtype=np.float64, copy=True)
    pars = np.array(problem.pars, dtype=np.float64, copy=True)
    for name, v in zip(problem.variables, inputs):
        if name in system.state_names:
            x0[system.state_names.index(name)] = v
        else:
            pars[system.par_names.index(name)] = v
    return dataclasses.replace(problem, x0=x0, pars=pars)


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
    Returns the keys of :func:`ettcli._moments.moments` and ``box_weights``.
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
    raw = np.zeros((n_out, max_moment + 1))
    for r in range(max_moment + 1):
        raw[:, r] = sum(math.comb(r, j) * mean ** (r - j) * central[:, j] for j in range(r + 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        skew = np.where(std > 0, central[:, 3] / std ** 3, np.nan) if max_moment >= 3 else np.full(n_out, np.nan)
        kurt = np.where(std > 0, central[:, 4] / std ** 4, np.nan) if max_moment >= 4 else np.full(n_out, np.nan)
    return {"mean": mean, "covariance": cov, "std": std, "skewness": skew, "kurtosis": kurt, "central": central,
            "raw": raw, "box_weights": [p[0] for p in per]}


def piecewise_trust(pm: PiecewiseMap, std: np.ndarray) -> dict:
    """The trust estimate (:mod:`ettcli._trust`) per box under the box's conditional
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
    another uncertainty (the CLI's uncertainty file) would route samples to the wrong boxes."""
    model = input_model(uncertainty, list(pm.variables), where)
    ok = (len(model.latents) == len(pm.latent_kinds) and [l.kind for l in model.latents] == pm.latent_kinds
          and np.allclose(model.A, pm.A, rtol=1e-15, atol=0) and np.allclose(model.c, pm.c, rtol=1e-15, atol=0))
    if ok:
        mine = pm.model()
        ok = all(a.kind != "uniform" or (a.low == b.low and a.high == b.high) for a, b in zip(model.latents, mine.latents))
    if not ok:
        raise InputError(where.rstrip(":") or "uncertainty",
                         "differs from the uncertainty this piecewise map was split for (its boxes are in that "
                         "uncertainty's latent coordinates); drop `uncertainty`, or re-expand with 'ett expand "
                         "`split`' under the new uncertainty")


def propagate_piecewise(pm: PiecewiseMap, uncertainty: dict, where: str, *, max_moment: int = 4, probs=(),
                        quants=(), levels=(0.1, 0.5, 0.9), samples: int = 1_000_000, seed: int = 0,
                        trust_warn: float = 1e-2, progress=None, at=()) -> dict:
    """``ett propagate`` on a piecewise map: exact moments summed over boxes, probabilities and
    quantiles from samples routed to their box, the trust figure per box and overall."""
    import contextlib

    from ._propagate import check_expressions, check_moments, point_results, summarize_samples

    same_uncertainty(pm, uncertainty, where)
    check_expressions(pm, probs, quants)
    stage = progress.stage if progress is not None else (lambda text: contextlib.nullcontext())
    pinned = pm.pinned
    pm = pm.with_pinned_exact()
    with stage(f"exact moments over {len(pm.boxes)} boxes"), np.errstate(over="ignore", invalid="ignore"):
        mom = piecewise_moments(pm, max_moment=max_moment)
        check_moments(pm, mom)
        trust = piecewise_trust(pm, mom["std"])
    for o, rel in zip(pm.outputs, trust["relative_to_std"]):
        if o not in pinned and rel is not None and np.isfinite(rel) and rel > trust_warn:
            log.warning("output %s: estimated truncation error of the piecewise map is %.2g of its std (above %.2g); "
                        "validate it or split with a tighter tolerance (docs/trust.md)", o, rel, trust_warn)
    sp = pm.attrs.get("splitting", {})
    result = {
        "kind": pm.kind, "order": pm.order, "case_name": pm.attrs.get("case_name", ""),
        "variables": list(pm.variables), "outputs": list(pm.outputs),
        "uncertainty": {k: v.model_dump(exclude_none=True) for k, v in uncertainty.items()},
        "nominal": pm.nominal_outputs.tolist(), "pinned": dict(pinned),
        "mean": mom["mean"].tolist(), "std": mom["std"].tolist(), "covariance": mom["covariance"].tolist(),
        "skewness": mom["skewness"].tolist(), "kurtosis": mom["kurtosis"].tolist(),
        "central_moments": {str(r): mom["central"][:, r].tolist() for r in range(2, max_moment + 1)},
        "raw_moments": {str(r): mom["raw"][:, r].tolist() for r in range(1, max_moment + 1)},
        "trust": trust, "probabilities": [], "quantiles": [],
        "at": point_results(pm, list(at)),
        "piecewise": {"boxes": len(pm.boxes), "depth": max(b.depth for b in pm.boxes), "k_sigma": pm.k_sigma,
                      "tail_mass": pm.tail_mass, "tolerance": sp.get("tolerance"), "mode": sp.get("mode")},
    }
    if probs or quants:
        model = pm.model()
        with stage(f"sampling the piecewise map ({samples} samples)"):
            rng = np.random.default_rng(seed)
            z, d = model.sample(rng, samples)
            idx = pm.route(z)
            values = pm.evaluate_routed(d, idx)
            result["probabilities"], result["quantiles"] = summarize_samples(pm, values, probs, quants, levels)
        result["samples"] = samples
        result["seed"] = seed
    return result


# --------------------------------------------------------------------------- validate
#: The figures ``ett validate`` writes (its plots option) for a piecewise map.
PIECEWISE_PLOTS = ("boxes.png", "histograms.png")


def validate_piecewise(system, pm: PiecewiseMap, uncertainty: dict, where: str, *, samples: int, seed: int,
                       probs=(), quants=(), levels=(0.1, 0.5, 0.9), cache=None, batch: int = 8, threads=None,
                       progress=None, plots_dir=None, force: bool = False, plot_axes=None, at=(),
                       samples_out=None, executor=None) -> dict:
    """``ett validate`` on a piecewise map: the Monte Carlo of the full system against the map
    routed box by box; the keys of :func:`ettcli._validate.validate` plus ``piecewise`` (per box:
    samples, measured max error, the splitting estimate, the tolerance). ``executor`` runs the
    Monte Carlo (:mod:`ettcli._executor`; default local threads)."""
    from pathlib import Path

    from ._errors import NonFiniteValues
    from ._montecarlo import simulate
    from ._problem import problem_from_case
    from ._propagate import check_expressions
    from ._statistics import mean_std_se
    from ._validate import compare_samples, save_samples

    same_uncertainty(pm, uncertainty, where)
    check_expressions(pm, probs, quants)
    model = pm.model()
    rng = np.random.default_rng(seed)
    z, d = model.sample(rng, samples)
    idx = pm.route(z)
    ett_vals = pm.evaluate_routed(d, idx)
    problem = problem_from_case(system)
    problem.variables, problem.outputs = list(pm.variables), list(pm.outputs)

    def reference(dev, prog):
        return simulate(system, problem, dev, cache=cache, batch=batch, threads=threads, progress=prog,
                        executor=executor)

    mc_vals, hit = reference(d, progress)
    n_hit = int(hit.sum())
    if n_hit == 0:
        raise InputError("samples", f"none of the {samples} samples reached the event before event.t_max; the "
                                      "uncertainty may be too large or t_max too small")
    for what, vals in (("the piecewise map's", ett_vals[hit]), ("the Monte Carlo", mc_vals[hit])):
        bad = int(np.count_nonzero(~np.isfinite(vals).all(axis=1)))
        if bad:
            raise NonFiniteValues(f"{what} outputs are NaN or inf at {bad} of {n_hit} samples that reached the "
                                  "event (overflow far from the nominal point); shrink the uncertainty")
    err = ett_vals[hit] - mc_vals[hit]
    pmx = pm.with_pinned_exact()
    mom = piecewise_moments(pmx, max_moment=2)
    trust = piecewise_trust(pmx, mom["std"])
    mc_stats = [mean_std_se(mc_vals[hit, i]) for i in range(len(pm.outputs))]
    ett_sampled = [mean_std_se(ett_vals[hit, i]) for i in range(len(pm.outputs))]
    mean_z = [(float(mom["mean"][i]) - s["mean"]) / s["mean_se"]
              if s["std"] > 1e-14 * (1.0 + abs(s["mean"])) else float("nan") for i, s in enumerate(mc_stats)]
    tol = pm.attrs.get("splitting", {}).get("tolerance_absolute")
    per_box, hit_idx, abserr = [], idx[hit], np.abs(err)
    for i, b in enumerate(pm.boxes):
        sel = hit_idx == i
        per_box.append({"box": b.label, "depth": b.depth, "samples": int(sel.sum()),
                        "max_abs_error": abserr[sel].max(axis=0).tolist() if sel.any() else None,
                        "estimated_error": np.asarray(b.estimate).tolist()})
    result = {
        "samples": samples, "triggered": n_hit, "missed": samples - n_hit, "seed": seed,
        "outputs": list(pm.outputs), "variables": list(pm.variables),
        "max_abs_error": abserr.max(axis=0).tolist(), "rms_error": np.sqrt(np.mean(err ** 2, axis=0)).tolist(),
        "mc": {k: [s[k] for s in mc_stats] for k in ("mean", "std", "mean_se", "std_se")},
        "ett": {"mean": mom["mean"].tolist(), "std": mom["std"].tolist(),
                "sampled_mean": [s["mean"] for s in ett_sampled], "sampled_std": [s["std"] for s in ett_sampled]},
        "mean_z": mean_z, "pinned": pm.pinned,
        "trust": {**trust, "measured_rms_error": np.sqrt(np.mean(err ** 2, axis=0)).tolist()},
        "piecewise": {"boxes": len(pm.boxes), "k_sigma": pm.k_sigma, "tail_mass": pm.tail_mass,
                      "tolerance_absolute": tol, "per_box": per_box},
    }
    if tol is not None:
        inside = np.all(np.abs(np.where(np.asarray(pm.latent_kinds) == "normal", z, 0.0)) <= pm.k_sigma, axis=1)[hit]
        worst = abserr[inside].max(axis=0) if inside.any() else np.zeros(len(pm.outputs))
        result["piecewise"]["max_abs_error_within_k_sigma"] = worst.tolist()
        result["piecewise"]["meets_tolerance"] = bool(np.all(worst <= np.asarray(tol)))
    if probs or quants:
        result.update(compare_samples(pm, mc_vals[hit], ett_vals[hit], probs, quants, levels))
    if samples_out is not None:
        save_samples(Path(samples_out), pm, d, mc_vals, ett_vals, hit, seed)
        result["samples_file"] = str(samples_out)
    if at:
        pts = np.array(at)
        ref, ok = reference(pts, None)
        result["at"] = [{"deviation": dict(zip(pm.variables, p.tolist())), "ett": pm.evaluate(p[None])[0].tolist(),
                         "reference": r.tolist(), "reached": bool(k)} for p, r, k in zip(pts, ref, ok)]
    if plots_dir is not None:
        from . import _plots

        out = Path(plots_dir)
        name = pm.attrs.get("case_name", "")
        measured = np.array([[np.nan if b["max_abs_error"] is None else b["max_abs_error"][o]
                              for o in range(len(pm.outputs))] for b in per_box])
        scale = np.asarray(tol, dtype=float) if tol is not None else np.ones(len(pm.outputs))
        ratio = measured / scale[None, :]
        ratio = np.array([np.nan if np.all(np.isnan(r)) else np.nanmax(r) for r in ratio])  # nan: no sample in it
        result["plots"] = [boxes_figure(pm, ratio, out / "boxes.png", force,
                                        f"{name}: {len(pm.boxes)} boxes"),
                           _plots.histograms(pm.outputs, mc_vals[hit], ett_vals[hit], out / "histograms.png", force,
                                             f"{name}: Monte Carlo vs piecewise map")]
    return result


def boxes_figure(pm: PiecewiseMap, error_ratio: np.ndarray, path, force: bool, title: str) -> str:
    """The boxes in the plane of the first two latent coordinates (a strip for one), coloured by
    depth (left) and by the measured max error / tolerance of each box (right; grey: no sample).
    Open normal ends are drawn at +-K."""
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Rectangle

    from ._plots import _mpl, _save

    plt = _mpl()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    q = len(pm.latent_kinds)
    depth = np.array([b.depth for b in pm.boxes], dtype=float)
    ok = np.isfinite(error_ratio) & (error_ratio > 0)
    err_norm = LogNorm(vmin=max(error_ratio[ok].min(), 1e-6), vmax=max(error_ratio[ok].max(), 1.0)) if ok.any() \
        else Normalize(0, 1)
    cmaps = (plt.get_cmap("viridis"), plt.get_cmap("magma"))
    norms = (Normalize(0, max(depth.max(), 1.0)), err_norm)
    for ax, values, cmap, norm, label in zip(axes, (depth, error_ratio), cmaps, norms,
                                             ("depth", "measured max error / tolerance")):
        for b, v in zip(pm.boxes, values):
            x0, x1 = b.lo[0], b.hi[0]
            y0, y1 = (b.lo[1], b.hi[1]) if q > 1 else (0.0, 1.0)
            colour = cmap(norm(v)) if np.isfinite(v) and (label == "depth" or v > 0) else "0.8"
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=colour, edgecolor="k", linewidth=0.4))
        lo = np.array([min(b.lo[j] for b in pm.boxes) for j in range(q)])
        hi = np.array([max(b.hi[j] for b in pm.boxes) for j in range(q)])
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim((lo[1], hi[1]) if q > 1 else (0, 1))
        unit = ["" if k == "uniform" else " (sigma)" for k in pm.latent_kinds]
        ax.set_xlabel(f"{pm.latent_labels[0]}{unit[0]}")
        if q > 1:
            ax.set_ylabel(f"{pm.latent_labels[1]}{unit[1]}")
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=label)
    fig.suptitle(title)
    return _save(fig, path, force)
