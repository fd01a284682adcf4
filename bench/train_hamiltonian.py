"""Benchmark: a training iteration of the binary-asteroid Hamiltonian neural ODE (941 parameters),
ett's heyoka gradients against torchdiffeq, on the real case.

The case is ``cases/binary_asteroid/learn.yaml``: state ``(x, y, z, px, py, pz)``,
``H = |p|^2/2 + y px - x py - (1 - mu)/r1 - mu/r2 + s N(q)``, ``N`` a SIREN 3 -> [20, 20, 20] -> 1
(``omega0 = 3``, ``input_bounds``), 941 parameters. The parameter point is the shipped trained
weights (``weights/n_theta.h5``); the data are the case's arcs (``data/arcs.h5``) less the
held-out ones: 360 arcs of 20 observations, 6,840 pairs of consecutive observations, all with
``dt = 0.5/19``. The loss is the case's, ``L = mean_i sum_k ((Phi(t_{i+1}; x_i) - x_{i+1})_k / s_k)^2``
over a mini-batch of pairs, ``s_k = 1e-4`` on every state (``loss_scale``). Gradients are taken
with respect to the network block (``N.0`` .. ``N.940``) in heyoka's parameter layout (all
weights, SIREN hidden weights premultiplied by ``omega0``, then all biases).

Methods, all in this one process on the same data, weights and mini-batches (one epoch's
permutation of the training pairs from one seeded numpy Generator, cut into ``--batch``):

* ``dopri5``       ``torchdiffeq.odeint`` (dopri5), gradient by autograd through the solver.
                   **The baseline of every ratio.**
* ``odeint_adj``   ``torchdiffeq.odeint_adjoint`` (dopri5 forward and backward, same rtol/atol);
* ``ett-forward``  :class:`ettcli.training.sensitivities.ForwardSensitivity` (heyoka, first-order
                   variational equations w.r.t. the weights, ``n + nP`` = 5,652 equations, one
                   pair per SIMD lane);
* ``ett-adjoint``  :class:`ettcli.training.sensitivities.AdjointSensitivity` (heyoka, the paper's Taylor
                   adjoint: state forward, then ``2n + P`` = 953 equations backward).

The torch twin: :class:`ettcli.training.torchnet.TorchNetwork` (float64, ett's SIREN convention
``sin(omega0 W z + b)``) inside the same Hamiltonian, Hamilton's equations by torch autograd
(``dq/dt = dH/dp``, ``dp/dt = -dH/dq``, ``torch.autograd.grad`` with ``create_graph`` whenever
gradients are recorded, so the parameter gradient flows through the vector field). torch
integrates a mini-batch as one ``(B, 6)`` state from 0 to ``dt`` (the pairs share ``dt`` and
the system is autonomous; both are checked); ett gets each pair's own ``(t_i, t_{i+1})``.
torch runs on one thread (``--torch-threads``), as heyoka's batch integrators do.

Tolerances: heyoka ``tol = 1e-12`` (the case's ``training.tolerance``); dopri5
``rtol = atol = 1e-13`` (``--rtol``/``--atol``), chosen so that dopri5's achieved state error
(printed, ~4e-13) stays below heyoka's nominal 1e-12. Over one ``dt`` a Taylor step is exact
to rounding (heyoka at 1e-12 takes one step per pair and matches the reference to the bit), while
dopri5 at ``rtol = atol = 1e-12`` misses by ~4e-12; the printed dopri5 tolerance scan gives error
and iteration time at other tolerances, so the ranking can be read at any of them. The
reference is ett's forward sensitivities at heyoka ``tol = 1e-15``, itself checked against a
``high_accuracy`` heyoka integration at the same tolerance forced to 16 steps per ``dt``.

Printed:

0. the twin check: torch's and heyoka's right-hand sides (and H) at observed states;
1. state errors at ``t_{i+1}`` against the reference, and the dopri5 tolerance scan;
2. gradient agreement at the trained weights on one mini-batch: pairwise
   ``max |g_a - g_b| / max |g_b|``, each against the reference, and against central
   differences of the reference loss (Richardson-extrapolated from steps 1e-3 and 5e-4, good to
   ~1e-10 here) at the largest-gradient parameter of each layer block;
3. time per training iteration (loss + gradient of one mini-batch, median over ``--reps``
   mini-batches after 2 warm-ups, the methods interleaved on each mini-batch), its ratio to
   dopri5 in this run, and ett's integrator build times (JIT; not in the iteration times);
   a method slower than ``--cap-seconds`` per iteration (warm-up) is capped at 3 repetitions (said
   so). The fastest method is named.

Usage: ``python bench/train_hamiltonian.py [--reps 100] [--batch 64] [--torch-threads 1] [--quick]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import heyoka as hy
import numpy as np
import torch
import torchdiffeq
from torch import nn

from ettcli import build_system, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.io.case import training_spec
from ettcli.model.networks import layers_from_heyoka, load_weights, parameter_scales
from ettcli.training.sensitivities import ForwardSensitivity
from ettcli.model.system import depends_on_time
from ettcli.training.torchnet import TorchNetwork
from ettcli.training.data import load_arcs, pairs

from _gradients import GradientProblem, build_engines, rel  # bench/, beside this script

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "binary_asteroid" / "learn.yaml"
NETWORK = "N"
REF_TOL = 1e-15
METHODS = ["dopri5", "odeint_adj", "ett-forward", "ett-adjoint"]
TORCH = ("dopri5", "odeint_adj")
SCAN_TOLS = [1e-10, 1e-11, 1e-12, 1e-13, 1e-14]
# the case's Hamiltonian, as the twin below writes it
EXPECTED_H = "0.5*(px**2 + py**2 + pz**2) + y*px - x*py - (1 - mu)/r1 - mu/r2 + s*N[0]"


# --------------------------------------------------------------------------- the torch twin
class HamiltonianField(nn.Module):
    """``f(t, z) = (dH/dp, -dH/dq)`` of the case's Hamiltonian, the network a :class:`TorchNetwork`
    (odeint_adjoint finds its parameters)."""

    def __init__(self, spec, layers, mu: float, s: float):
        super().__init__()
        self.net = TorchNetwork(spec, layers, dtype=torch.float64)
        self.mu, self.s = float(mu), float(s)

    def hamiltonian(self, z: torch.Tensor) -> torch.Tensor:
        x, y, zz, px, py, pz = z.unbind(-1)
        mu = self.mu
        r1 = torch.sqrt((x + mu) ** 2 + y**2 + zz**2)
        r2 = torch.sqrt((x - 1 + mu) ** 2 + y**2 + zz**2)
        return (0.5 * (px**2 + py**2 + pz**2) + y * px - x * py - (1 - mu) / r1 - mu / r2
                + self.s * self.net(z[..., :3])[..., 0])

    def forward(self, t, z):
        graph = torch.is_grad_enabled()  # odeint_adjoint's forward pass runs under no_grad
        with torch.enable_grad():
            if not z.requires_grad:
                z = z.detach().requires_grad_(True)
            dH = torch.autograd.grad(self.hamiltonian(z).sum(), z, create_graph=graph)[0]
        return torch.cat([dH[..., 3:], -dH[..., :3]], dim=-1)


# --------------------------------------------------------------------------- the problem
class Problem(GradientProblem):
    """The case's system and engines, the torch twin, the data. Weights travel as heyoka's
    parameter block ``theta`` of the network."""

    def __init__(self, args):
        self.case = load_case(CASE)
        c = self.case.model
        self.system = build_system(self.case)  # loads weights/n_theta.h5
        self.spec = c.networks[NETWORK]
        if list(self.spec.inputs) != ["x", "y", "z"] or c.hamiltonian is None \
                or " ".join(c.hamiltonian.expression.split()) != EXPECTED_H:
            raise SystemExit(f"{CASE}: not the Hamiltonian the torch twin implements ({EXPECTED_H})")
        if any(depends_on_time(r) for r in self.system.rhs):
            raise SystemExit("the case's dynamics depend on t: torch's one-span batching would be wrong")
        self.P = self.spec.n_parameters
        off = self.system.par_names.index(f"{NETWORK}.0")
        self.idx = list(range(off, off + self.P))
        self.theta0 = self.system.par_values[self.idx].copy()
        layers = load_weights(self.spec, self.case.resolve(self.spec.weights), "weights")
        for (W, b), (W2, b2) in zip(layers, layers_from_heyoka(self.spec, self.theta0)):
            assert np.allclose(W, W2, rtol=1e-15, atol=0) and np.allclose(b, b2, rtol=1e-15, atol=0)
        self.pscale = parameter_scales(self.spec)

        tspec = training_spec(self.case)
        data = tspec.data_model("training")
        arcs = load_arcs(self.case.resolve(data.file), data, list(c.state), "training.data")
        held = set(data.held_out)
        self.n_arcs, self.n_held = len(arcs), len(held)
        self.train_arcs = [a for i, a in enumerate(arcs) if i not in held]
        self.t0, self.x0, self.t1, self.x1 = pairs(self.train_arcs)
        dts = self.t1 - self.t0
        self.dt = float(dts[0])
        if not np.allclose(dts, self.dt, rtol=1e-12, atol=0):
            raise SystemExit(f"the pairs' dt differ ({dts.min()} .. {dts.max()}): torch's one-span batching "
                             "would be wrong")
        self.loss_scale = np.array([(tspec.loss_scale or {}).get(s, 1.0) for s in c.state])
        self.tol = args.tol if args.tol is not None else tspec.tolerance
        self.case_gradient = tspec.gradient

        # ett engines; memory=False: each engine builds (and is timed with) its own plain integrator
        cache = IntegratorCache(enabled=False, memory=False)
        self.engines, self.build_s = build_engines(self.system, self.idx, self.loss_scale, self.tol, cache)
        t = time.perf_counter()
        self.ref = ForwardSensitivity(self.system, self.idx, self.loss_scale, REF_TOL, cache)
        self.build_s["reference"] = time.perf_counter() - t

        self.field = HamiltonianField(self.spec, layers, c.parameters["mu"], c.parameters["s"])
        self.rtol, self.atol = args.rtol, args.atol

    # ---- batches
    def batch(self, sel):
        sel = np.sort(sel)
        return self.t0[sel], self.x0[sel], self.t1[sel], self.x1[sel]

    # ---- the torch side (GradientProblem has the rest)
    def set_torch(self, theta: np.ndarray) -> None:
        self.field.net.set_layers(layers_from_heyoka(self.spec, theta))

    def torch_gradient(self) -> np.ndarray:
        """The gradient w.r.t. heyoka's block: d/dW of the file weights, / omega0 for SIREN hidden
        weights (heyoka holds omega0 W); a parameter autograd never reached (the output bias, which
        no derivative of H sees) has gradient 0."""
        lins = self.field.net.linears

        def g(p):
            return np.zeros(p.numel()) if p.grad is None else p.grad.detach().numpy().ravel()

        return np.concatenate([g(lin.weight) for lin in lins] + [g(lin.bias) for lin in lins]) / self.pscale

    def solve(self, method: str, batch, rtol=None, atol=None):
        """torch's ``Phi(t_{i+1}; x_i)`` of a mini-batch, all pairs as one ``(B, 6)`` state."""
        _, x0, _, _ = batch
        odeint = torchdiffeq.odeint if method == "dopri5" else torchdiffeq.odeint_adjoint
        span = torch.tensor([0.0, self.dt], dtype=torch.float64)
        return odeint(self.field, torch.as_tensor(x0), span, method="dopri5",
                      rtol=self.rtol if rtol is None else rtol, atol=self.atol if atol is None else atol)[-1]

    def torch_loss(self, method: str, batch, **tols):
        s = torch.as_tensor(self.loss_scale)
        r = (self.solve(method, batch, **tols) - torch.as_tensor(batch[3])) / s
        return (r * r).sum(dim=1).mean()


