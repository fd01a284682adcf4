"""Backward Generation of Optimal Examples (BGOE) for mass-optimal thrusting.

Given a case whose dynamics contain a throttle parameter ``u`` and a thrust-direction
parameter vector ``i`` (entering as ``(k(x) u) i`` in the velocity equations, as
``cases/comet_67p/descent.yaml``), this builds Pontryagin's necessary conditions for the
mass-optimal problem with free final time and free final mass, with a **logarithmic-barrier
homotopy** of the cost (Bertrand & Epenoy 2002):

    J = int  q(x) (u - eps log(u (1 - u))) dt,   q = the mass flow at full throttle,

so that the optimal throttle is a smooth function of the switching function instead of
bang-bang (eps -> 0 recovers bang-bang). With the Hamiltonian
``H = lambda . f(x, u, i) + q (u - eps log(u (1 - u)))`` (costate lambda, lambda_0 = 1):

* thrust direction ``i* = -lambda_v / |lambda_v|`` (lambda_v: the costates of the states
  whose right-hand sides contain i);
* switching function ``S = 1 + (d(lambda . f)/du at i*) / q`` and the minimiser of H over
  u in (0, 1): ``u* = 2 eps / (S + 2 eps + sqrt(S^2 + 4 eps^2))``;
* costate equations ``lambda' = -dH/dx`` by heyoka's symbolic differentiation, with u, i
  substituted by u*, i* afterwards (valid: dH/du = 0 at u*, and |i| = 1 does not depend on
  x).

At the final time the state is the target (with a final mass drawn uniformly from a range),
``lambda_m(tf) = 0`` (free final mass) and ``lambda_r(tf)`` random; ``lambda_v(tf) = s n``
with ``n`` a random unit vector and ``s > 0`` solved so that ``H(tf) = 0`` (free final time).
State and costate are then integrated **backwards** together (heyoka batch mode), and every
grid point of an arc, up to the first one that leaves the region of interest, is a pair
(state -> optimal control (u*, i*)). The pairs go to HDF5 in chunks (``inputs``,
``outputs``, ``costates``, ``arc``, ``t``), with the problem and seed as attributes.
"""

from __future__ import annotations

import bisect
import contextlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import Field

from ..atomic import atomic_path
from ..errors import InputError, NumericalError
from ..io.config import MAX_SEED, Strict
from ..model.expressions import parse

__all__ = ["BgoeSpec", "BgoeProblem", "build_problem", "generate", "spec_json"]


class BgoeSpec(Strict):
    """The generator's options (``training.data.generator`` with ``kind: bgoe``, or Python)."""

    kind: Literal["bgoe"] = "bgoe"
    throttle: str  # the case parameter that is the throttle, in (0, 1)
    direction: list[str] = Field(min_length=1)  # the case parameters that are the unit thrust direction
    mass: str  # the mass state
    mass_flow: str  # expression: the mass flow (cost rate) at full throttle, e.g. Tmax/(Isp*g0)
    target: dict[str, float]  # final values of every state but the mass
    final_mass: tuple[float, float]  # final mass drawn uniformly in [low, high]
    duration: float  # how long each arc is integrated backwards from tf
    epsilon: float = 0.1  # barrier weight of the homotopy
    points_per_arc: int = 100  # grid points (pairs) per arc, tf included
    costate_std: float = Field(1.0, gt=0)  # std of each lambda_r(tf) component (non-velocity, non-mass costates)
    scale_max: float = Field(1e6, gt=0)  # largest |lambda_v(tf)| searched for H(tf) = 0
    region: Optional[str] = None  # expression > 0 inside the region of interest (None: everywhere)
    arcs: int = Field(100, ge=1)
    seed: int = Field(1, ge=0, le=MAX_SEED)
    # arcs integrated together: > 1, heyoka's batch (SIMD) integrator, its lanes refilled as arcs
    # end, stepped from Python (heyoka's step holds the GIL: threads do not add); 1, one arc at a
    # time in heyoka's scalar integrator, whose propagation releases the GIL (threads do add)
    batch: int = Field(4, ge=1, le=64)
    tolerance: Optional[float] = Field(None, gt=0, lt=1)  # integrator tolerance (default: machine epsilon)


@dataclass
class BgoeProblem:
    """The compiled Pontryagin system of a case: 2n variables (states, then costates)."""

    spec: BgoeSpec
    state_names: list[str]
    par_values: np.ndarray  # the case's parameters (throttle and direction unused)
    ode: list  # (variable, rhs) pairs of the state-costate system, u and i substituted
    hamiltonian: object  # H(x, lambda) at the optimal control
    controls: list  # [u*, i*_1, ...] as expressions of (x, lambda)
    region: object | None
    velocity: list[int] = field(default_factory=list)  # indices of the states whose rhs holds i
    h_free: object = None  # H(x, lambda; u, i) with u, i the case's parameters (for checks)
    data_sha256: dict = field(default_factory=dict)  # the files the system was built from (gravity)
    _cf: object = None

    @property
    def n(self) -> int:
        return len(self.state_names)

    def evaluate(self, Y: np.ndarray) -> np.ndarray:
        """(N, 2n) state-costates -> (N, 2 + len(controls)): H, region (or 1), u*, i*."""
        Y = np.atleast_2d(Y)
        kw = {"pars": np.repeat(self.par_values[:self._cf.nparams, None], len(Y), 1)} if self._cf.nparams else {}
        return self._cf(np.ascontiguousarray(Y.T), **kw).T


