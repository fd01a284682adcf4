"""Multivariate Taylor coefficients of the flow from univariate jets along directions.

The order-``k`` variational equations w.r.t. ``m`` variables have ``n C(m+k, k)``
components, and heyoka's symbolic formulation and decomposition of them dominates the cost
of a large neural system. Along one direction ``v`` the flow ``x(t; x0 + s v)`` needs the
variational equations w.r.t. a single variable ``s`` only (``n (k+1)`` components: a
fraction of the symbolic work). Its jet ``d^j x / ds^j`` is the homogeneous degree-``j`` part
of the multivariate Taylor polynomial evaluated at ``v``:

    (1/j!) d^j x/ds^j (0)  =  sum_{|a| = j}  c_a v^a.

Evaluated along the ``C(m+k-1, k)`` directions of the simplex lattice ``{i : |i| = k}`` (scaled
to unit length) these
equations determine every ``c_a`` (the lattice is unisolvent for homogeneous polynomials of
degree ``k``, and overdetermined, full rank, for lower degrees): Griewank, Utke & Walther,
*Evaluating higher derivative tensors by forward propagation of univariate Taylor series*,
Math. Comp. 69 (2000). The recovery is a small least-squares solve per degree with condition
numbers of ~1 (degree 1) to ~1e2 (degree 4), so the order-``k`` coefficients carry ~1e2 ulps
of their degree's scale; after the event inversion, whose compositions cancel large terms,
measured errors are ~1e-12 of the largest order-4 ETT coefficient (~1e-14 for the
``multivariate`` method): far below any truncation error, and the lower orders that carry
the map's value stay at ~1e-15.

Parameters enter the same way: the dynamics see ``p + s * w`` (``w`` the direction's
parameter part, a runtime parameter), and the initial state ``x0 + s * v_x``. Directions run
in heyoka's batch mode, SIMD-width at a time. Time Taylor coefficients at the final instant
give the ``(d, dt)`` polynomials exactly as in the multivariate formulation.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from ._cache import IntegratorCache
from ._polynomial import basis
from ._system import System

__all__ = ["DirectionalIntegrator", "directional_integrator", "lattice", "recovery_matrices", "DirectionalFlow"]


def lattice(m: int, k: int) -> np.ndarray:
    """The simplex lattice ``{i in N^m : |i| = k}`` scaled to unit length, ``(C(m+k-1, k), m)``.

    Unit length balances the jets' magnitudes across directions; it cuts the condition number
    of the degree-4 recovery from ~3e2 to ~8e1 (m = 4) at no cost.
    """
    b = basis(m, k)
    dirs = b.exponents[b.degree_slices[k]].astype(np.float64)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


@functools.lru_cache(maxsize=32)
def recovery_matrices(m: int, k: int) -> tuple:
    """For each degree ``j = 1..k``: the pseudo-inverse mapping the lattice jets to ``c_a``, ``|a| = j``."""
    b = basis(m, k)
    dirs = lattice(m, k)
    out = [None]
    for j in range(1, k + 1):
        A = b.exponents[b.degree_slices[j]]
        V = np.prod(dirs[:, None, :] ** A[None, :, :], axis=2)
        out.append(np.linalg.pinv(V, rcond=1e-13))
    return tuple(out)


@dataclass
class DirectionalIntegrator:
    ta: object  # heyoka taylor_adaptive_batch
    n_orig: int
    order: int
    names: list[str]
    s_index: int  # parameter index of the curve variable s
    w_index: dict[str, int]  # expanded parameter -> parameter index of its direction component
    slices: list  # state slice of the order-j jets, j = 0..order
    batch: int
    formulate_seconds: float = 0.0
    compile_seconds: float = 0.0


def directional_integrator(system: System, names: list[str], order: int, cache: IntegratorCache,
                           options_key: tuple, kwargs: dict) -> tuple[DirectionalIntegrator, str]:
    import heyoka as hy

    npar = len(system.par_values)
    par_names = [n for n in names if n not in system.state_names]
    s_index = npar
    w_index = {p: npar + 1 + i for i, p in enumerate(par_names)}
    batch = int(hy.recommended_simd_size())
    key = system.structure_key("directional", names, order, batch, options_key)

    def build():
        t = time.perf_counter()
        s = hy.par[s_index]
        subs = {hy.par[system.par_names.index(p)]: hy.par[system.par_names.index(p)] + s * hy.par[w_index[p]]
                for p in par_names}
        ode = [(x, hy.subs(f, subs) if subs else f) for x, f in system.ode]
        vsys = hy.var_ode_sys(ode, [s], order=order)
        t1 = time.perf_counter()
        ta = hy.taylor_adaptive_batch(vsys, np.zeros((system.n_states, batch)), **kwargs)
        slices = [ta.get_vslice(order=j) for j in range(order + 1)]
        return DirectionalIntegrator(ta=ta, n_orig=system.n_states, order=order, names=list(names),
                                     s_index=s_index, w_index=w_index, slices=slices, batch=batch,
                                     formulate_seconds=t1 - t, compile_seconds=time.perf_counter() - t1)

    return cache.get(key, build)


class DirectionalFlow:
    """The flow's expansion at the current time, from lattice-direction jets."""

    def __init__(self, system: System, di: DirectionalIntegrator, problem):
        self.system = system
        self.problem = problem
        self.di = di
        m, k = len(di.names), di.order
        self.m, self.k = m, k
        self.scales = np.ones(m) if problem.scales is None else np.asarray(problem.scales, dtype=np.float64)
        self.dirs = lattice(m, k)  # in scaled variables d / scales
        self.pinv = recovery_matrices(m, k)
        n_dir = len(self.dirs)
        self.n_batches = -(-n_dir // di.batch)
        self.time = problem.t0
        self._init_batches()

    def _init_batches(self):
        di, sysm, pb = self.di, self.system, self.problem
        n, B = di.n_orig, di.batch
        ta = di.ta
        n_par = ta.pars.shape[0]
        base = np.zeros(n_par)
        base[: min(n_par, len(pb.pars))] = pb.pars[:n_par]
        self.batches = []
        for b in range(self.n_batches):
            idx = np.arange(b * B, (b + 1) * B) % len(self.dirs)  # pad with repeats
            v = self.dirs[idx] * self.scales[None, :]  # (B, m) physical directions
            st = np.zeros(ta.state.shape)
            st[:n] = pb.x0[:, None]
            first = np.zeros((n, B))
            pars = np.repeat(base[:, None], B, axis=1)
            for j, name in enumerate(di.names):
                if name in sysm.state_names:
                    first[sysm.state_names.index(name)] = v[:, j]
                elif di.w_index[name] < n_par:
                    pars[di.w_index[name]] = v[:, j]
            st[di.slices[1]] = first
            self.batches.append([st, pars, np.full(B, pb.t0)])

    def propagate_to(self, t: float) -> None:
        import heyoka as hy

        ta = self.di.ta
        tcs = []
        for bstate in self.batches:
            st, pars, times = bstate
            ta.state[:] = st
            ta.pars[:] = pars
            ta.set_time(times)
            ta.propagate_until(t)
            res = ta.propagate_res
            if any(r[0] != hy.taylor_outcome.time_limit for r in res):
                from ._errors import NumericalError

                raise NumericalError(f"{self.problem.where_dynamics} the directional variational integration "
                                     f"stopped before t = {t:.17g}: {[r[0] for r in res]}")
            ta.step(max_delta_t=[0.0] * self.di.batch, write_tc=True)
            bstate[0] = ta.state.copy()
            bstate[2] = ta.time.copy()
            tcs.append(ta.tc.copy())
        self.time = t
        self._tc = np.concatenate(tcs, axis=2)[:, :, : len(self.dirs)]  # (n_eq, order+1, n_dir)

    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self._tc)))

    def state_polys(self) -> np.ndarray:
        """States as polynomials in ``d`` over ``basis(m, k)``."""
        tc = self._tc
        jets = np.stack([tc[self.di.slices[j], 0, :].T / math.factorial(j) for j in range(self.k + 1)])
        return self._recover(jets, self.k)

    def state_time_polys(self) -> np.ndarray:
        """States as polynomials in ``(d, dt)`` over ``basis(m + 1, k)``."""
        m, k = self.m, self.k
        big = basis(m + 1, k)
        X = np.zeros((self.di.n_orig, big.n_terms))
        tc = self._tc
        for i in range(k + 1):  # power of dt
            sub = basis(m, k - i)
            jets = np.stack([tc[self.di.slices[j], i, :].T / math.factorial(j) for j in range(k - i + 1)])
            # recover degree <= k - i in d with the order-k lattice (unisolvent for all lower degrees)
            coeffs = self._recover(jets, k - i)
            ex = np.hstack([sub.exponents, np.full((sub.n_terms, 1), i)])
            X[:, big.index(ex)] = coeffs
        return X

    def _recover(self, jets: np.ndarray, top: int) -> np.ndarray:
        """Coefficients of degree <= ``top`` from ``jets[j]`` (n_dir, n_out), the degree-j jets."""
        b = basis(self.m, self.k)
        sub = basis(self.m, top)
        out = np.zeros((jets.shape[2], sub.n_terms))
        out[:, 0] = jets[0].mean(axis=0)
        inv_scale = 1.0 / np.prod(self.scales[None, :] ** b.exponents, axis=1)
        for j in range(1, top + 1):
            sl = b.degree_slices[j]
            out[:, sub.degree_slices[j]] = (self.pinv[j] @ jets[j]).T * inv_scale[sl]
        return out
