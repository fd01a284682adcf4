"""The paper's formulation of the ETTs (Methods, "Computing ETTs"): rescaled time.

With ``tau = (t - t0) / T`` and an added state ``e`` tracking the event function,

    dx/dtau = T f(x, p, t0 + T tau),     de/dtau = T (dg/dt + grad_x g . f),   e(0) = g(x0, p, t0),

the event sits at ``tau = 1`` for every perturbation once ``T`` is adjusted. The order-``k``
variational equations w.r.t. ``(d, e0, T)`` integrated to ``tau = 1`` give polynomials
``x_f(d, de0, dT)`` and ``e_f(d, de0, dT)``. Substituting ``de0(d) = g(x0 + d, ...) - g(x0, ...)``
and solving ``e_f = 0`` for ``dT(d)`` (partial map inversion) gives the event map.

ett's engine uses the leaner :mod:`ettcli.engine.expansion` (no ``T`` and ``e`` among the
variational arguments: a much smaller system); this module is its independent check and
the baseline of ``bench/expand.py``. Both give the same map to rounding.
"""

from __future__ import annotations

import numpy as np

from ..algebra.polynomial import basis
from ..errors import NumericalError
from ..model.problem import Problem
from ..model.system import System
from .cache import IntegratorCache
from .ettmap import EttMap
from .event_function import event_taylor, substitution_rows
from .expansion import _outputs_from, _provenance, event_time_polynomial, state_polynomials
from .integrators import find_event, reset, variational_integrator

__all__ = ["expand_rescaled"]

_E = "ett_event_state_"
_T = "ett_event_duration_"


def _augmented(system: System, problem):
    """Right-hand sides of the rescaled, augmented system; ``T`` is ``hy.par[n_pars]``."""
    import heyoka as hy

    npar = len(system.par_values)
    T = hy.par[npar]
    tau_to_t = {hy.time: problem.t0 + T * hy.time}
    e = hy.make_vars(_E)
    g = problem.event.expression
    grad = hy.diff_tensors([g], diff_args=list(system.state_vars), diff_order=1).gradient
    tv = hy.make_vars("ett_time_")
    dg_dt = hy.subs(hy.diff(hy.subs(g, {hy.time: tv}), tv), {tv: hy.time})
    edot = dg_dt + hy.sum([gi * fi for gi, fi in zip(grad, system.rhs)])
    ode = [(x, T * hy.subs(f, tau_to_t)) for x, f in zip(system.state_vars, system.rhs)]
    ode.append((e, T * hy.subs(edot, tau_to_t)))
    return ode, e, T


def expand_rescaled(system: System, cache: IntegratorCache | None = None, problem: Problem | None = None) -> EttMap:
    """The event ETTs of ``system``'s problem (or ``problem``) by the rescaled-time formulation.

    Event problems only (a fixed final time has no event to rescale).
    """
    cache = cache or IntegratorCache(enabled=False)
    pb = problem if problem is not None else system.problem
    if pb is None or pb.segmented is not None or not pb.is_event:
        raise ValueError("the rescaled formulation applies to (single) event problems only")
    k = pb.order
    names = list(pb.variables)
    m = len(names)
    t_event, _ = find_event(system, pb, cache)
    T0 = t_event - pb.t0
    ode, e, T = _augmented(system, pb)
    vargs = names + [_E, _T]
    vi, _ = variational_integrator(system, vargs, k, cache, ode=ode, n_orig=system.n_states + 1,
                                   tag="rescaled",
                                   extra_symbols={_E: e, _T: T})
    et = event_taylor(system, pb.event.expression, names, k, cache)
    g0_coeffs = et.coefficients(pb.x0, pb.t0, pb.pars)
    ta = vi.ta
    x0 = np.r_[pb.x0, g0_coeffs[0]]
    reset(ta, 0.0, x0, np.r_[pb.pars, T0], ic=vi.ic)
    ta.propagate_until(1.0)
    if not np.all(np.isfinite(ta.state)):
        raise NumericalError("the rescaled variational integration became non-finite")
    # polynomials over (d, de0, dT)
    full = basis(m + 2, k)
    P = state_polynomials(vi, ta.state, k)  # rows: states..., e
    # de0(d): the event function at the perturbed initial point, minus its nominal value
    small = basis(m, k)
    init_polys = np.zeros((system.n_states, small.n_terms))
    for j, v in enumerate(names):
        if v in system.state_names:
            init_polys[system.state_names.index(v)] = small.unit(j)
    rows = substitution_rows(et, system, names, init_polys, m, None, k)
    de0 = basis(len(et.args), k).compose(g0_coeffs, rows, small)
    de0[0] = 0.0
    # substitute de0(d), keep dT: polynomials over (d, dT)
    mid = basis(m + 1, k)
    subs = np.zeros((m + 2, mid.n_terms))
    subs[:m] = mid.identity()[:m]
    subs[m] = _lift(de0, small, mid)
    subs[m + 1] = mid.unit(m)
    Pm = full.compose(P, subs, mid)
    E = Pm[-1]
    dT = event_time_polynomial(pb.event.where, E, m, k, t_event)
    Xe = mid.compose(Pm[:-1], np.vstack([small.identity(), dT[None, :]]), small)
    tpoly = dT.copy()
    tpoly[0] = t_event
    coeffs = _outputs_from(system, pb.outputs, Xe, tpoly)
    nominal_in = pb.nominal_inputs(system)
    attrs = _provenance(system, "rescaled-time", pb)
    attrs["t0"] = pb.t0
    attrs["t_event"] = t_event
    return EttMap("event", k, names, list(pb.outputs), nominal_in, coeffs[:, 0].copy(), coeffs,
                  pb.uncertainty, attrs)


def _lift(poly: np.ndarray, src, dst) -> np.ndarray:
    """Re-express a polynomial in ``src.nvars`` variables on a basis with more variables."""
    ex = np.hstack([src.exponents, np.zeros((src.n_terms, dst.nvars - src.nvars), dtype=np.int64)])
    out = np.zeros(dst.n_terms)
    out[dst.index(ex)] = poly
    return out