def _is_zero(e) -> bool:
    """Whether heyoka printed the (simplified) expression ``e`` as zero."""
    return str(e) in ("0", "0.0000000000000000")


def _target_states(system, spec: BgoeSpec) -> np.ndarray:
    """The target state at either end of the final-mass range, ``(n_states, 2)``: where the
    spec's checks evaluate the field, the mass flow and the thrust."""
    return np.array([[spec.target[s] if s != spec.mass else m for s in system.state_names]
                     for m in spec.final_mass]).T


def _spec_error(where: str, msg: str):
    return InputError(where, msg)


def build_problem(case, spec: BgoeSpec, where: str = "training.data.generator") -> BgoeProblem:
    """Pontryagin's state-costate system for ``case`` (a LoadedCase) and ``spec``."""
    import heyoka as hy

    from ..io.case_system import build_system

    system = build_system(case, need_weights=False)  # e.g. the network being cloned: not in the dynamics
    if system.resolver.net_outputs:  # networks in the dynamics: their weights are needed
        system = build_system(case)
    names = system.state_names
    pars = system.par_names
    for key, p in [("throttle", spec.throttle)] + [(f"direction[{k}]", d) for k, d in enumerate(spec.direction)]:
        if p not in pars:
            raise _spec_error(case.at(f"{where}.{key}"), f"{p!r} is not a parameter of the case; parameters are "
                                                          f"{', '.join(case.model.parameters)}")
    if spec.mass not in names:
        raise _spec_error(case.at(f"{where}.mass"), f"{spec.mass!r} is not a state; states are {', '.join(names)}")
    missing = [s for s in names if s != spec.mass and s not in spec.target]
    if missing:
        raise _spec_error(case.at(f"{where}.target"), f"no target value for state(s) {missing}; give every state "
                                                       f"but the mass ({spec.mass})")
    if spec.mass in spec.target:
        raise _spec_error(case.at(f"{where}.target.{spec.mass}"), f"got {spec.target[spec.mass]!r} for the mass, whose "
                                                                   "final value is drawn from final_mass; remove it")
    extra = [s for s in spec.target if s not in names]
    if extra:
        raise _spec_error(case.at(f"{where}.target.{extra[0]}"), f"{extra[0]!r} is not a state; states are "
                                                                  f"{', '.join(names)}")
    if spec.throttle in spec.direction:
        raise _spec_error(case.at(f"{where}.throttle"), f"{spec.throttle!r} is also a direction parameter; the "
                                                         "throttle and the thrust direction are different parameters")
    if not (0 < spec.final_mass[0] <= spec.final_mass[1]):
        raise _spec_error(case.at(f"{where}.final_mass"), f"got {list(spec.final_mass)}; give [low, high] with "
                                                           "0 < low <= high")
    if not 0 < spec.epsilon <= 1:
        raise _spec_error(case.at(f"{where}.epsilon"), f"got {spec.epsilon!r}; the barrier weight must be in (0, 1]")
    if not spec.duration > 0:
        raise _spec_error(case.at(f"{where}.duration"), f"got {spec.duration!r}; must be > 0 (integrated backwards)")
    if spec.points_per_arc < 2:
        raise _spec_error(case.at(f"{where}.points_per_arc"), f"got {spec.points_per_arc}; need at least 2")
    x = system.state_vars
    lam = list(hy.make_vars(*[f"lambda_{s}" for s in names]))
    u = hy.par[pars.index(spec.throttle)]
    i_par = [hy.par[pars.index(d)] for d in spec.direction]
    q = system.resolver.expression(parse(spec.mass_flow, case.at(f"{where}.mass_flow")))
    f = system.rhs
    dependent = lambda e, p: not _is_zero(hy.diff(e, p))  # noqa: E731
    im = names.index(spec.mass)
    entered = [k for k, e in enumerate(f) if any(dependent(e, p) for p in i_par)]
    if im in entered:
        raise _spec_error(case.at(f"{where}.mass"), f"{spec.mass!r} is a state whose right-hand side holds the thrust "
                                                     "direction (a velocity); name the mass")
    # velocity[j]: the one equation direction[j] enters (in the direction's order: i*_j pairs with it)
    velocity = []
    for j, p in enumerate(i_par):
        eqs = [k for k, e in enumerate(f) if dependent(e, p)]
        if len(eqs) != 1 or eqs[0] in velocity:
            raise _spec_error(case.at(f"{where}.direction[{j}]"),
                              f"{spec.direction[j]!r} enters the right-hand sides of {[names[k] for k in eqs]}; BGOE "
                              "needs each direction component to enter one velocity equation of its own, as (k u) i")
        velocity.append(eqs[0])
    if not any(dependent(e, u) for e in f):
        raise _spec_error(case.at(f"{where}.throttle"), f"the parameter {spec.throttle!r} enters no right-hand side; "
                                                         "name the throttle of the dynamics' thrust term")
    if not dependent(f[im], u):
        raise _spec_error(case.at(f"{where}.mass"), f"the right-hand side of {spec.mass!r} does not depend on the "
                                                     f"throttle {spec.throttle!r}; name the mass, whose rate is the "
                                                     "mass flow times the throttle")
    _check_thrust_form(system, spec, f, u, i_par, velocity, case, where)
    lam_f = hy.sum([l * e for l, e in zip(lam, f)])
    H0 = _hamiltonian(lam, f, q, u, spec.epsilon)
    lv = [lam[k] for k in velocity]
    norm = hy.sqrt(hy.sum([l * l for l in lv]))
    i_star = [-l / norm for l in lv]
    sub_i = dict(zip(i_par, i_star))
    B = hy.subs(hy.diff(lam_f, u), sub_i)
    S = 1.0 + B / q
    eps = spec.epsilon
    u_star = 2.0 * eps / (S + 2.0 * eps + hy.sqrt(S * S + 4.0 * eps * eps))
    sub = {**sub_i, u: u_star}
    rhs_x = [hy.subs(e, sub) for e in f]
    rhs_l = [hy.subs(-e, sub) for e in _state_gradient(case, system, H0, lam, q, spec, x)]
    H = hy.subs(H0, sub)
    region = None
    if spec.region is not None:
        region = system.resolver.expression(parse(spec.region, case.at(f"{where}.region")))
        if not hy.get_variables(region):
            raise _spec_error(case.at(f"{where}.region"), f"{spec.region!r} does not depend on the state; give an "
                                                           "expression of the state that is > 0 inside the region, or "
                                                           "remove 'region'")
    _check_at_target(system, spec, x, q, region, case, where)
    controls = [u_star, *i_star]
    prob = BgoeProblem(spec=spec, state_names=names, par_values=system.par_values.copy(),
                       ode=list(zip(list(x) + lam, rhs_x + rhs_l)), hamiltonian=H, controls=controls, region=region,
                       velocity=velocity, h_free=H0, data_sha256=dict(system.data_sha256))
    outs = [H, region if region is not None else hy.expression(1.0), *controls]
    prob._cf = hy.cfunc(outs, vars=list(x) + lam, compact_mode=True)
    return prob


