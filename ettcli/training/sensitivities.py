"""Gradients of the trajectory loss with respect to trainable parameters.

The loss of a data-driven neural ODE (the paper's Methods, "Data-driven training") over
consecutive observation pairs ``(t_i, x_i) -> (t_{i+1}, x_{i+1})`` is

    L = sum_i || (Phi(t_{i+1}; x_i, theta) - x_{i+1}) / s ||^2,        s: per-state scales.

Two ways to its gradient, both on heyoka batch integrators (one pair per SIMD lane, each
lane to its own final time):

* **forward sensitivities**: the first-order variational equations w.r.t. ``theta``
  (``n + n P`` equations) integrated forward; ``dL/dtheta = sum_i 2 r_i . S_i / s``;
* **Taylor adjoint** (the paper's): the state forward to ``t_{i+1}``, then the augmented
  system ``x' = f, a' = -a^T df/dx, lambda' = -a^T df/dtheta`` (``2n + P`` equations)
  backward from ``a(t_{i+1}) = 2 r_i / s``, ``lambda(t_{i+1}) = 0``; ``dL_i/dtheta = lambda(t_i)``
  (the sign: integrating ``-a^T df/dtheta`` backward accumulates ``+int a^T df/dtheta dt``).

Forward sensitivities cost grows like ``n P``, the adjoint like ``2n + P``: the adjoint wins
beyond a few dozen parameters (``bench/train.py`` measures where).
"""

from __future__ import annotations

import numpy as np

from ..engine.cache import IntegratorCache
from ..engine.integrators import _options_key
from ..errors import TrainingDiverged
from ..model.system import System

__all__ = ["ForwardSensitivity", "AdjointSensitivity", "TrajectoryLoss"]


def _kwargs(system: System, tol: float) -> dict:
    """heyoka's keyword arguments: ``system``'s integrator options at the training tolerance ``tol``."""
    return system.options.kwargs(tol)


def _lanes(n: int, B: int):
    for s in range(0, n, B):
        idx = np.arange(s, s + B)
        valid = idx < n
        yield np.where(valid, idx, n - 1), valid


class _Base:
    def __init__(self, system: System, trainable: list[int], scale: np.ndarray, tol: float,
                 cache: IntegratorCache):
        import heyoka as hy

        self.system = system
        self.trainable = list(trainable)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.tol = tol
        self.cache = cache
        self.B = int(hy.recommended_simd_size())
        self.n = system.n_states
        key = system.structure_key("train-plain", self.B, tol, _options_key(system))
        self.plain = cache.get(key, lambda: hy.taylor_adaptive_batch(system.ode, np.zeros((self.n, self.B)),
                                                                     **_kwargs(system, tol)))[0]

    def _set_pars(self, ta, pars_full):
        npar = ta.pars.shape[0]
        p = np.zeros(npar)
        k = min(npar, len(pars_full))
        p[:k] = pars_full[:k]
        ta.pars[:] = np.repeat(p[:, None], self.B, axis=1)

    def _check(self, ta, where: str):
        import heyoka as hy

        for r in ta.propagate_res:
            if r[0] != hy.taylor_outcome.time_limit:
                raise TrainingDiverged(f"the model's integration failed ({r[0]}) {where}: the network may have "
                                       "diverged; lower training.learning_rate or check the data")

    def predict(self, pars_full, t0, x0, t1) -> np.ndarray:
        """``Phi(t1; x0)`` for each pair, ``(N, n)``."""
        ta = self.plain
        out = np.empty((len(t0), self.n))
        self._set_pars(ta, pars_full)
        for idx, valid in _lanes(len(t0), self.B):
            ta.state[:] = x0[idx].T
            ta.set_time(t0[idx].astype(np.float64))
            ta.propagate_until(t1[idx].astype(np.float64))
            self._check(ta, "in a loss evaluation")
            out[idx[valid]] = ta.state[:, valid].T
        return out

    def loss(self, pars_full, t0, x0, t1, x1) -> float:
        r = (self.predict(pars_full, t0, x0, t1) - x1) / self.scale
        return float(np.sum(r * r))


class ForwardSensitivity(_Base):
    """Loss gradients from the first-order variational equations w.r.t. the trainable parameters."""

    def __init__(self, system, trainable, scale, tol, cache):
        import heyoka as hy

        super().__init__(system, trainable, scale, tol, cache)
        key = system.structure_key("train-forward", self.trainable, self.B, tol, _options_key(system))

        def build():
            vsys = hy.var_ode_sys(system.ode, [hy.par[j] for j in self.trainable], order=1)
            return hy.taylor_adaptive_batch(vsys, np.zeros((self.n, self.B)), **_kwargs(system, tol))

        self.ta = cache.get(key, build)[0]

    def value_and_grad(self, pars_full, t0, x0, t1, x1) -> tuple[float, np.ndarray]:
        ta, n, P = self.ta, self.n, len(self.trainable)
        loss, grad = 0.0, np.zeros(P)
        self._set_pars(ta, pars_full)
        for idx, valid in _lanes(len(t0), self.B):
            st = np.zeros(ta.state.shape)
            st[:n] = x0[idx].T
            ta.state[:] = st
            ta.set_time(t0[idx].astype(np.float64))
            ta.propagate_until(t1[idx].astype(np.float64))
            self._check(ta, "in a gradient evaluation")
            xf = ta.state[:n]
            S = ta.state[n:].reshape(n, P, self.B)
            r = ((xf - x1[idx].T) / self.scale[:, None]) * valid[None, :]
            loss += float(np.sum(r * r))
            grad += 2.0 * np.einsum("cb,cjb->j", r / self.scale[:, None], S)
        return loss, grad


