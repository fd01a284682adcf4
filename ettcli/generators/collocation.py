"""Optimal trajectories by a direct method: Hermite-Simpson collocation solved with IPOPT.

The data generator of cases whose networks are cloned from *direct* optimal-control solutions
(the drone-racing case). From initial states drawn uniformly in a box, each problem

    minimise   J = int_0^tf sum_j u_j(t)^2 dt + time_weight * tf
    subject to x' = f(x, u)                     (the case's dynamics, controls = parameters)
               x(0) = x0,  x_i(tf) = final_i    (the gate: the states named in ``final``)
               lo <= u_j <= hi,  lo <= x_i <= hi (control and path bounds), tf_min <= tf <= tf_max

is transcribed by separated Hermite-Simpson collocation on ``intervals`` equal intervals
(states and controls at the nodes and the midpoints; defects
``x_m - (x_k + x_{k+1})/2 - h/8 (f_k - f_{k+1})`` and ``x_{k+1} - x_k - h/6 (f_k + 4 f_m + f_{k+1})``,
Simpson's rule for the cost) and solved by IPOPT through CasADi (an optional dependency:
``pip install 'ettcli[ocp]'``). The NLP is built once; the initial states are ordered into a
nearest-neighbour chain and every solve is warm-started from its neighbour's solution
(continuation). Every solution is checked after the solve -- IPOPT's status, the largest
collocation defect (relative to the state scales), the bounds, the final conditions -- and
failures are dropped and counted, never written.

Output (HDF5, written atomically, datasets chunked): ``inputs`` (states at every node and
midpoint of every kept trajectory) and ``outputs`` (the controls there) for ``ett train``'s
cloning mode, ``trajectory`` (the trajectory index of each row), ``t``; one group per kept
trajectory under ``/trajectories``; provenance in the root attributes (case, its sha256, seed,
the full specification, counts, versions).

Why a time weight: without it the free-final-time minimum-energy problem has no minimum.
Reaching the gate's velocity costs about ``dv^2 / tf``, which decreases without bound as
``tf`` grows, so IPOPT would run to ``final_time.max``; ``time_weight`` (> 0) makes the optimum
interior, ``time_weight = 0`` is the pure problem (tf then sits at its upper bound).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import signal
import threading
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np
from pydantic import Field, field_validator, model_validator

from ..errors import InputError, NumericalError
from ..io.config import MAX_SEED, Strict, validate_model
from ..model.expressions import parse

log = logging.getLogger("ett")

__all__ = ["CollocationSpec", "HermiteSimpson", "Solution", "collocation_spec", "generate", "load_casadi"]


# --------------------------------------------------------------------------- specification
def _interval(v, key: str = ""):
    at = f"{key}: " if key else ""
    if not (isinstance(v, (list, tuple)) and len(v) == 2) or isinstance(v[0], bool) or isinstance(v[1], bool):
        raise ValueError(f"{at}expected [low, high], got {v!r}")
    try:
        lo, hi = float(v[0]), float(v[1])
    except (TypeError, ValueError):
        raise ValueError(f"{at}expected two numbers [low, high], got {v!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
        raise ValueError(f"{at}expected finite numbers with low < high, got {v!r}")
    return (lo, hi)


class FinalTimeSpec(Strict):
    """The free final time: its initial guess and bounds (seconds, or the case's time unit)."""

    guess: float = Field(gt=0)
    min: float = Field(gt=0)
    max: float = Field(gt=0)

    @model_validator(mode="after")
    def _order(self):
        if not self.min <= self.guess <= self.max:
            raise ValueError(f"need min <= guess <= max, got min={self.min}, guess={self.guess}, max={self.max}")
        return self


class CollocationSpec(Strict):
    """``training.data.generator`` with ``kind: collocation``: how ``ett generate`` (or ``ett
    train``, when the file is missing) makes the case's cloning data."""

    kind: Literal["collocation"] = "collocation"
    method: str = "hermite-simpson"
    controls: list[str] = Field(min_length=1)  # case parameters that become the controls
    control_bounds: dict[str, Any]  # control -> [low, high]
    state_bounds: dict[str, Any] = {}  # state -> [low, high] along the whole path
    initial: dict[str, Any]  # state -> [low, high]: uniform box of initial states (others: initial_state)
    final: dict[str, float] = Field(min_length=1)  # state -> value at the final time
    final_time: FinalTimeSpec
    time_weight: float = Field(0.0, ge=0)
    intervals: int = Field(30, ge=2, le=2000)
    trajectories: int = Field(100, ge=1)
    seed: Optional[int] = Field(None, ge=0, le=MAX_SEED)  # default: settings.seed
    chunk: int = Field(64, ge=1)  # HDF5 chunk length (rows)
    tolerance: float = Field(1e-8, gt=0, lt=1)  # IPOPT's tol
    defect_tolerance: float = Field(1e-6, gt=0, lt=1)  # largest accepted defect / state scale
    max_iterations: int = Field(1000, ge=1)
    scales: dict[str, float] = {}  # typical magnitude of a state (default max(1, |initial_state|))
    # each problem also solved from the straight-line guess, the cheaper checked solution kept:
    # the NLP is not convex, and a warm start from the chain's neighbour alone kept local optima
    # up to 7.4% costlier than the cold start's (5 of 20 drone problems; 4 others the reverse)
    multistart: bool = True

    @field_validator("method")
    @classmethod
    def _method(cls, v):
        if v != "hermite-simpson":
            raise ValueError(f"unknown method {v!r}; the direct method available is 'hermite-simpson'")
        return v

    @field_validator("control_bounds", "state_bounds", "initial")
    @classmethod
    def _boxes(cls, v):
        return {k: _interval(b, k) for k, b in v.items()}

    @field_validator("scales")
    @classmethod
    def _scales(cls, v):
        for k, s in v.items():
            if not s > 0:
                raise ValueError(f"{k}: expected a positive number, got {s!r}")
        return v


def collocation_spec(case, where: str | None = None) -> CollocationSpec:
    """The case's ``training.data.generator`` block (``kind: collocation``), validated against
    the case's names."""
    c = case.model
    where = where or case.at("training.data.generator")
    data = (c.training or {}).get("data") if isinstance(c.training, dict) else None
    if isinstance(data, dict) and "generate" in data:
        raise InputError(case.at("training.data.generate"), "the key 'generate' is now 'generator' with 'kind: "
                                                            "collocation' (the same keys otherwise); rename it")
    if not isinstance(data, dict) or "generator" not in data:
        raise InputError(where, "missing: 'ett generate' needs a training.data.generator block (kind: collocation "
                                "with controls, control_bounds, initial, final, final_time; or kind: bgoe); see "
                                "docs/case-format.md")
    spec = validate_model(CollocationSpec, data["generator"], where)
    for i, u in enumerate(spec.controls):
        if u not in c.parameters:
            raise InputError(f"{where}.controls[{i}]", f"{u!r} is not a parameter of the case; controls are "
                                                       f"parameters ({', '.join(c.parameters)})")
    if len(set(spec.controls)) != len(spec.controls):
        raise InputError(f"{where}.controls", f"{spec.controls} names a control twice")
    missing = [u for u in spec.controls if u not in spec.control_bounds]
    if missing:
        raise InputError(f"{where}.control_bounds", f"no bounds for control(s) {missing}; give [low, high] for "
                                                    "every control")
    for key in ("control_bounds",):
        for k in getattr(spec, key):
            if k not in spec.controls:
                raise InputError(f"{where}.{key}.{k}", f"{k!r} is not a control ({', '.join(spec.controls)})")
    for key in ("state_bounds", "initial", "final", "scales"):
        for k in getattr(spec, key):
            if k not in c.state:
                raise InputError(f"{where}.{key}.{k}", f"{k!r} is not a state ({', '.join(c.state)})")
    for k, (lo, hi) in spec.initial.items():
        if k in spec.state_bounds:
            blo, bhi = spec.state_bounds[k]
            if lo < blo or hi > bhi:
                raise InputError(f"{where}.initial.{k}", f"[{lo}, {hi}] leaves state_bounds.{k} = [{blo}, {bhi}]; "
                                                         "sample initial states inside the path bounds")
    for k, v in spec.final.items():
        if k in spec.state_bounds and not spec.state_bounds[k][0] <= v <= spec.state_bounds[k][1]:
            raise InputError(f"{where}.final.{k}", f"{v} is outside state_bounds.{k} = {list(spec.state_bounds[k])}")
    return spec


def load_casadi(where: str = "training.data.generator"):
    """CasADi, or an InputError saying how to install it."""
    try:
        import casadi
    except ImportError:
        raise InputError(where, "needs CasADi (IPOPT), an optional dependency: pip install 'ettcli[ocp]' "
                                "(or pip install casadi)") from None
    try:  # numpy functions on CasADi symbols keep returning CasADi symbols, silently
        casadi.GlobalOptions.setNumpyMode(-1)
    except AttributeError:
        pass
    return casadi


# --------------------------------------------------------------------------- dynamics
class _CasadiResolver:
    """Case names as CasADi symbols (states, controls) or numbers (other parameters)."""

    def __init__(self, case, x, u, controls):
        c = case.model
        self.case = case
        self.values = {s: x[i] for i, s in enumerate(c.state)}
        self.values.update({k: float(v) for k, v in c.parameters.items()})
        self.values.update({n: u[i] for i, n in enumerate(controls)})
        self.known = sorted(list(c.state) + list(c.parameters) + list(c.definitions) + ["pi"])
        self.stack: list[str] = []
        self.current = (case.at("dynamics"), "")  # (YAML path, text) of the expression being evaluated

    def __call__(self, name):
        if name in self.values:
            return self.values[name]
        c = self.case.model
        if name == "t":
            where, text = self.current
            raise InputError(where, f"{text!r} depends on t; collocation of time-dependent dynamics is not "
                                    "supported (write the time dependence as a state)")
        if name in c.definitions:
            outer = self.current
            self.current = (self.case.at(f"definitions.{name}"), c.definitions[name])
            if name in self.stack:
                raise InputError(self.case.at("definitions"), f"circular definitions through {name!r}")
            self.stack.append(name)
            self.values[name] = self.expression(parse(c.definitions[name], self.case.at(f"definitions.{name}")))
            self.stack.pop()
            self.current = outer
            return self.values[name]
        raise KeyError(name)

    def network(self, name, index):
        raise InputError(self.current[0], f"uses network {name!r}; the optimal-control data are generated "
                                                   "from the dynamics with the controls as parameters, before any "
                                                   "network is trained")

    def expression(self, expr):
        return expr.evaluate(self, self.network, backend="numpy")


def casadi_dynamics(case, controls: list[str]):
    """``f(x, u)``, the case's right-hand side as a CasADi function of the states and the
    controls (the named parameters); every other parameter at its value in the case."""
    ca = load_casadi()
    c = case.model
    x = ca.SX.sym("x", len(c.state))
    u = ca.SX.sym("u", len(controls))
    res = _CasadiResolver(case, [x[i] for i in range(len(c.state))], [u[i] for i in range(len(controls))], controls)
    if c.dynamics is None:
        raise InputError(case.at("dynamics"), "missing: collocation needs explicit dynamics (not a Hamiltonian)")
    rhs = []
    for s in c.state:
        res.current = (case.at(f"dynamics.{s}"), c.dynamics[s])
        v = res.expression(parse(c.dynamics[s], case.at(f"dynamics.{s}")))
        rhs.append(v if isinstance(v, ca.SX) else ca.SX(float(v)))
    return ca.Function("f", [x, u], [ca.vertcat(*rhs)], ["x", "u"], ["xdot"])


# --------------------------------------------------------------------------- transcription
@dataclass
class Solution:
    """One solved (or failed) problem. Arrays in the case's units; ``t`` at nodes and
    midpoints (2 N + 1 points), ``x`` (2N+1, n_states), ``u`` (2N+1, n_controls)."""

    x0: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    tf: float
    cost: float
    status: str
    iterations: int
    seconds: float
    max_defect: float  # largest defect / state scale
    max_violation: float  # largest bound or final-condition violation / scale
    ok: bool
    reason: str = ""
    z: np.ndarray | None = field(default=None, repr=False)  # the NLP's (scaled) solution, for warm starts
    lam_g: np.ndarray | None = field(default=None, repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)


class HermiteSimpson:
    """The NLP of one case and specification, built once and solved for many initial states."""

    @staticmethod
    def state_scales(case, spec: CollocationSpec) -> np.ndarray:
        """Each state's scale in the NLP (``spec.scales``, else max(1, |initial value|))."""
        c = case.model
        return np.array([spec.scales.get(s, max(1.0, abs(float(c.initial_state[s])))) for s in c.state])

    def __init__(self, case, spec: CollocationSpec):
        ca = load_casadi()
        self.case, self.spec = case, spec
        c = case.model
        self.states = list(c.state)
        self.controls = list(spec.controls)
        n, m, N = len(self.states), len(self.controls), spec.intervals
        self.n, self.m, self.N = n, m, N
        self.f = casadi_dynamics(case, self.controls)
        self.sx = self.state_scales(case, spec)
        self.su = np.array([max(abs(lo), abs(hi)) for lo, hi in (spec.control_bounds[u] for u in self.controls)])
        # decision vector (scaled): tf / T, then X at 2N+1 points (node, midpoint, node, ...), then U
        self.T = spec.final_time.guess
        P = 2 * N + 1
        z = ca.SX.sym("z", 1 + P * n + P * m)
        p = ca.SX.sym("x0", n)
        tf = z[0] * self.T
        X = ca.reshape(z[1:1 + P * n], n, P)
        U = ca.reshape(z[1 + P * n:], m, P)
        Sx, Su = ca.DM(self.sx), ca.DM(self.su)
        F = self.f.map(P)(X * ca.repmat(Sx, 1, P), U * ca.repmat(Su, 1, P)) / ca.repmat(Sx, 1, P)
        h = tf / N
        k, mid, k1 = slice(0, P - 1, 2), slice(1, P, 2), slice(2, P, 2)
        d_mid = X[:, mid] - (X[:, k] + X[:, k1]) / 2 - h / 8 * (F[:, k] - F[:, k1])
        d_simpson = X[:, k1] - X[:, k] - h / 6 * (F[:, k] + 4 * F[:, mid] + F[:, k1])
        L = ca.sum1((U * ca.repmat(Su, 1, P)) ** 2)
        cost = ca.sum2(h / 6 * (L[:, k] + 4 * L[:, mid] + L[:, k1])) + spec.time_weight * tf
        fi = [self.states.index(s) for s in spec.final]
        fv = np.array([spec.final[s] for s in spec.final]) / self.sx[fi]
        g = ca.vertcat(ca.vec(d_mid), ca.vec(d_simpson), X[:, 0] - p / Sx, X[fi, P - 1] - ca.DM(fv))
        self.n_defects = 2 * N * n
        self.final_index, self.final_scaled = fi, fv
        lbz = np.full(z.shape[0], -np.inf)
        ubz = np.full(z.shape[0], np.inf)
        lbz[0], ubz[0] = spec.final_time.min / self.T, spec.final_time.max / self.T
        Xlo = np.full((n, P), -np.inf)
        Xhi = np.full((n, P), np.inf)
        for s, (lo, hi) in spec.state_bounds.items():
            i = self.states.index(s)
            Xlo[i], Xhi[i] = lo / self.sx[i], hi / self.sx[i]
        lbz[1:1 + P * n], ubz[1:1 + P * n] = Xlo.ravel(order="F"), Xhi.ravel(order="F")
        Ulo = np.array([spec.control_bounds[u][0] for u in self.controls]) / self.su
        Uhi = np.array([spec.control_bounds[u][1] for u in self.controls]) / self.su
        lbz[1 + P * n:], ubz[1 + P * n:] = np.tile(Ulo, P), np.tile(Uhi, P)
        self.lbz, self.ubz = lbz, ubz
        self.ng = g.shape[0]
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": spec.tolerance,
                "ipopt.max_iter": spec.max_iterations, "ipopt.constr_viol_tol": spec.tolerance}
        self.solver = ca.nlpsol("hs", "ipopt", {"x": z, "p": p, "f": cost, "g": g}, opts)
        warm = dict(opts, **{"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-9,
                             "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.mu_init": 1e-6})
        self.warm_solver = ca.nlpsol("hs_warm", "ipopt", {"x": z, "p": p, "f": cost, "g": g}, warm)
        self.defects = ca.Function("defects", [z, p], [g[:self.n_defects]])
        self.P = P

    # ---- layout helpers
    def unpack(self, z: np.ndarray):
        """(tf, X (P, n), U (P, m)) in the case's units from a scaled decision vector."""
        n, m, P = self.n, self.m, self.P
        tf = float(z[0]) * self.T
        X = z[1:1 + P * n].reshape(P, n) * self.sx
        U = z[1 + P * n:].reshape(P, m) * self.su
        return tf, X, U

    def pack(self, tf: float, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return np.concatenate([[tf / self.T], (X / self.sx).ravel(), (U / self.su).ravel()])

    def initial_guess(self, x0: np.ndarray) -> np.ndarray:
        """A straight line from ``x0`` to the final conditions (other states constant), the
        controls at the case's values of their parameters, ``tf`` at its guess."""
        c = self.case.model
        s = np.linspace(0.0, 1.0, self.P)[:, None]
        x1 = x0.copy()
        x1[self.final_index] = self.final_scaled * self.sx[self.final_index]
        X = (1 - s) * x0 + s * x1
        U = np.tile([float(c.parameters[u]) for u in self.controls], (self.P, 1))
        return self.pack(self.spec.final_time.guess, X, U)

    # ---- solving and checking
    def solve(self, x0, warm: Solution | None = None) -> Solution:
        """Solve from ``x0`` (full state vector), warm-started from ``warm`` if given."""
        x0 = np.asarray(x0, dtype=np.float64)
        t0 = _time.perf_counter()
        with _noticing_interrupts() as interrupted:
            if warm is not None and warm.z is not None:
                sol = self.warm_solver(x0=warm.z, p=x0, lbx=self.lbz, ubx=self.ubz, lbg=0, ubg=0,
                                       lam_x0=warm.lam_x, lam_g0=warm.lam_g)
                stats = self.warm_solver.stats()
            else:
                sol = self.solver(x0=self.initial_guess(x0), p=x0, lbx=self.lbz, ubx=self.ubz, lbg=0, ubg=0)
                stats = self.solver.stats()
        if interrupted.is_set():
            raise KeyboardInterrupt
        seconds = _time.perf_counter() - t0
        z = np.asarray(sol["x"]).ravel()
        return self.check(x0, z, str(stats.get("return_status")), int(stats.get("iter_count", -1)), seconds,
                          float(sol["f"]), np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel())

    def check(self, x0, z, status, iterations, seconds, cost, lam_g=None, lam_x=None) -> Solution:
        """Every check a kept solution must pass: IPOPT converged, finite values, defects below
        ``defect_tolerance`` (relative to the state scales), bounds and final conditions within
        ``10 * tolerance`` (relative to the scales)."""
        tf, X, U = self.unpack(z)
        t = np.linspace(0.0, tf, self.P)
        reason = ""
        if not np.all(np.isfinite(z)):
            reason = "non-finite solution"
            return Solution(x0, t, X, U, tf, cost, status, iterations, seconds, math.inf, math.inf, False, reason)
        d = float(np.max(np.abs(np.asarray(self.defects(z, x0)).ravel())))
        zs = z.copy()
        viol = max(float(np.max(np.maximum(self.lbz - zs, 0.0))), float(np.max(np.maximum(zs - self.ubz, 0.0))))
        viol = max(viol, float(np.max(np.abs(X[0] - x0) / self.sx)),
                   float(np.max(np.abs(X[-1, self.final_index] / self.sx[self.final_index] - self.final_scaled))))
        if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            reason = f"IPOPT: {status}"
        elif d > self.spec.defect_tolerance:
            reason = f"defect {d:.3g} > defect_tolerance {self.spec.defect_tolerance:g}"
        elif viol > 10 * self.spec.tolerance:
            reason = f"bound or final-condition violation {viol:.3g}"
        return Solution(x0, t, X, U, tf, cost, status, iterations, seconds, d, viol, not reason, reason, z,
                        lam_g, lam_x)


@contextlib.contextmanager
def _noticing_interrupts():
    """A flag that Ctrl-C (SIGINT) sets while the block runs, besides raising KeyboardInterrupt as
    before. CasADi catches that exception inside IPOPT and returns "NonIpopt_Exception_Thrown"
    with a warning: the solve looked failed, the run went on (retrying the problem cold) and
    wrote a file that depended on when the key was pressed. The caller raises KeyboardInterrupt
    when the flag is set; an error that escapes the block after a Ctrl-C becomes KeyboardInterrupt
    here (CasADi sometimes re-raises the interrupt as a RuntimeError of its own). Signal handlers
    belong to the main thread: elsewhere the flag stays clear.
    An ignored SIGINT (a background job of a shell inherits it so) stays ignored: the block does
    not make such a process stoppable by a signal its shell meant it to ignore."""
    flag = threading.Event()
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or previous is signal.SIG_IGN:
        yield flag
        return

    def handler(signum, frame):
        flag.set()
        if callable(previous):
            previous(signum, frame)
        else:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    except Exception as exc:
        # CasADi may also pass the interrupt on as its own error ("Error in Function::call for
        # 'hs_warm' [IpoptInterface] ... KeyboardInterrupt", a RuntimeError): that was the
        # key, not a failure of ett's (a CI run saw exit 70, "internal error", instead of 130)
        if flag.is_set():
            raise KeyboardInterrupt from exc
        raise
    finally:
        signal.signal(signal.SIGINT, previous)


# --------------------------------------------------------------------------- sampling + continuation
def sample_initial_states(case, spec: CollocationSpec, n: int, seed: int) -> np.ndarray:
    """``n`` initial states: the ``initial`` box uniformly (numpy's PCG64 from ``seed``), every
    other state at the case's ``initial_state``."""
    c = case.model
    rng = np.random.default_rng(seed)
    X = np.tile([float(c.initial_state[s]) for s in c.state], (n, 1))
    for s, (lo, hi) in spec.initial.items():
        X[:, c.state.index(s)] = rng.uniform(lo, hi, n)
    return X


def continuation_order(X: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """A nearest-neighbour chain through the rows of ``X`` (distances in units of ``scale``),
    starting from the row nearest the centre: consecutive solves are close, so each one's
    solution is a good warm start for the next."""
    Y = (X - X.mean(axis=0)) / scale
    n = len(Y)
    left = np.ones(n, dtype=bool)
    order = [int(np.argmin(np.sum(Y**2, axis=1)))]
    left[order[0]] = False
    for _ in range(n - 1):
        d = np.sum((Y - Y[order[-1]]) ** 2, axis=1)
        d[~left] = np.inf
        j = int(np.argmin(d))
        order.append(j)
        left[j] = False
    return np.array(order)


@dataclass
class GenerateResult:
    """What :func:`generate` did: the kept solutions, the failures, the timing."""

    solutions: list[Solution]
    failures: list[Solution]
    seconds: float
    path: Path | None = None

    @property
    def rate(self) -> float:
        """Solved trajectories per second (wall clock, one process)."""
        return len(self.solutions) / self.seconds if self.seconds > 0 else math.inf


#: Trajectories per continuation chain. The sampled starts' nearest-neighbour chain is cut into
#: pieces of this many, each solved in chain order with warm starts (its first one cold), so the
#: pieces are independent jobs: the data are the same, solve for solve, on any executor and any
#: number of workers (one cold start per 50 costs ~3% of a warm-started chain's time).
CHAIN_PIECE = 50


class _ChainPieces:
    """Collocation as a job of :mod:`ettcli.montecarlo.executor`: item ``(start, stop)`` is a
    piece of the continuation chain ``order``; its result the piece's solutions (kept, failed)
    in chain order. Each worker (thread or process) builds its own NLP (CasADi holds the GIL
    while IPOPT runs, so only processes - a Dask cluster - solve in parallel)."""

    def __init__(self, case, spec: CollocationSpec, x0s: np.ndarray, order: np.ndarray):
        self.case, self.spec, self.x0s, self.order = case, spec, x0s, order
        self.key = "collocation:" + spec_json(spec)

    def setup(self, first: bool):
        return HermiteSimpson(self.case, self.spec)

    def run(self, hs, item):
        start, stop = item
        kept, failed, warm = [], [], None
        for i in self.order[start:stop]:
            s = hs.solve(self.x0s[i], warm) if warm is not None else None
            if s is None or not s.ok or self.spec.multistart:
                # the piece's first problem, a neighbour's solution that misled IPOPT, or the
                # second start: the cheaper of the checked solutions is kept
                cold = hs.solve(self.x0s[i], None)
                if s is None or not s.ok or (cold.ok and cold.cost < s.cost):
                    s = cold
            (kept if s.ok else failed).append(s)
            if s.ok:
                warm = s
        return kept, failed


def solve_many(case, spec: CollocationSpec, x0s: np.ndarray, progress=None, executor=None) -> GenerateResult:
    """Solve from every row of ``x0s`` in continuation order, in pieces of :data:`CHAIN_PIECE`
    (on ``executor``, default: this thread); keep the checked solutions. ``progress`` is a
    :class:`~ettcli.progress.Reporter` (or None)."""
    from ..montecarlo.executor import LocalExecutor

    order = continuation_order(x0s, HermiteSimpson.state_scales(case, spec))
    job = _ChainPieces(case, spec, x0s, order)
    items = [(s, min(s + CHAIN_PIECE, len(order))) for s in range(0, len(order), CHAIN_PIECE)]
    executor = executor or LocalExecutor(threads=1)
    t0 = _time.perf_counter()
    results = executor.map(job, items, progress, f"solving {len(order)} optimal-control problems")
    kept = [s for r in results for s in r[0]]
    failed = [s for r in results for s in r[1]]
    return GenerateResult(kept, failed, _time.perf_counter() - t0)


def generate(case, out: Path | str, *, trajectories: int | None = None, seed: int | None = None,
             force: bool = False, progress=None, executor=None) -> GenerateResult:
    """Generate the case's cloning data by collocation and write them to ``out`` (HDF5).

    ``trajectories`` and ``seed`` override the specification's; ``progress`` is a
    :class:`~ettcli.progress.Reporter` (or None); ``executor`` solves the continuation chain's
    pieces (default: one after the other in this thread; a Dask executor in parallel: the
    file's solutions are the same). Raises :class:`NumericalError` (nothing written) if no
    problem could be solved.
    """
    from ..atomic import atomic_path, check_writable

    spec = collocation_spec(case)
    out = Path(out)
    check_writable(out, force)
    n = trajectories if trajectories is not None else spec.trajectories
    if n < 1:
        raise InputError("trajectories", f"got {n}; give a positive number of trajectories")
    seed = seed if seed is not None else (spec.seed if spec.seed is not None else case.settings.seed)
    spec = spec.model_copy(update={"trajectories": n, "seed": seed})  # what the file holds (its 'spec')
    x0s = sample_initial_states(case, spec, n, seed)
    res = solve_many(case, spec, x0s, progress, executor)
    if res.failures:
        log.info("%d of %d optimal-control problems failed and were dropped", len(res.failures), n)
    if not res.solutions:
        reasons = sorted({f.reason for f in res.failures})
        raise NumericalError(f"{case.at('training.data.generator')}: none of the {n} problems was solved "
                             f"({'; '.join(reasons)[:300]}); check final_time, the bounds and the final "
                             "conditions, or raise max_iterations")
    with atomic_path(out, force) as tmp:
        write_hdf5(tmp, case, spec, res, seed, n)
    res.path = out
    return res


def spec_json(spec: CollocationSpec) -> str:
    """The spec as canonical JSON (stored in the file; compared to reuse a generated file)."""
    return json.dumps(spec.model_dump(), sort_keys=True)


def effective_spec(case, spec: CollocationSpec) -> CollocationSpec:
    """``spec`` with its seed resolved (``settings.seed`` where it gives none): the spec a file
    generated from it holds."""
    return spec if spec.seed is not None else spec.model_copy(update={"seed": case.settings.seed})


def write_hdf5(path: Path, case, spec: CollocationSpec, res: GenerateResult, seed: int, requested: int) -> None:
    """Kept solutions as cloning pairs plus one group per trajectory, with provenance."""
    import json

    import h5py

    from ..version import software_versions
    from .fingerprint import case_fingerprint

    ca = load_casadi()
    X = np.concatenate([s.x for s in res.solutions])
    U = np.concatenate([s.u for s in res.solutions])
    T = np.concatenate([s.t for s in res.solutions])
    idx = np.concatenate([np.full(len(s.t), i, dtype=np.int64) for i, s in enumerate(res.solutions)])
    chunk = min(spec.chunk, len(X))
    with h5py.File(path, "w") as f:
        f.create_dataset("inputs", data=X, chunks=(chunk, X.shape[1]))
        f.create_dataset("outputs", data=U, chunks=(chunk, U.shape[1]))
        f.create_dataset("t", data=T, chunks=(chunk,))
        f.create_dataset("trajectory", data=idx, chunks=(chunk,))
        g = f.create_group("trajectories")
        for i, s in enumerate(res.solutions):
            h = g.create_group(str(i))
            h.create_dataset("t", data=s.t)
            h.create_dataset("states", data=s.x)
            h.create_dataset("controls", data=s.u)
            # no solve times: the same case and seed give the same bytes (training and validate
            # tie weights to the data file's SHA-256); the times are in the command's summary
            for k in ("tf", "cost", "max_defect", "max_violation", "iterations"):
                h.attrs[k] = getattr(s, k)
        a = f.attrs
        a["case"] = case.name
        a["case_sha256"] = case.sha256
        a["generator"] = "ettcli.generators.collocation (Hermite-Simpson collocation, IPOPT)"
        a["spec"] = spec_json(spec)
        a["case_fingerprint"] = case_fingerprint(case)
        a["seed"] = seed
        a["states"] = json.dumps(list(case.model.state))
        a["controls"] = json.dumps(list(spec.controls))
        a["requested"] = requested
        a["solved"] = len(res.solutions)
        a["failed"] = len(res.failures)
        a["failure_reasons"] = json.dumps(sorted({s.reason for s in res.failures}))
        a.update(software_versions())
        a["casadi_version"] = ca.__version__


# --------------------------------------------------------------------------- replay
def replay(case, controls: list[str], sol: Solution, tolerance: float = 1e-15) -> np.ndarray:
    """Integrate the case's dynamics with heyoka under a solution's controls and return the
    states at the collocation nodes ((N + 1, n_states); row 0 is ``sol.x0``).

    The controls are Hermite-Simpson's own interpolant: on each interval the quadratic through
    the node, midpoint and node values. An independent check of a transcription: the
    integrated states differ from the collocated ones only by the method's O(h^4) error.
    """
    import heyoka as hy

    from ..io.case_system import build_system

    system = build_system(case, need_weights=False)
    npar = len(system.par_values)
    m = len(controls)
    # u_j(t) = a_j + b_j s + c_j s^2, s = (t - t_k) / h; new parameters: t_k, h, then (a, b, c) per control
    tk, h = hy.par[npar], hy.par[npar + 1]
    s = (hy.time - tk) / h
    subs = {}
    for j, u in enumerate(controls):
        a, b, c = (hy.par[npar + 2 + 3 * j + i] for i in range(3))
        subs[hy.par[system.par_names.index(u)]] = a + s * (b + s * c)
    rhs = [hy.subs(r, subs) for r in system.rhs]
    pars = np.concatenate([system.par_values, np.zeros(2 + 3 * m)])
    ta = hy.taylor_adaptive(list(zip(system.state_vars, rhs)), sol.x0.copy(), pars=pars, tol=tolerance)
    N = (len(sol.t) - 1) // 2
    hstep = sol.tf / N
    out = [sol.x0.copy()]
    for k in range(N):
        uk, um, u1 = sol.u[2 * k], sol.u[2 * k + 1], sol.u[2 * k + 2]
        coef = np.stack([uk, -3 * uk + 4 * um - u1, 2 * uk - 4 * um + 2 * u1], axis=1)  # (m, 3)
        ta.pars[npar] = k * hstep
        ta.pars[npar + 1] = hstep
        ta.pars[npar + 2:] = coef.ravel()
        ta.time = k * hstep
        outcome = ta.propagate_until((k + 1) * hstep)[0]
        if outcome != hy.taylor_outcome.time_limit or not np.all(np.isfinite(ta.state)):
            raise NumericalError(f"replay: the integration stopped at t = {ta.time:.6g} ({outcome})")
        out.append(ta.state.copy())
    return np.array(out)
