"""Automatic domain splitting: piecewise event maps that stay accurate over wide uncertainty.

An order-``k`` map converges only so far from its nominal point. ``ett expand`` with a split tolerance ``TOL``
(or ``settings.splitting.tolerance``) covers the uncertainty with boxes instead, each with its
own map expanded at the box centre (a :class:`~ettcli.model.problem.Problem` at a new nominal point:
its integrator is the cached one, so a sub-domain costs one integration):

1. boxes live in the *latent* coordinates ``z`` of :mod:`ettcli.uncertainty.distributions` (``d = c + A z``):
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
   trust estimate, because the trust figure (:mod:`ettcli.uncertainty.trust`) is an RMS over the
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

import numpy as np

from ..algebra.polynomial import basis
from ..errors import InputError, NumericalError
from ..progress import bar
from ..uncertainty.distributions import InputModel, input_model
from .piecewise import Box, PiecewiseMap, box_error, default_k_sigma, describe_box, latent_offsets, tail_mass

__all__ = ["split_expand"]

log = logging.getLogger("ett")


# --------------------------------------------------------------------------- splitting
def error_ratio(estimate: np.ndarray, tol_abs: np.ndarray) -> np.ndarray:
    """Each output's estimated error over its tolerance: 0 for an output carried unchecked
    (tolerance inf) whatever its estimate, where ``estimate / tol_abs`` gave inf / inf = NaN
    for a diverging one, which failed the box and made it the output the box was split for;
    NaN for a checked output with a NaN estimate (never accepted; ``argmax`` picks it)."""
    estimate = np.asarray(estimate, dtype=float)
    checked = np.isfinite(tol_abs)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(checked, estimate / np.where(checked, tol_abs, 1.0), 0.0)


class _NearTangencyOnce(logging.Filter):
    """Holds back the per-box "nearly tangent" warnings of the sub-domain expansions (every box of
    a case whose nominal one warns repeats it: 21 lines for 21 boxes of the drone) and counts them;
    :func:`split_expand` states them once, with the smallest cosine, at the end."""

    def __init__(self):
        from ..engine.expansion import NEAR_GRAZING_WARNING

        super().__init__()
        self.message = NEAR_GRAZING_WARNING
        self.cosines: list[float] = []

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg is self.message and record.args:
            self.cosines.append(float(record.args[0]))
            return False
        return True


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
    from ..engine.expansion import _provenance, expand_problem
    from ..model.problem import problem_from_case
    from ..montecarlo.simulate import simulate
    from ..uncertainty.moments import moments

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
    if c.expansion.order < 2:
        raise InputError(case.at("expansion.order"), f"got {c.expansion.order}; splitting decides each box by its "
                                                      "error estimate, which compares the sizes of the map's orders "
                                                      "and needs order >= 2; expand to order 2 or more")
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
    offsets = latent_offsets(kinds, model.A, model.c)

    def expand_box(box: Box) -> None:
        d_b = model.c + model.A @ box.centre
        prob = _problem_at(system, problem0, nominal + d_b)
        t = time.perf_counter()
        try:
            coeffs, attrs = expand_problem(system, prob, cache, None, method)
        except NumericalError as exc:
            raise NumericalError(f"{where}: the sub-domain {describe_box(box, labels, kinds, offsets)} cannot be expanded at "
                                 f"its centre ({_point_text(variables, nominal + d_b)}): {exc}; the uncertainty "
                                 "reaches where the map is not defined: shrink it (or its k_sigma)") from None
        box.nominal_inputs = nominal + d_b
        box.coefficients = coeffs
        box.attrs = {"t_event": attrs.get("t_event"), "grazing_cosine": attrs.get("grazing_cosine")}
        if not np.all(np.isfinite(coeffs)):
            raise NumericalError(f"{where}: the map of {describe_box(box, labels, kinds, offsets)} is not finite")
        box.estimate, _, _ = box_error(coeffs, b, model.A, box.half)
        # the error measured by direct integration at the box's corners (where a truncated
        # series is worst): the larger of the two decides
        zc = corner_points(box, model.A, b)
        dc = model.c[None, :] + zc @ model.A.T
        ref, hit = simulate(system, problem0, dc, cache=cache, batch=4, threads=1)
        if not hit.all():
            j = int(np.flatnonzero(~hit)[0])
            raise NumericalError(f"{where}: at a corner of the sub-domain {describe_box(box, labels, kinds, offsets)} "
                                 f"({_point_text(variables, nominal + dc[j])}) the trajectory misses the event "
                                 "before event.t_max; the uncertainty reaches where the map is not defined: shrink "
                                 "it (or its k_sigma), or raise event.t_max")
        shift = box.nominal_inputs - nominal
        measured = np.abs(b.evaluate(coeffs, dc - shift[None, :]) - ref).max(axis=0)
        box.attrs["corner_error"] = measured.tolist()
        box.estimate = np.maximum(box.estimate, measured)
        box.attrs["seconds"] = time.perf_counter() - t  # expansion, error estimate and corner checks

    for i, o in enumerate(s.outputs or []):
        if o not in problem0.outputs:
            raise InputError(case.at(f"settings.splitting.outputs[{i}]"),
                             f"{o!r} is not an output of the case ({', '.join(problem0.outputs)}); name outputs "
                             "from 'outputs:'")
    t0 = time.perf_counter()
    root = Box(lo0.copy(), hi0.copy(), 0, "r", open_lo=normal.copy(), open_hi=normal.copy())
    expand_box(root)  # warns as a single expansion would; the other boxes' warnings are held (once, below)
    held, expansions = _NearTangencyOnce(), 0
    log.addFilter(held)
    try:
        coeffs_root, root_attrs = expand_problem(system, problem0, cache, None, method)  # cached: attrs of the nominal
        held.cosines.clear()  # the root's own, stated by its expansion above
        mom = moments(coeffs_root, b, model, max_moment=2)
        std = np.asarray(mom["std"])
        if s.mode == "relative":
            tol_abs = np.where(std > 0, tol * std, np.inf)  # a constant output (std 0) has nothing to resolve
        else:
            tol_abs = np.full(len(std), float(tol))
        pinned = set(root_attrs.get("pinned_outputs") or [])
        tol_abs = np.where([o in pinned for o in problem0.outputs], np.inf, tol_abs)
        if s.outputs is not None:  # checked before the root box's expansion, above
            tol_abs = np.where([o in s.outputs for o in problem0.outputs], tol_abs, np.inf)
        if not np.isfinite(tol_abs).any():  # accepted the root box with nothing checked, silently (a review)
            named = s.outputs if s.outputs is not None else list(problem0.outputs)
            why = ", ".join(f"{o} ({'pinned by the event' if o in pinned else 'constant: std 0'})" for o in named)
            raise InputError(case.at("settings.splitting.outputs") if s.outputs is not None else where,
                             f"no output left to split for: {why}; name an output that varies over the uncertainty"
                             + (" in settings.splitting.outputs" if s.outputs is not None else "")
                             + ", or expand without splitting")
        done, todo = [], [root]
        # the number of boxes is not known in advance: the bar counts the sub-domain expansions
        # against the most there can be (each split adds two; max_boxes bounds the boxes), its text
        # the boxes accepted and waiting and the depth reached
        with bar(progress, "splitting: sub-domain expansions", 2 * s.max_boxes - 1) as advance:
            advance(1)
            while todo:
                box = todo.pop(0)
                ratio = error_ratio(box.estimate, tol_abs)
                if np.all(ratio <= 1.0):
                    done.append(box)
                    advance(0, f"{len(done)} accepted, {len(todo)} waiting")
                    continue
                worst = int(np.argmax(ratio))
                if box.depth >= s.max_depth:
                    raise NumericalError(
                        f"{where}: {describe_box(box, labels, kinds, offsets)} reached max_depth {s.max_depth} with an estimated error "
                        f"of {box.estimate[worst]:.3g} in output {problem0.outputs[worst]!r}, above the tolerance "
                        f"{tol_abs[worst]:.3g} ({_tol_text(s.mode, tol)}); raise settings.splitting.max_depth, loosen the "
                        "tolerance, raise expansion.order or shrink the uncertainty")
                if len(done) + len(todo) + 2 > s.max_boxes:
                    raise NumericalError(
                        f"{where}: more than max_boxes {s.max_boxes} sub-domains are needed ({describe_box(box, labels, kinds, offsets)} "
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
                    expansions += 1
                    todo.append(child)
                    advance(1, f"{len(done)} accepted, {len(todo)} waiting, depth {child.depth}")
                log.debug("split %s along %s", box.label, labels[v])
    finally:
        log.removeFilter(held)
        if held.cosines:
            log.warning("the nominal trajectories of %d of the %d sub-domain expansions after the whole box's are "
                        "nearly tangent to the event manifold in the states' units (cosines %.2e to %.2e; the "
                        "warning once, not per box): check the map's trust over each box (ett propagate) or ett "
                        "validate", len(held.cosines), expansions, min(held.cosines), max(held.cosines))
    done.sort(key=lambda bx: bx.label)  # the order of the file's /boxes, and of seconds_per_box
    seconds = [bx.attrs["seconds"] for bx in done]
    attrs = {**_provenance(system, "taylor-coefficients"), "t0": problem0.t0, **root_attrs}
    if c.is_event:
        attrs["event_expression"] = c.event.expression
        attrs["event_direction"] = c.event.direction
    attrs["splitting"] = {
        "tolerance": float(tol), "mode": s.mode, "tolerance_absolute": [float(x) for x in tol_abs],
        "output_std": std.tolist(), "criterion": "top-order sup bound over the box, geometric extrapolation",
        "k_sigma": k_sigma, "tail_mass": tail_mass(k_sigma, n_normal), "max_depth": s.max_depth,
        "max_boxes": s.max_boxes, "outputs_checked": [o for o, t in zip(problem0.outputs, tol_abs) if np.isfinite(t)],
        "boxes": len(done), "depth": max(bx.depth for bx in done),
        "seconds": time.perf_counter() - t0, "seconds_per_box": seconds}
    attrs.pop("timings", None)
    log.info("split into %d boxes (depth %d) meeting %s: %.2f s", len(done), attrs["splitting"]["depth"],
             _tol_text(s.mode, tol), attrs["splitting"]["seconds"])
    return PiecewiseMap("event" if c.is_event else "time", problem0.order, variables, list(problem0.outputs),
                        nominal, coeffs_root[:, 0].copy(), labels, kinds, model.A, model.c, k_sigma, done,
                        c.uncertainty, attrs)


#: Up to this many latent coordinates every corner of a box is checked (2^q points); above it
#: the 2q face centres, the two extreme corners, and the TOP_CORNERS corners where the box
#: map's highest-degree part is largest (ranked over every corner up to RANKED_CORNER_DIMS
#: latents, over CORNER_SAMPLE seeded random corners above).
MAX_CORNER_DIMS = 6
TOP_CORNERS = 16
RANKED_CORNER_DIMS = 16
CORNER_SAMPLE = 65536


def _all_signs(q: int) -> np.ndarray:
    return np.array(np.meshgrid(*[[-1.0, 1.0]] * q, indexing="ij")).reshape(q, -1).T


def corner_points(box: Box, A: np.ndarray | None = None, b=None) -> np.ndarray:
    """The latent points where a box's map is checked by direct integration (finite part).

    Above MAX_CORNER_DIMS latents not every corner can be integrated. The face centres and the
    two extreme corners missed the worst corner of a 7-latent case (signs alternating with the
    parameters' signs in the dynamics: 5 of 62 boxes 1.03-1.08x over the tolerance; a review),
    so the corners where the map's degree-k part (the last the series has, and the best guess
    at the direction of the truncation error) is largest relative to its maximum, per output,
    are checked too; with ``A`` (latent -> deviations) and the basis ``b`` of the box's
    ``coefficients``."""
    q = len(box.lo)
    if q <= MAX_CORNER_DIMS:
        signs = _all_signs(q)
    else:
        signs = np.vstack([np.eye(q), -np.eye(q), np.ones((1, q)), -np.ones((1, q))])
        if A is not None and b is not None and box.coefficients is not None:
            cand = (_all_signs(q) if q <= RANKED_CORNER_DIMS else
                    np.where(np.random.default_rng(20261217).random((CORNER_SAMPLE, q)) < 0.5, -1.0, 1.0))
            top = np.zeros_like(box.coefficients)
            sl = b.degree_slices[b.order]
            top[:, sl] = box.coefficients[:, sl]
            v = np.abs(b.evaluate(top, (cand * box.half[None, :]) @ A.T))  # (corners, outputs)
            score = (v / np.maximum(v.max(axis=0, keepdims=True), np.finfo(float).tiny)).max(axis=1)
            worst = cand[np.argsort(-score, kind="stable")[:TOP_CORNERS]]
            signs = np.unique(np.vstack([signs, worst]), axis=0)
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