class AdjointSensitivity(_Base):
    """Loss gradients by the paper's Taylor adjoint: forward state, backward adjoint."""

    def __init__(self, system, trainable, scale, tol, cache):
        import heyoka as hy

        super().__init__(system, trainable, scale, tol, cache)
        key = system.structure_key("train-adjoint", self.trainable, self.B, tol, _options_key(system))
        n, P = self.n, len(self.trainable)

        def build():
            a = hy.make_vars(*[f"ett_adj_{i}" for i in range(n)])
            a = list(a) if isinstance(a, list) else [a]
            lam = hy.make_vars(*[f"ett_lam_{j}" for j in range(P)])
            lam = list(lam) if isinstance(lam, list) else [lam]
            # s = a . f; its gradient w.r.t. (x, theta) is a^T df/dx, a^T df/dtheta (reverse mode)
            s = hy.sum([ai * fi for ai, fi in zip(a, system.rhs)])
            args = list(system.state_vars) + [hy.par[j] for j in self.trainable]
            grad = hy.diff_tensors([s], diff_args=args, diff_order=1).gradient
            ode = list(zip(system.state_vars, system.rhs))
            ode += [(ai, -g) for ai, g in zip(a, grad[:n])]
            ode += [(lj, -g) for lj, g in zip(lam, grad[n:])]
            return hy.taylor_adaptive_batch(ode, np.zeros((2 * n + P, self.B)), **_kwargs(system, tol))

        self.ta = cache.get(key, build)[0]

    #: The backward integration rebuilds the state from Phi(t1); where the flow contracts it is
    #: unstable and the gradient degrades silently (a review: 2.7e-5 relative at a decay rate of
    #: 20 over 1.7 time units, a failed integration at 40, while forward sensitivities held 1e-7).
    #: The rebuilt state must return to the pair's start within this fraction of the state's
    #: scale; else forward sensitivities take over (for this and every later gradient).
    RECONSTRUCTION_TOLERANCE = 1e-8

    def value_and_grad(self, pars_full, t0, x0, t1, x1) -> tuple[float, np.ndarray]:
        import heyoka as hy

        if getattr(self, "_forward", None) is not None:
            return self._forward.value_and_grad(pars_full, t0, x0, t1, x1)
        n, P = self.n, len(self.trainable)
        xf = self.predict(pars_full, t0, x0, t1)
        r = (xf - x1) / self.scale
        loss = float(np.sum(r * r))
        ta = self.ta
        self._set_pars(ta, pars_full)
        grad = np.zeros(P)
        for idx, valid in _lanes(len(t0), self.B):
            st = np.zeros(ta.state.shape)
            st[:n] = xf[idx].T
            st[n : 2 * n] = (2.0 * r[idx] / self.scale).T * valid[None, :]
            ta.state[:] = st
            ta.set_time(t1[idx].astype(np.float64))
            ta.propagate_until(t0[idx].astype(np.float64))
            ok = all(res[0] == hy.taylor_outcome.time_limit for res in ta.propagate_res)
            drift = (np.abs(ta.state[:n] - x0[idx].T) / np.maximum(np.abs(x0[idx].T), self.scale[:, None]))[:, valid]
            if not ok or not np.all(drift <= self.RECONSTRUCTION_TOLERANCE):
                return self._switch_to_forward(pars_full, t0, x0, t1, x1, drift if ok else None)
            grad += ta.state[2 * n :].sum(axis=1)
        return loss, grad

    def _switch_to_forward(self, pars_full, t0, x0, t1, x1, drift):
        import logging

        why = ("failed" if drift is None else
               f"returned {float(np.max(drift)):.2g} of the state's scale away from the start")
        logging.getLogger("ett").warning(
            "training.gradient: the adjoint's backward integration %s (the dynamics contract: rebuilding the state "
            "backward amplifies its errors); using forward sensitivities from here on (training.gradient: forward "
            "chooses them from the start)", why)
        self._forward = ForwardSensitivity(self.system, self.trainable, self.scale, self.tol, self.cache)
        return self._forward.value_and_grad(pars_full, t0, x0, t1, x1)


def TrajectoryLoss(system, trainable, scale, tol, cache, method: str):
    """The gradient engine: ``forward``, ``adjoint`` or ``auto``.

    ``auto`` takes forward sensitivities while ``P n < 100`` (P parameters, n states) and the
    adjoint beyond: bench/train.py measured them equal near P = 50 for n = 2, the adjoint 1.6x
    ahead at 252 parameters and 2x at 1,002."""
    if method == "auto":
        method = "forward" if len(trainable) * system.n_states < 100 else "adjoint"
    cls = ForwardSensitivity if method == "forward" else AdjointSensitivity
    return cls(system, trainable, scale, tol, cache), method