# --------------------------------------------------------------------------- measurements
def check_twin(prob: Problem, rng: np.random.Generator, n: int = 256) -> None:
    """Section 0: torch's and heyoka's f (and H) at ``n`` observed states."""
    sysm = prob.system
    cf = hy.cfunc(list(sysm.rhs) + [sysm.hamiltonian], vars=sysm.state_vars, compact_mode=True)
    X = prob.x0[rng.choice(len(prob.x0), size=n, replace=False)]
    pars = np.repeat(prob.full_pars(prob.theta0)[: cf.nparams, None], n, axis=1)
    out = cf(np.ascontiguousarray(X.T), pars=pars).T
    prob.set_torch(prob.theta0)
    with torch.no_grad():
        z = torch.as_tensor(X)
        f_t = prob.field(0.0, z).numpy()
        H_t = prob.field.hamiltonian(z).numpy()
    df, dH = np.abs(f_t - out[:, :6]), np.abs(H_t - out[:, 6])
    print(f"\n0. the torch twin at {n} observed states (random training x_i): max |f_torch - f_heyoka| = "
          f"{df.max():.1e} (max |f| = {np.abs(out[:, :6]).max():.3g}), max |H_torch - H_heyoka| = {dH.max():.1e} "
          f"(max |H| = {np.abs(out[:, 6]).max():.3g})")
    print("   per state, max |diff|: " + ", ".join(f"{s} {d:.1e}" for s, d in zip(sysm.state_names, df.max(axis=0))))
    if df.max() > 1e-10 * max(1.0, np.abs(out[:, :6]).max()):
        print("   WARNING: the right-hand sides disagree; the torch twin is not the case's system")