def _hamiltonian(lam: list, f: list, q, u, eps: float):
    """``H = lambda . f + q (u - eps log(u (1 - u)))``: the barrier homotopy's Hamiltonian."""
    import heyoka as hy

    return hy.sum([l * e for l, e in zip(lam, f)]) + q * (u - eps * hy.log(u * (1.0 - u)))


def _state_gradient(case, system, H0, lam: list, q, spec: BgoeSpec, x: list) -> list:
    """``dH0/dx`` (one expression per state), u and i still free.

    Without a mascon field in the dynamics (or with dynamics from a Hamiltonian, or rebuilt
    dynamics that differ from the system's once the field is put back): heyoka's symbolic
    differentiation of ``H0``. With one: the chain rule through the field, its gravity-gradient term in closed form
    (:func:`ettcli.model.gravity.mascon_hessian_product`), which has ~4x fewer products of
    two series per mascon than differentiating the field's expressions (on the comet case's
    262-mascon system, measured: bench/bgoe.py). The dynamics are rebuilt with the gravity
    names as variables ``G`` (``f_G``); with ``H_G = lambda . f_G + q (u - eps log(u (1 - u)))``,

        dH/dx_i = dH_G/dx_i + sum_d [psi^T dg/dp + (dH_G/dU) g]_d dp_d/dx_i,   psi = dH_G/dG,

    then ``G`` is replaced by the field (``p``: the gravity block's position expressions;
    ``dU/dp = g``)."""
    import heyoka as hy

    from ..io.case_system import build_system, gravity_symbol
    from ..model.gravity import mascon_hessian_product

    res = system.resolver
    if res.gravity_field is None or case.model.hamiltonian is not None:
        return [hy.diff(H0, xi) for xi in x]  # no field; or dynamics from a Hamiltonian, with the field in it
    sym = build_system(case, need_weights=bool(res.net_outputs), gravity_symbols=True)
    g = case.model.gravity
    back = {gravity_symbol(n): res.values[n] for n in g.names}
    # the chain rule holds only if the rebuilt dynamics use the field and are the system's once it
    # is put back (a check, not an assumption: a form of the dynamics not written with the
    # gravity names, as a Hamiltonian's derivatives are, would lose the field's gradient); else
    # the field is used elsewhere (e.g. the mass flow) or not in that form: plain differentiation
    if sym.resolver.gravity_field is None or any(hy.subs(a, back) != b for a, b in zip(sym.rhs, system.rhs)):
        return [hy.diff(H0, xi) for xi in x]
    G = {n: hy.expression(gravity_symbol(n)) for n in g.names}
    pos, gm, point = sym.resolver.gravity_field
    H_G = _hamiltonian(lam, sym.rhs, q, hy.par[system.par_names.index(spec.throttle)], spec.epsilon)
    psi = [hy.diff(H_G, G[n]) for n in g.acceleration]
    grad_p = mascon_hessian_product(pos, gm, point, psi)
    if g.potential is not None:
        dU = hy.diff(H_G, G[g.potential])
        if not _is_zero(dU):
            grad_p = [grad_p[d] + dU * G[g.acceleration[d]] for d in range(3)]
    out = []
    for xi in x:
        terms = [hy.diff(H_G, xi)]
        for d in range(3):
            dp = hy.diff(point[d], xi)
            if not _is_zero(dp):
                terms.append(grad_p[d] * dp)
        out.append(hy.subs(hy.sum(terms), back))
    return out


