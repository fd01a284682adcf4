"""Taylor expansion of the event function ``g(x, p, t)`` at a point.

Only the arguments ``g`` actually depends on are expanded: the states appearing in it, the
*expanded* physical parameters appearing in it, and time if it appears. Derivatives come
from heyoka's ``diff_tensors`` and are compiled once (``cfunc``, cached by structure).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..algebra.polynomial import basis
from ..model.system import System, depends_on_time, expression_digest
from .cache import IntegratorCache

__all__ = ["EventTaylor", "event_taylor"]

_TIME_VAR = "ett_time_"


@dataclass
class EventTaylor:
    args: list[str]  # state names, expanded parameter names, and/or "t"
    cfunc: object
    targets: np.ndarray  # basis index of each compiled derivative
    inv_fact: np.ndarray
    order: int

    def coefficients(self, state: np.ndarray, t: float, pars: np.ndarray) -> np.ndarray:
        """Taylor coefficients of ``g`` at ``(state, t, pars)`` over ``basis(len(args), order)``."""
        vals = self.cfunc(np.r_[state, t], pars=np.asarray(pars)[: self.cfunc.nparams])
        out = np.zeros(basis(len(self.args), self.order).n_terms)
        out[self.targets] = vals * self.inv_fact
        return out


def event_args(system: System, g, expanded: list[str]) -> list[str]:
    import heyoka as hy

    used_vars = {str(v) for v in hy.get_variables(g)}
    used_pars = {str(p) for p in hy.get_params(g)}
    args = [s for s in system.state_names if s in used_vars]
    args += [p for p in expanded if p not in system.state_names and str(system.symbol(p)) in used_pars]
    if depends_on_time(g):
        args.append("t")
    return args


def event_taylor(system: System, expression, expanded: list[str], order: int, cache: IntegratorCache) -> EventTaylor:
    """The Taylor expansion (compiled) of the event function ``expression`` of ``system``."""
    import heyoka as hy

    args = event_args(system, expression, expanded)
    key = system.structure_key("event-taylor", expression_digest([expression]), args, order)

    def build():
        tv = hy.make_vars(_TIME_VAR)
        g = hy.subs(expression, {hy.time: tv})
        diff_args = [tv if a == "t" else system.symbol(a) for a in args]
        dt = hy.diff_tensors([g], diff_args=diff_args, diff_order=order)
        b = basis(len(args), order)
        exprs, targets, inv = [], [], []
        for d in range(order + 1):
            for mi, e in dt.get_derivatives(d):
                a = np.array(mi[1:], dtype=np.int64)
                exprs.append(e)
                targets.append(b.index(a))
                inv.append(1.0 / b.factorials[b.index(a)])
        # compact mode: the derivatives of a network in the event are large expressions, evaluated
        # once per expansion; compiled without it they took 166 s at order 4 (the comet's altitude
        # network, 35 derivatives), in compact mode 10 s (order 6, 84 derivatives: 40 s)
        cf = hy.cfunc(exprs, vars=list(system.state_vars) + [tv], compact_mode=True)
        return EventTaylor(args=args, cfunc=cf, targets=np.array(targets), inv_fact=np.array(inv), order=order)

    obj, _ = cache.get(key, build)
    return obj


def substitution_rows(et: EventTaylor, system: System, expanded: list[str], state_polys: np.ndarray,
                      n_vars: int, dt_var: int | None, order: int) -> np.ndarray:
    """Inner polynomials (deviations, no constant) of each event argument over ``basis(n_vars, order)``.

    ``state_polys`` are the states as polynomials (constant included; it is dropped here);
    expanded parameters are the identity in their own variable; time is ``dt_var`` (or
    constant if ``dt_var`` is None).
    """
    b = basis(n_vars, order)
    rows = np.zeros((len(et.args), b.n_terms))
    for r, a in enumerate(et.args):
        if a == "t":
            if dt_var is not None:
                rows[r] = b.unit(dt_var)
        elif a in system.state_names:
            rows[r] = state_polys[system.state_names.index(a)]
            rows[r, 0] = 0.0
        else:
            rows[r] = b.unit(expanded.index(a))
    return rows