def ref_self_check(prob: Problem, b) -> float:
    """The reference against an independent heyoka integration: high_accuracy, tol 1e-15, at most
    dt/16 per step (16 steps where the reference takes one)."""
    sysm = prob.system
    ta = hy.taylor_adaptive(sysm.ode, np.zeros(sysm.n_states), tol=REF_TOL, high_accuracy=True, compact_mode=True)
    p = prob.full_pars(prob.theta0)
    ta.pars[:] = p[: ta.pars.shape[0]]
    t0, x0, t1, _ = b
    out = np.empty_like(x0)
    for i in range(len(t0)):
        ta.state[:] = x0[i]
        ta.time = float(t0[i])
        res = ta.propagate_until(float(t1[i]), max_delta_t=(t1[i] - t0[i]) / 16)
        if res[0] != hy.taylor_outcome.time_limit:
            raise SystemExit(f"the reference check integration failed: {res[0]}")
        out[i] = ta.state
    return float(np.abs(out - prob.predict("reference", prob.theta0, b)).max())


def report_accuracy(prob: Problem, b, args) -> None:
    """Section 1."""
    theta = prob.theta0
    x_ref = prob.predict("reference", theta, b)
    dx = np.abs(b[3] - x_ref).max()
    e_ett = np.abs(prob.predict("ett-forward", theta, b) - x_ref).max()
    e_adj = np.abs(prob.predict("ett-adjoint", theta, b) - x_ref).max()
    e_dp = np.abs(prob.predict("dopri5", theta, b) - x_ref).max()
    steps = [int(r[3]) for r in prob.engines["ett-adjoint"].plain.propagate_res]
    print(f"\n1. state error at t_(i+1), one mini-batch of {len(b[0])} pairs, max |Phi - Phi_ref| (max |Phi_ref - "
          f"x_(i+1)|, the model's misfit: {dx:.1e})")
    print(f"   reference (ett, heyoka tol {REF_TOL:g}) vs high_accuracy heyoka, 16 steps per dt: "
          f"{ref_self_check(prob, b):.1e}")
    print(f"   ett   heyoka tol {prob.tol:g}: {e_ett:.1e} (plain integrator of ett-forward), {e_adj:.1e} "
          f"(of ett-adjoint); steps per pair: {min(steps)}..{max(steps)}")
    print(f"   dopri5 rtol/atol {args.rtol:g}/{args.atol:g} (used below): {e_dp:.1e}")
    if args.scan_reps == 0:
        return
    print(f"   dopri5 tolerance scan (rtol = atol): state error; dopri5 loss + gradient, median of "
          f"{args.scan_reps} on this mini-batch")
    for tol in SCAN_TOLS:
        err = np.abs(prob.predict("dopri5", theta, b, rtol=tol, atol=tol) - x_ref).max()
        prob.value_and_grad("dopri5", theta, b, rtol=tol, atol=tol)
        ts = []
        for _ in range(args.scan_reps):
            t = time.perf_counter()
            prob.value_and_grad("dopri5", theta, b, rtol=tol, atol=tol)
            ts.append(time.perf_counter() - t)
        print(f"      {tol:7.0e}   error {err:.1e}   {1e3 * statistics.median(ts):8.2f} ms")