def _check_thrust_form(system, spec: BgoeSpec, f: list, u, i_par: list, velocity: list, case, where: str) -> None:
    """The controls enter as Pontryagin's closed forms assume, or the spec is refused: every
    right-hand side linear in the throttle and in the direction, and the velocity equations'
    direction terms ``K i_j`` with one ``K = k u``, positive at the target (checked at either end
    of the final-mass range, the throttle at 1/2). Otherwise ``i* = -lambda_v/|lambda_v|`` and
    the throttle's closed form are not the minimiser of H: a thrust written as the exhaust's
    direction (``- k u i``) would make ``i*`` maximise it, a throttle entering as ``u**2`` the
    closed form wrong, with nothing else to notice."""
    import heyoka as hy

    for k, e in enumerate(f):
        name = system.state_names[k]
        if not _is_zero(hy.diff(hy.diff(e, u), u)):
            raise _spec_error(case.at(f"{where}.throttle"), f"the right-hand side of {name!r} is not linear in the "
                                                             f"throttle {spec.throttle!r}; BGOE's optimal throttle "
                                                             "needs the thrust (k u) i and the mass flow q u")
        for j, p in enumerate(i_par):
            if any(not _is_zero(hy.diff(hy.diff(e, p), r)) for r in i_par):
                raise _spec_error(case.at(f"{where}.direction[{j}]"),
                                  f"the right-hand side of {name!r} is not linear in the direction {spec.direction[j]!r}; "
                                  "BGOE's optimal direction needs the thrust as (k u) i")
    K = [hy.diff(f[velocity[j]], p) for j, p in enumerate(i_par)]
    cf = hy.cfunc(K, vars=list(system.state_vars))
    Y = _target_states(system, spec)
    P = np.repeat(system.par_values[:, None], Y.shape[1], 1)
    P[system.par_names.index(spec.throttle)] = 0.5
    v = cf(np.ascontiguousarray(Y), **({"pars": np.ascontiguousarray(P[:cf.nparams])} if cf.nparams else {}))
    if not (np.all(np.isfinite(v)) and np.all(v > 0)):
        j = int(np.argmin(np.where(np.isfinite(v), v, -np.inf).min(axis=1)))
        raise _spec_error(case.at(f"{where}.direction[{j}]"),
                          f"the thrust's coefficient of {spec.direction[j]!r} is {v[j].min():.6g} at the target; "
                          "BGOE's optimal direction -lambda_v/|lambda_v| needs the thrust +(k u) i with k > 0 (i the "
                          "thrust's direction, not the exhaust's)")
    if not np.allclose(v, v[:1], rtol=1e-12, atol=0.0):
        raise _spec_error(case.at(f"{where}.direction"), f"the thrust's coefficients of {spec.direction} differ at the "
                                                          f"target ({', '.join(f'{c:.6g}' for c in v[:, 0])}); BGOE "
                                                          "needs one magnitude (k u) times the unit direction i")