def report_gradients(prob: Problem, b, args) -> None:
    """Section 2."""
    theta = prob.theta0
    vg = {m: prob.value_and_grad(m, theta, b) for m in METHODS}
    g = {m: v[1] for m, v in vg.items()}
    L_ref = prob.ref_loss(theta, b)
    g_ref = prob.ref_grad(theta, b)
    # layer blocks of heyoka's layout: W0, W1, ..., then b0, b1, ...
    shapes = [(o, n) for o, n in [(lin.out_features, lin.in_features) for lin in prob.field.net.linears]]
    sizes = [o * n for o, n in shapes] + [o for o, _ in shapes]
    names = [f"W{i}" for i in range(len(shapes))] + [f"b{i}" for i in range(len(shapes))]
    blocks = np.split(np.arange(prob.P), np.cumsum(sizes)[:-1])
    live = [(nm, blk) for nm, blk in zip(names, blocks) if np.abs(g_ref[blk]).max() > 0]
    dead = [(nm, blk) for nm, blk in zip(names, blocks) if np.abs(g_ref[blk]).max() == 0]
    fd_idx = [int(blk[np.argmax(np.abs(g_ref[blk]))]) for _, blk in live]
    h = args.fd_step

    def central(j, step):
        e = np.zeros(prob.P)
        e[j] = step
        return (prob.ref_loss(theta + e, b) - prob.ref_loss(theta - e, b)) / (2 * step)

    # Richardson-extrapolated central differences, O(h^4): at h = 1e-3 they reproduce the reference
    # to ~1e-10 here, where plain central differences reach ~1e-8 at best (h ~ 1e-5, rounding-limited)
    fd = np.array([(4 * central(j, h / 2) - central(j, h)) / 3 for j in fd_idx])

    def vs_fd(gr):
        return float(np.max(np.abs(gr[fd_idx] - fd) / np.abs(fd)))

    print(f"\n2. gradients at the trained weights, one mini-batch of {len(b[0])} pairs (reference loss "
          f"{L_ref:.9e}; max |g_ref| = {np.abs(g_ref).max():.3e})")
    print("   loss, relative to the reference: " + ", ".join(f"{m} {abs(vg[m][0] - L_ref) / L_ref:.1e}"
                                                             for m in METHODS))
    print(f"   max |g_row - g_col| / max |g_col|; reference: ett forward sensitivities at tol {REF_TOL:g}; "
          f"central diff: max relative error at the largest-|g| parameter of each block "
          f"({', '.join(f'{nm}: N.{j}' for (nm, _), j in zip(live, fd_idx))}) of Richardson-extrapolated "
          f"central differences of the reference loss (steps {h:g} and {h / 2:g})")
    print(f"   {'':12s}" + "".join(f"{m:>13s}" for m in METHODS) + f"{'reference':>13s}{'central diff':>14s}")
    for a in METHODS:
        cells = "".join(f"{'-':>13s}" if a == c else f"{rel(g[a], g[c]):13.1e}" for c in METHODS)
        print(f"   {a:12s}{cells}{rel(g[a], g_ref):13.1e}{vs_fd(g[a]):14.1e}")
    print(f"   {'reference':12s}{'':{13 * len(METHODS)}s}{'-':>13s}{vs_fd(g_ref):14.1e}")
    for nm, blk in dead:
        print(f"   {nm} (N.{blk[0]}..N.{blk[-1]}) has gradient 0 in the reference (it enters H as a constant, so no "
              "derivative of H sees it); max |g| there: "
              + ", ".join(f"{m} {np.abs(g[m][blk]).max():.1e}" for m in METHODS))


def time_iterations(prob: Problem, batches, reps: int, cap: float, warmup: int = 2):
    """Median seconds per loss + gradient, the methods interleaved on the same mini-batches."""
    theta = prob.theta0
    first = {}
    for i, b in enumerate(batches[:warmup]):
        for m in METHODS:
            t = time.perf_counter()
            prob.value_and_grad(m, theta, b)
            first[m] = time.perf_counter() - t  # the last warm-up
    n_reps = {m: (min(reps, 3) if first[m] > cap else reps) for m in METHODS}
    ts = {m: [] for m in METHODS}
    for k, b in enumerate(batches[warmup : warmup + reps]):
        for m in METHODS:
            if k >= n_reps[m]:
                continue
            t = time.perf_counter()
            prob.value_and_grad(m, theta, b)
            ts[m].append(time.perf_counter() - t)
    return ts, n_reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=100, help="timed iterations per method (after 2 warm-ups)")
    ap.add_argument("--batch", type=int, default=64, help="observation pairs per mini-batch (the case's batch_size)")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch intra-op threads (1: one core, like heyoka's batch integrators)")
    ap.add_argument("--tol", type=float, default=None, help="heyoka tolerance of the ett engines (default: the "
                                                             "case's training.tolerance, 1e-12)")
    ap.add_argument("--rtol", type=float, default=1e-13, help="torchdiffeq rtol (dopri5, both ways)")
    ap.add_argument("--atol", type=float, default=1e-13, help="torchdiffeq atol (dopri5, both ways)")
    ap.add_argument("--scan-reps", type=int, default=5, help="repetitions per tolerance of the dopri5 scan (0: skip)")
    ap.add_argument("--fd-step", type=float, default=1e-3,
                    help="central-difference step h (heyoka's parameter units; extrapolated from h and h/2)")
    ap.add_argument("--cap-seconds", type=float, default=5.0,
                    help="a method slower than this per iteration (warm-up) gets 3 timed repetitions")
    ap.add_argument("--seed", type=int, default=0, help="of the mini-batches")
    ap.add_argument("--quick", action="store_true", help="--reps 20 --scan-reps 0")
    args = ap.parse_args()
    if args.quick:
        args.reps, args.scan_reps = 20, 0
    if args.reps < 1 or args.batch < 1 or args.scan_reps < 0:
        ap.error("--reps and --batch need to be >= 1, --scan-reps >= 0")

    torch.set_num_threads(args.torch_threads)
    wall = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    prob = Problem(args)
    n_pairs = len(prob.t0)
    if args.batch > n_pairs:
        ap.error(f"--batch: at most {n_pairs} pairs")
    # mini-batches as training draws them: epochs of permutations, cut into --batch
    need = args.reps + 2
    batches = []
    while len(batches) < need:
        order = rng.permutation(n_pairs)
        batches += [prob.batch(order[s : s + args.batch]) for s in range(0, n_pairs - args.batch + 1, args.batch)]
    batches = batches[:need]

    B = prob.engines["ett-adjoint"].B
    print(f"binary-asteroid Hamiltonian neural ODE ({CASE.relative_to(ROOT)}): N 3 -> {prob.spec.hidden} sin "
          f"(omega0 {prob.spec.omega0:g}) -> 1, {prob.P} parameters at the shipped weights "
          f"({prob.spec.weights}); the case trains with gradient: {prob.case_gradient}")
    print(f"data: {prob.n_arcs} arcs less {prob.n_held} held out = {len(prob.train_arcs)} arcs, {n_pairs} pairs, "
          f"dt = {prob.dt:.6g}; mini-batches of {args.batch}; loss scale {prob.loss_scale[0]:g} on every state")
    print(f"tolerances: ett (heyoka) tol = {prob.tol:g}; torchdiffeq dopri5 rtol = {args.rtol:g}, atol = "
          f"{args.atol:g} (odeint_adjoint: the same both ways); reference: heyoka tol = {REF_TOL:g}")
    print(f"heyoka {hy.__version__}, SIMD batch {B}; torch {torch.__version__} on {torch.get_num_threads()} "
          f"thread(s), torchdiffeq {torchdiffeq.__version__}; equations: ett-forward "
          f"{prob.engines['ett-forward'].ta.state.shape[0]}, ett-adjoint {prob.engines['ett-adjoint'].ta.state.shape[0]} "
          f"(+ the {prob.system.n_states}-state plain integrator)")

    check_twin(prob, rng)
    report_accuracy(prob, batches[0], args)
    report_gradients(prob, batches[0], args)

    ts, n_reps = time_iterations(prob, batches, args.reps, args.cap_seconds)
    med = {m: statistics.median(v) for m, v in ts.items()}
    print(f"\n3. time per training iteration (loss + gradient of {args.batch} pairs; median over the same "
          f"mini-batches after 2 warm-ups, methods interleaved); ett's integrator builds (JIT, each with its own "
          f"plain integrator) are not in it: " + ", ".join(f"{m} {s:.2f} s" for m, s in prob.build_s.items()))
    for m in METHODS:
        q = np.percentile(ts[m], [25, 75]) if len(ts[m]) > 1 else (ts[m][0], ts[m][0])
        note = f"   (capped: > {args.cap_seconds:g} s per iteration)" if n_reps[m] < args.reps else ""
        print(f"   {m:12s} {1e3 * med[m]:9.3f} ms  [IQR {1e3 * q[0]:8.3f} .. {1e3 * q[1]:8.3f}]  reps {len(ts[m]):4d}  "
              f"ratio vs dopri5 {med[m] / med['dopri5']:6.3f}  (dopri5 / this = {med['dopri5'] / med[m]:6.2f}){note}")
    fastest = min(med, key=med.get)
    others = sorted((m for m in METHODS if m != fastest), key=med.get)
    iters = -(-n_pairs // args.batch)
    print(f"   fastest: {fastest}, " + ", ".join(f"{med[m] / med[fastest]:.2f}x faster than {m}" for m in others))
    print(f"   one epoch ({iters} iterations of {args.batch} pairs) at these medians: "
          + ", ".join(f"{m} {iters * med[m]:.2f} s" for m in METHODS))
    print(f"\ntotal wall time {time.perf_counter() - wall:.1f} s")


if __name__ == "__main__":
    main()