def _check_at_target(system, spec: BgoeSpec, x: list, q, region, case, where: str) -> None:
    """Before any arc: the mass flow is positive and finite, and the target lies in the region,
    at the target with either end of the final-mass range (one small compiled function)."""
    import heyoka as hy

    outs = [q] + ([region] if region is not None else [])
    cf = hy.cfunc(outs, vars=list(x))
    Y = _target_states(system, spec)
    kw = {"pars": np.repeat(system.par_values[:cf.nparams, None], Y.shape[1], 1)} if cf.nparams else {}
    v = cf(np.ascontiguousarray(Y), **kw)
    if not (np.all(np.isfinite(v[0])) and np.all(v[0] > 0)):
        raise _spec_error(case.at(f"{where}.mass_flow"), f"{spec.mass_flow!r} is {v[0].min():.6g} at the target; the "
                                                          "mass flow at full throttle (the cost rate) must be positive "
                                                          "and finite")
    if region is not None and not np.all(v[1] > 0):
        raise _spec_error(case.at(f"{where}.region"), f"{spec.region!r} is {v[1].min():.6g} at the target (<= 0: "
                                                       "outside the region), so no arc would have a pair; arcs start "
                                                       "at the target: give a region that contains it")


def log_grid(lo: float, hi: float, num: int) -> np.ndarray:
    """``np.geomspace(lo, hi, num)`` (``num >= 2``), with the C library's ``log10`` and ``pow``
    (Python's floats) in place of numpy's ufuncs. numpy picks its float64 ``power`` and ``log10``
    kernels by CPU (on AVX-512 machines its own, which round differently from the C library), and
    a last-bit change of one bracket of :func:`final_conditions` moves the bisected root's last
    bits, and through the backward integration the data, and through training the network: the
    same seed must give the same file on any x86-64 machine. (glibc's ``pow`` has variants too,
    with and without FMA: the same on every CPU with FMA, which every AVX2 CPU has, for one glibc.)
    Bit-identical to ``np.geomspace`` where numpy uses the C library (tests/test_bgoe.py)."""
    y = np.linspace(math.log10(lo), math.log10(hi), num)  # arithmetic only
    g = np.array([10.0 ** v for v in y.tolist()])
    g[0], g[-1] = lo, hi  # as np.geomspace: the ends exact
    return g


def final_conditions(prob: BgoeProblem, rng, n: int) -> np.ndarray:
    """(n, 2n) state-costates at tf: the target, a uniform final mass, lambda_m = 0,
    lambda_r ~ N(0, costate_std), lambda_v = s n (n uniform on the sphere) with H = 0 solved
    for s in (0, scale_max] by bracketing on a log grid and bisection. ``rng`` is a numpy
    Generator, or a list of n of them (one per arc: the data then do not depend on how arcs
    are grouped). Rows without a root are NaN (the caller redraws)."""
    spec, N = prob.spec, prob.n
    im = prob.state_names.index(spec.mass)
    rngs = rng if isinstance(rng, (list, tuple)) else [rng] * n
    others = [k for k in range(N) if k not in prob.velocity and k != im]
    Y = np.zeros((n, 2 * N))
    d = np.zeros((n, len(prob.velocity)))
    for r in range(n):
        g = rngs[r]
        for k, s in enumerate(prob.state_names):
            Y[r, k] = spec.target[s] if s != spec.mass else g.uniform(*spec.final_mass)
        Y[r, [N + k for k in others]] = g.normal(0.0, spec.costate_std, len(others))
        d[r] = g.normal(size=len(prob.velocity))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    grid = log_grid(spec.scale_max * 1e-12, spec.scale_max, 121)
    lv_cols = [N + k for k in prob.velocity]
    Z = np.repeat(Y, len(grid), 0)
    Z[:, lv_cols] = np.repeat(d, len(grid), 0) * np.tile(grid, n)[:, None]
    h = prob.evaluate(Z)[:, 0].reshape(n, len(grid))
    rows = np.arange(n)
    sign = np.sign(h)
    change = np.argmax(sign[:, :-1] * sign[:, 1:] < 0, axis=1)
    has = np.any(sign[:, :-1] * sign[:, 1:] < 0, axis=1)
    lo, hi = grid[change], grid[change + 1]
    hlo = h[rows, change]
    for _ in range(200):  # bisection to the last bit
        mid = 0.5 * (lo + hi)
        Z = Y.copy()
        Z[:, lv_cols] = d * mid[:, None]
        hm = prob.evaluate(Z)[:, 0]
        left = np.sign(hm) == np.sign(hlo)
        lo, hlo = np.where(left, mid, lo), np.where(left, hm, hlo)
        hi = np.where(left, hi, mid)
        if np.all(hi - lo <= 4 * np.finfo(float).eps * hi):
            break
    s = 0.5 * (lo + hi)
    Y[:, lv_cols] = d * s[:, None]
    Y[~has] = np.nan
    return Y


def integrate_arcs(prob: BgoeProblem, Yf: np.ndarray, ta=None):
    """Integrate the rows of Yf (k, 2n) backwards over ``duration``: returns the grid times (p,)
    (tf = 0 first, then negative) and the state-costates (k, p, 2n), NaN past an arc's end.

    ``batch: 1``: each arc alone in heyoka's scalar integrator, by its grid propagation. Else the
    heyoka batch integrator's lanes are **refilled**: a lane whose arc has ended (it left
    the region - the terminal event -, reached ``-duration``, or failed: its state stopped
    being finite, e.g. at a mascon, where the arc ends with the grid points it passed) takes
    the next arc at once, so no lane keeps integrating an arc that is over. A batch of fixed arcs ran as long
    as its longest arc: on the comet case's arcs (median 100 s in the region, 27% the full
    3,000 s) 41% of the lanes' work was useful. Each lane steps with its own step size and
    its grid points come from heyoka's dense output of its own steps, so an arc does not
    depend on the arcs that share the batch with it."""
    import heyoka as hy

    spec = prob.spec
    B = spec.batch
    if ta is None:
        ta = batch_integrator(prob)
    grid = np.linspace(0.0, -spec.duration, spec.points_per_arc)
    p = len(grid)
    out = np.full((len(Yf), p, 2 * prob.n), np.nan)
    if len(Yf) == 0:
        return grid, out
    bad = (hy.taylor_outcome.err_nf_state, hy.taylor_outcome.step_limit)
    if B == 1:  # one arc at a time: heyoka's grid propagation (without the GIL), up to the event
        from ..engine.integrators import reset

        for a, y in enumerate(Yf):
            reset(ta, 0.0, y, prob.par_values)
            res = ta.propagate_grid(grid)
            rows = np.asarray(res[-1])
            if res[0] in bad:  # a failed arc keeps the points it passed before the failure
                finite = np.isfinite(rows).all(axis=1)
                rows = rows[: int(np.argmin(finite)) if not finite.all() else len(rows)]
            out[a, :len(rows)] = rows
        return grid, out
    t_end = -float(spec.duration)
    lane_arc = np.full(B, -1)  # the arc each lane integrates (-1: idle, its results ignored)
    pending = np.zeros(B, dtype=np.int64)  # each lane's next grid index to fill
    queue = iter(range(len(Yf)))
    hi, lo = (np.array(a, dtype=np.float64) for a in ta.dtime)

    def start(lane: int) -> None:
        a = next(queue, -1)
        lane_arc[lane] = a
        ta.state[:, lane] = Yf[a if a >= 0 else len(Yf) - 1]  # an idle lane integrates a copy
        hi[lane] = lo[lane] = 0.0
        if a >= 0:
            out[a, 0] = Yf[a]  # the grid's first point is tf itself
            pending[lane] = 1

    for lane in range(B):
        start(lane)
    ta.set_dtime(hi, lo)
    events = bool(ta.with_events)  # a region is a terminal event; without one there is none
    if events:
        ta.reset_cooldowns()
    back = (-grid).tolist()  # increasing: bisect finds the grid points a step has passed
    n2 = 2 * prob.n
    while (lane_arc >= 0).any():
        ta.step(t_end - np.asarray(ta.time), write_tc=True)  # dense output needs the coefficients
        res = ta.step_res
        now = ta.time.tolist()
        restart, fill = [], []  # lanes to refill; (lane, first grid index, past-the-last index)
        for lane in range(B):
            o, a = res[lane][0], int(lane_arc[lane])
            if o in bad:  # a failed arc ends here: the points of its earlier steps stand
                restart.append(lane)
                continue
            finished = now[lane] <= t_end
            # heyoka's outcome for terminal event i is -(i + 1); its own outcomes are below -2^32
            if finished or -(1 << 32) < int(o) < 0:
                restart.append(lane)
            if a >= 0:
                j = int(pending[lane])
                stop = p if finished else bisect.bisect_right(back, -now[lane])
                if stop > j:
                    fill.append((lane, j, stop))
        if fill:
            steps = max(stop - j for _, j, stop in fill)
            when = np.repeat(np.asarray(now)[None], steps, 0)  # (steps, lanes); unused entries: any time
            for lane, j, stop in fill:
                when[:stop - j, lane] = grid[j:stop]
            dense = np.empty((steps, n2, B))
            for r in range(steps):
                dense[r] = ta.update_d_output(when[r])
            for lane, j, stop in fill:
                out[lane_arc[lane], j:stop] = dense[:stop - j, :, lane]
                pending[lane] = stop
        if restart:
            hi, lo = (np.array(a, dtype=np.float64) for a in ta.dtime)
            for lane in restart:
                start(lane)
            ta.set_dtime(hi, lo)
            for lane in restart if events else ():
                ta.reset_cooldowns(lane)
    return grid, out


def batch_integrator(prob: BgoeProblem):
    """The state-costate system's heyoka integrator (compact mode): a batch integrator of
    ``spec.batch`` lanes, or the scalar one for ``batch: 1``."""
    import heyoka as hy

    B = prob.spec.batch
    kw = {} if prob.spec.tolerance is None else {"tol": prob.spec.tolerance}
    if prob.region is not None:  # stop a lane when it leaves the region (e.g. before it dives through the body)
        # heyoka's direction is that of d(region)/dt: leaving the region while integrating
        # backwards, the region's value falls as t falls, so it *rises* with t (positive). With
        # 'negative' (until this was found) the event never fired: every arc was integrated over
        # the whole duration and only cut afterwards, by chunk_pairs
        event = hy.t_event if B == 1 else hy.t_event_batch
        kw["t_events"] = [event(prob.region, direction=hy.event_direction.positive)]
    if B == 1:
        ta = hy.taylor_adaptive(prob.ode, np.zeros(2 * prob.n), compact_mode=True, **kw)
        ta.pars[:] = prob.par_values[:len(ta.pars)]
        return ta
    ta = hy.taylor_adaptive_batch(prob.ode, np.zeros((2 * prob.n, B)), compact_mode=True, **kw)
    ta.pars[:] = np.repeat(prob.par_values[:ta.pars.shape[0], None], B, 1)
    return ta


def chunk_pairs(prob: BgoeProblem, t: np.ndarray, Y: np.ndarray):
    """The pairs of the arcs ``Y`` (arcs, p, 2n): each arc's points from tf backwards up to the
    first one outside the region (or non-finite). Returns ``(lengths, inputs, outputs,
    costates, t)``: the number of points of each arc, then the points of every arc one after
    the other (inputs (k, n), outputs (k, 1 + dir): u*, i*; costates (k, n); t (k,)) - a few
    arrays per chunk, not a few per arc, which is what a Dask worker sends back. H, the region
    and the controls are evaluated once over the finite points (the points past an arc's end,
    NaN, are not evaluated: on the comet case two thirds of the grid)."""
    a, p, w = Y.shape
    n = prob.n
    flat = Y.reshape(a * p, w)
    finite = np.all(np.isfinite(flat), axis=1)
    ev = np.full((a * p, 2 + len(prob.controls)), np.nan)
    if finite.any():
        ev[finite] = prob.evaluate(flat[finite])
    good = (finite & (ev[:, 1] > 0) & np.all(np.isfinite(ev), axis=1)).reshape(a, p)
    lengths = np.where(good.all(axis=1), p, np.argmin(good, axis=1))
    keep = (np.arange(p) < lengths[:, None]).ravel()  # arc by arc, each from tf backwards
    return lengths, flat[keep, :n], ev[keep, 2:], flat[keep, n:], np.tile(t, a)[keep]


def spec_json(spec: BgoeSpec) -> str:
    """The spec as canonical JSON (stored in the file; compared to reuse a generated file)."""
    return json.dumps(spec.model_dump(mode="json"), sort_keys=True)


class _ArcChunks:
    """BGOE as a job of :mod:`ettcli.montecarlo.executor`. Item ``c`` is the chunk of final
    conditions ``c * size .. (c + 1) * size - 1`` (draw ``j`` from its own generator ``(seed,
    j)``), integrated together in heyoka batches; its result is ``(ok, parts)``: which draws had a
    root of H(tf) = 0, and the pairs of each of those arcs. A chunk's result depends only on
    its index - not on the executor, the thread count or what ran before - because its draws, its
    bisection (vectorised over the chunk) and its batches' lanes are the same wherever it runs.
    The pairs come as :func:`chunk_pairs` returns them."""

    def __init__(self, prob: BgoeProblem, ta, size: int):
        self.prob, self.ta, self.size = prob, ta, size
        self.key = "bgoe:" + spec_json(prob.spec)

    def setup(self, first: bool):
        """This thread's integrator: the job's own for the first local thread, else a copy."""
        import copy

        return self.ta if first else copy.deepcopy(self.ta)

    def run(self, ta, c: int):
        prob, spec = self.prob, self.prob.spec
        start = c * self.size
        Yf = final_conditions(prob, [np.random.default_rng((spec.seed, start + j)) for j in range(self.size)],
                              self.size)
        ok = np.all(np.isfinite(Yf), axis=1)
        t, Y = integrate_arcs(prob, Yf[ok], ta)
        return ok, chunk_pairs(prob, t, Y)


def _append(ds: dict, pairs, arcs: int, first_arc: int, at: int) -> int:
    """Append the pairs of the first ``arcs`` arcs of a chunk's ``pairs`` (:func:`chunk_pairs`),
    numbered from ``first_arc``, to the datasets at row ``at``; returns the rows written."""
    lengths = pairs[0][:arcs]
    m = int(lengths.sum())
    arc_ids = np.repeat(np.arange(first_arc, first_arc + arcs), lengths)
    for name, arr in zip(("inputs", "outputs", "costates", "t", "arc"), [c[:m] for c in pairs[1:]] + [arc_ids]):
        ds[name].resize(at + m, axis=0)
        ds[name][at:] = arr
    return m


def generate(case, spec: BgoeSpec, out: Path, *, progress=None, force: bool = False,
             chunk_arcs: int = 64, executor=None, window_chunks: int | None = None) -> dict:
    """Generate ``spec.arcs`` arcs and write their pairs to ``out``; returns a summary (pairs,
    arcs, rejected final conditions, seconds, pairs per second, the executor).

    The arcs are the first ``spec.arcs`` draws (in draw order) that have a root of H(tf) = 0.
    Draws go in chunks of ``chunk_arcs`` (:class:`_ArcChunks`) to ``executor`` (default: a
    :class:`~ettcli.montecarlo.executor.LocalExecutor` on every core for ``batch: 1``, on one
    thread otherwise: see the ``batch`` option), read back in chunk order through the executor's
    ``imap`` with ``window_chunks`` chunks in flight (default: the executor's), and each chunk's
    pairs are written before the next chunk's are taken, so memory holds a window's pairs,
    however many are generated. The file is the same, byte for byte, for any executor, thread
    count and window (chunk ``c``'s result depends on ``c`` alone); ``chunk_arcs`` groups the
    draws' bisection and heyoka's batch lanes, which moves the last bits (1e-13)."""
    import h5py

    from ..montecarlo.executor import LocalExecutor
    from ..progress import bar
    from ..version import software_versions
    from .fingerprint import case_fingerprint

    out = Path(out)
    prob = build_problem(case, spec)
    job = _ArcChunks(prob, batch_integrator(prob), chunk_arcs)
    # batch > 1 steps heyoka's batch integrator from Python, and its step holds the GIL: local
    # threads would only take turns (measured on the comet case: 2 threads 0.72x of one), so its
    # default is one thread; batch 1 propagates without the GIL and gets every core
    executor = executor or LocalExecutor(threads=1 if spec.batch > 1 else None)
    n = prob.n
    n_dir = len(spec.direction)
    total, done, rejected, next_chunk, t0 = 0, 0, 0, 0, time.perf_counter()
    with atomic_path(out, force) as tmp, h5py.File(tmp, "w") as f:
        ds = {
            "inputs": f.create_dataset("inputs", (0, n), maxshape=(None, n), chunks=(4096, n), dtype="f8"),
            "outputs": f.create_dataset("outputs", (0, 1 + n_dir), maxshape=(None, 1 + n_dir),
                                        chunks=(4096, 1 + n_dir), dtype="f8"),
            "costates": f.create_dataset("costates", (0, n), maxshape=(None, n), chunks=(4096, n), dtype="f8"),
            "arc": f.create_dataset("arc", (0,), maxshape=(None,), chunks=(4096,), dtype="i8"),
            "t": f.create_dataset("t", (0,), maxshape=(None,), chunks=(4096,), dtype="f8"),
        }
        with bar(progress, "BGOE arcs", spec.arcs) as advance:
            while done < spec.arcs:
                need = -(-(spec.arcs - done) // chunk_arcs)  # chunks, if no draw is rejected
                items = range(next_chunk, next_chunk + need)
                next_chunk += need
                with contextlib.closing(executor.imap(job, items, window=window_chunks)) as results:
                    for ok, pairs in results:
                        # the chunk's draws in order, up to the arc that completes spec.arcs
                        take = min(int(ok.sum()), spec.arcs - done)
                        last = int(np.flatnonzero(ok)[take - 1]) if take else len(ok) - 1
                        rejected += int((~ok[:last + 1]).sum())
                        before = done
                        done += take
                        if rejected > 100 * spec.arcs:
                            raise InputError(case.at("training.data.generator.scale_max"),
                                             f"{rejected} final conditions without a root of H(tf) = 0; widen "
                                             "scale_max or change costate_std")
                        if take:
                            total += _append(ds, pairs, take, before, total)
                            advance(take)
                        if done == spec.arcs:
                            break
        seconds = time.perf_counter() - t0
        if total == 0:  # every arc keeps its final point (in the region: checked), so this is a defect
            raise NumericalError(f"BGOE wrote no pairs from {done} arcs; nothing was written to {out}")
        f.attrs["generator"] = "bgoe"
        f.attrs["case_name"] = case.name
        f.attrs["case_sha256"] = case.sha256
        f.attrs["case_fingerprint"] = case_fingerprint(case)
        f.attrs["data_sha256"] = json.dumps(prob.data_sha256, sort_keys=True)
        f.attrs.update(software_versions())
        f.attrs["spec"] = spec_json(spec)
        f.attrs["seed"] = spec.seed
        f.attrs["chunk_arcs"] = chunk_arcs
        f.attrs["homotopy"] = "log-barrier: q (u - eps log(u (1 - u)))"
        f.attrs["input_names"] = json.dumps(prob.state_names)
        f.attrs["output_names"] = json.dumps([spec.throttle, *spec.direction])
        f.attrs["rejected_final_conditions"] = rejected
    return {"pairs": total, "arcs": done, "rejected": rejected, "seconds": seconds,
            "pairs_per_second": total / seconds if seconds > 0 else float("nan"),
            "executor": executor.description}
