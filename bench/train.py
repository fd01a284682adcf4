"""Benchmark: a neural-ODE training iteration with ett's heyoka gradients, against torchdiffeq.

The problem of heyoka.py's NeuralODEs_II notebook (torchdiffeq's ``ode_demo``): the spiral
``(x', y') = (x^3, y^3) A``, ``A = [[-0.1, 2], [-2, -0.1]]``, from ``(2, 0)``, observed at 1000
points of ``t in [0, 25]`` (heyoka, tol 1e-15), learned by ``(x', y') = FFNN(x^3, y^3)`` with one
tanh hidden layer (50 units: 252 parameters). The loss is the paper's, over consecutive
observations: ``L = mean_i ||Phi(t_{i+1}; x_i, theta) - x_{i+1}||^2`` over a mini-batch of pairs.

Methods, all in this one process on the same data, network, initial weights and mini-batches
(drawn from one seeded numpy Generator):

* ``dopri5``       ``torchdiffeq.odeint`` (dopri5), gradient by autograd through the solver.
                   **The baseline of every ratio.**
* ``odeint_adj``   ``torchdiffeq.odeint_adjoint`` (dopri5 forward and backward);
* ``ett-forward``  :class:`ettcli.training.sensitivities.ForwardSensitivity` (heyoka, variational
                   equations w.r.t. the weights, one pair per SIMD lane);
* ``ett-adjoint``  :class:`ettcli.training.sensitivities.AdjointSensitivity` (heyoka, Taylor adjoint).

torch integrates a mini-batch as one ``(B, 2)`` state from 0 to ``dt`` (the pairs share ``dt``
and the ODE is autonomous); ett gets each pair's own ``(t_i, t_{i+1})``. torch runs on one
thread (``--torch-threads``), as heyoka's batch integrators do. Tolerances: heyoka ``tol``
1e-8, dopri5 ``rtol = atol = 1e-8`` (nominally equal; the achieved state errors are printed:
over one ``dt`` a Taylor step is exact to rounding, while torchdiffeq steps past ``t_{i+1}``
and reads it off its dense-output interpolant).

Printed:

1. gradient agreement at the initial weights on one mini-batch: the state error of each
   integrator against a tol-1e-15 heyoka reference, the pairwise max relative gradient
   differences (``max |g_a - g_b| / max |g_b|``), each against the reference gradient and
   against central differences of the loss for a few parameters;
2. time per training iteration (loss + gradient of one mini-batch, median over ``--reps``
   after a warm-up), and its ratio to dopri5 measured in this run;
3. the loss reached: ``--iterations`` Adam steps (lr ``--lr``) from the same weights on the same
   mini-batches, ett with ``ettcli.training.optim.Adam``, torch with ``torch.optim.Adam`` (the same
   algorithm); the full-data loss of each result, evaluated by the same reference integrator;
4. scaling: (2) for the wider hidden layers of ``--hidden`` (``--scaling-reps`` repeats; 200
   units are 1,002 parameters, 400 are 2,002, 1000 are 5,002, 2000 are 10,002), with the
   fastest method at each size.

Usage: ``python bench/train.py [--iterations 300] [--hidden 200 400 1000 2000] [--quick]``
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import heyoka as hy
import numpy as np
import torch
import torchdiffeq
from torch import nn

from ettcli import build_system, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.model.networks import heyoka_parameters, layers_from_heyoka, siren_init
from ettcli.training.optim import Adam
from ettcli.training.sensitivities import ForwardSensitivity

from _gradients import GradientProblem, build_engines, rel  # bench/, beside this script

A_TRUE = np.array([[-0.1, 2.0], [-2.0, -0.1]])
X0_TRUE = (2.0, 0.0)
T_END, N_OBS = 25.0, 1000
REF_TOL = 1e-15
NOTEBOOK_HIDDEN = 50
METHODS = ["dopri5", "odeint_adj", "ett-forward", "ett-adjoint"]

CASE_YAML = """\
name: spiral
state: [x, y]
networks:
  f: {{inputs: ["x**3", "y**3"], hidden: [{hidden}], outputs: 2, activation: tanh}}
dynamics: {{x: "f[0]", y: "f[1]"}}
initial_state: {{x: 2.0, y: 0.0}}
event: {{time: 1.0}}
expansion: {{variables: [x], order: 1}}
"""


# --------------------------------------------------------------------------- data
def spiral_data() -> tuple[np.ndarray, np.ndarray]:
    """The ground truth observed at ``linspace(0, 25, 1000)``: ``(t, X)``, ``X`` of shape (1000, 2)."""
    x, y = hy.make_vars("x", "y")
    (a11, a12), (a21, a22) = A_TRUE.tolist()
    x3, y3 = x * x * x, y * y * y  # products: heyoka's pow recurrence divides by the base (y = 0 at t = 0)
    # (x', y') = (x^3, y^3) @ A
    ta = hy.taylor_adaptive([(x, a11 * x3 + a21 * y3), (y, a12 * x3 + a22 * y3)], list(X0_TRUE), tol=REF_TOL)
    t = np.linspace(0.0, T_END, N_OBS)
    res = ta.propagate_grid(t)
    if res[0] != hy.taylor_outcome.time_limit:
        raise SystemExit(f"the ground truth integration failed: {res[0]}")
    return t, res[-1].copy()


# --------------------------------------------------------------------------- the two sides
class VectorField(nn.Module):
    """The torch twin of the case network, ``f(t, y) = FFNN(y^3)`` (odeint_adjoint finds the
    parameters of a module)."""

    def __init__(self, hidden: int):
        super().__init__()
        self.hidden = nn.Linear(2, hidden, dtype=torch.float64)
        self.out = nn.Linear(hidden, 2, dtype=torch.float64)

    def forward(self, t, y):
        return self.out(torch.tanh(self.hidden(y**3)))

    def set_layers(self, layers) -> None:
        with torch.no_grad():
            for lin, (W, b) in zip((self.hidden, self.out), layers):
                lin.weight.copy_(torch.from_numpy(W))
                lin.bias.copy_(torch.from_numpy(b))

    def layers(self, grad: bool = False):
        """``[(W0, b0), (W1, b1)]`` as numpy, of the weights or (``grad``) of their gradients."""

        def get(p):
            return (p.grad if grad else p).detach().numpy().copy()

        return [(get(lin.weight), get(lin.bias)) for lin in (self.hidden, self.out)]


class Problem(GradientProblem):
    """One network size: the ett system and engines, the torch twin, the initial weights.

    Weights travel as heyoka's parameter block ``theta`` (all weights, then all biases)."""

    def __init__(self, hidden: int, args, workdir: Path, rng: np.random.Generator, reference: bool):
        path = workdir / f"spiral{hidden}.yaml"
        path.write_text(CASE_YAML.format(hidden=hidden))
        case = load_case(path)
        self.system = build_system(case, need_weights=False)
        self.spec = case.model.networks["f"]
        self.P = self.spec.n_parameters
        off = self.system.par_names.index("f.0")
        self.idx = list(range(off, off + self.P))
        cache = IntegratorCache(enabled=False)
        scale = np.ones(self.system.n_states)
        self.engines, self.build_s = build_engines(self.system, self.idx, scale, args.tol, cache)
        # the reference: forward sensitivities (and the plain integrator) at tol 1e-15
        self.ref = ForwardSensitivity(self.system, self.idx, scale, REF_TOL, cache) if reference else None
        # torch's default nn.Linear initialisation, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), drawn from rng
        self.theta0 = heyoka_parameters(self.spec, siren_init(self.spec, rng))
        self.field = VectorField(hidden)
        self.rtol, self.atol = args.rtol, args.atol

    def set_torch(self, theta: np.ndarray) -> None:
        self.field.set_layers(layers_from_heyoka(self.spec, theta))

    def torch_theta(self, grad: bool = False) -> np.ndarray:
        return heyoka_parameters(self.spec, self.field.layers(grad))

    def torch_gradient(self) -> np.ndarray:
        return self.torch_theta(grad=True)

    def solve(self, method: str, batch, rtol=None, atol=None):
        """torch's ``Phi(t_{i+1}; x_i)`` of a mini-batch, all pairs as one ``(B, 2)`` state."""
        t0, x0, t1, _ = batch
        odeint = torchdiffeq.odeint if method == "dopri5" else torchdiffeq.odeint_adjoint
        span = torch.tensor([0.0, float(t1[0] - t0[0])], dtype=torch.float64)
        return odeint(self.field, torch.as_tensor(x0), span, method="dopri5",
                      rtol=self.rtol if rtol is None else rtol, atol=self.atol if atol is None else atol)[-1]

    def torch_loss(self, method: str, batch, **tols):
        return ((self.solve(method, batch, **tols) - torch.as_tensor(batch[3])) ** 2).sum(dim=1).mean()


# --------------------------------------------------------------------------- measurements
def time_iterations(prob: Problem, theta: np.ndarray, batches, reps: int, warmup: int = 2) -> dict:
    """Median seconds per loss + gradient, each method on the same ``reps`` mini-batches."""
    out = {}
    for m in METHODS:
        for b in batches[:warmup]:
            prob.value_and_grad(m, theta, b)
        ts = []
        for b in batches[warmup : warmup + reps]:
            t = time.perf_counter()
            prob.value_and_grad(m, theta, b)
            ts.append(time.perf_counter() - t)
        out[m] = statistics.median(ts)
    return out


def train(prob: Problem, method: str, theta0: np.ndarray, batches, lr: float) -> tuple[np.ndarray, float, float]:
    """``len(batches)`` Adam steps; returns the weights, the wall time and the last mini-batch loss."""
    t = time.perf_counter()
    if method in prob.engines:
        opt, theta = Adam(len(theta0), lr), theta0.copy()
        for b in batches:
            loss, grad = prob.value_and_grad(method, theta, b)
            theta = opt.step(theta, grad)
        return theta, time.perf_counter() - t, loss
    prob.set_torch(theta0)
    opt = torch.optim.Adam(prob.field.parameters(), lr=lr)
    for b in batches:
        opt.zero_grad()
        loss = prob.torch_loss(method, b)
        loss.backward()
        opt.step()
    return prob.torch_theta(), time.perf_counter() - t, loss.item()


def warm_torch_optim() -> None:
    """The first ``torch.optim`` step of a process pays a one-off import (~0.6 s here): not training."""
    p = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))
    p.grad = torch.ones(1, dtype=torch.float64)
    torch.optim.Adam([p]).step()


def report_gradients(prob: Problem, theta: np.ndarray, b, args) -> dict:
    """Section 1; returns each method's gradient."""
    x_ref = prob.predict("reference", theta, b)
    err = {m: np.abs(prob.predict(m, theta, b) - x_ref).max() for m in ("dopri5", "ett-forward")}
    print(f"\n1. gradients at the initial weights, one mini-batch (loss {prob.ref_loss(theta, b):.6e})")
    print(f"   max state error at t_(i+1) vs the reference: ett tol {args.tol:g}: {err['ett-forward']:.1e}; "
          f"dopri5 rtol/atol {args.rtol:g}/{args.atol:g}: {err['dopri5']:.1e}")
    g = {m: prob.value_and_grad(m, theta, b)[1] for m in METHODS}
    g_ref = prob.ref_grad(theta, b)
    # central differences of the reference loss at the largest component of each block (W0, W1, b0, b1)
    H = prob.spec.hidden[0]
    blocks = np.split(np.arange(prob.P), np.cumsum([2 * H, 2 * H, H]))
    fd_idx = [int(blk[np.argmax(np.abs(g_ref[blk]))]) for blk in blocks]
    h = 1e-5
    fd = np.empty(len(fd_idx))
    for k, j in enumerate(fd_idx):
        e = np.zeros(prob.P)
        e[j] = h
        fd[k] = (prob.ref_loss(theta + e, b) - prob.ref_loss(theta - e, b)) / (2 * h)

    def vs_fd(gr):
        return np.max(np.abs(gr[fd_idx] - fd) / np.abs(fd))

    print(f"   max |g_row - g_col| / max |g_col|; reference: ett forward sensitivities at tol {REF_TOL:g}; "
          f"central diff: max relative error at parameters {fd_idx} (h = {h:g})")
    print(f"   {'':12s}" + "".join(f"{m:>13s}" for m in METHODS) + f"{'reference':>13s}{'central diff':>14s}")
    for a in METHODS:
        cells = "".join(f"{'-':>13s}" if a == c else f"{rel(g[a], g[c]):13.1e}" for c in METHODS)
        print(f"   {a:12s}{cells}{rel(g[a], g_ref):13.1e}{vs_fd(g[a]):14.1e}")
    print(f"   {'reference':12s}{'':{13 * len(METHODS)}s}{'-':>13s}{vs_fd(g_ref):14.1e}")
    return g


def report_training(prob: Problem, theta0: np.ndarray, batches, everything, args) -> None:
    """Section 3."""
    print(f"\n3. loss reached: {args.iterations} Adam steps, lr {args.lr:g}, same initial weights and mini-batches; "
          f"full-data loss over all {len(everything[0])} pairs by the reference integrator "
          f"(initial {prob.ref_loss(theta0, everything):.6e})")
    warm_torch_optim()
    runs = {m: train(prob, m, theta0, batches, args.lr) for m in METHODS}
    wall0 = runs["dopri5"][1]
    for m, (theta, wall, last) in runs.items():
        print(f"   {m:12s} full-data loss {prob.ref_loss(theta, everything):.6e}   last mini-batch {last:.3e}   "
              f"{wall:6.2f} s (ratio {wall / wall0:6.3f})   weights vs ett-forward "
              f"{rel(theta, runs['ett-forward'][0]):.1e}")
    print("   weights vs ett-forward: max |theta - theta_ett-forward| / max |theta_ett-forward| after training")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=300, help="Adam steps of the loss-reached comparison")
    ap.add_argument("--hidden", type=int, nargs="*", default=[200, 400, 1000, 2000],
                    help=f"hidden sizes of the scaling table, beside the notebook's {NOTEBOOK_HIDDEN} "
                         "(200: 1,002 parameters, 400: 2,002)")
    ap.add_argument("--reps", type=int, default=50, help=f"timed iterations per method, {NOTEBOOK_HIDDEN} units")
    ap.add_argument("--scaling-reps", type=int, default=20, help="timed iterations per method, --hidden sizes")
    ap.add_argument("--batch", type=int, default=32, help="observation pairs per mini-batch")
    ap.add_argument("--lr", type=float, default=1e-2)
    ap.add_argument("--tol", type=float, default=1e-8, help="heyoka tolerance of the ett engines")
    ap.add_argument("--rtol", type=float, default=1e-8, help="torchdiffeq rtol (dopri5, both ways)")
    ap.add_argument("--atol", type=float, default=1e-8, help="torchdiffeq atol (dopri5, both ways)")
    ap.add_argument("--seed", type=int, default=0, help="of the weights and the mini-batches")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch intra-op threads (1: one core, like heyoka's integrators)")
    ap.add_argument("--quick", action="store_true",
                    help="--iterations 60 --reps 10 --scaling-reps 5 --hidden 200 400")
    args = ap.parse_args()
    if args.quick:
        args.iterations, args.reps, args.scaling_reps, args.hidden = 60, 10, 5, [200, 400]
    if min(args.iterations, args.reps, args.scaling_reps, args.batch) < 1 or args.batch > N_OBS - 1:
        ap.error(f"--iterations, --reps, --scaling-reps need to be >= 1, --batch in [1, {N_OBS - 1}]")

    torch.set_num_threads(args.torch_threads)
    rng = np.random.default_rng(args.seed)
    t_obs, X = spiral_data()
    n_pairs = N_OBS - 1

    def batch(sel):
        sel = np.sort(sel)
        return t_obs[sel], X[sel], t_obs[sel + 1], X[sel + 1]

    def draw(k):
        return [batch(rng.choice(n_pairs, size=args.batch, replace=False)) for _ in range(k)]

    with tempfile.TemporaryDirectory() as tmp:
        prob = Problem(NOTEBOOK_HIDDEN, args, Path(tmp), rng, reference=True)
        theta0 = prob.theta0
        time_batches = draw(args.reps + 2)
        train_batches = draw(args.iterations)
        print(f"spiral neural ODE: 2 -> {prob.spec.hidden} tanh -> 2, {prob.P} parameters; {n_pairs} pairs, "
              f"mini-batches of {args.batch}, dt = {t_obs[1] - t_obs[0]:.6g}; torch {torch.__version__} on "
              f"{torch.get_num_threads()} thread(s)")
        print(f"tolerances: ett (heyoka) tol = {args.tol:g}; torchdiffeq dopri5 rtol = {args.rtol:g}, "
              f"atol = {args.atol:g}; reference: heyoka tol = {REF_TOL:g}")

        g = report_gradients(prob, theta0, time_batches[0], args)

        # ---- 2. time per iteration
        tm = time_iterations(prob, theta0, time_batches, args.reps)
        rows = [(NOTEBOOK_HIDDEN, prob.P, args.reps, tm, max(rel(g[m], g["ett-forward"]) for m in METHODS),
                 prob.build_s)]
        print(f"\n2. time per training iteration (loss + gradient of {args.batch} pairs; median of {args.reps} "
              f"after 2 warm-ups); ett's integrator builds (JIT) are not in it: "
              + ", ".join(f"{m} {s:.2f} s" for m, s in prob.build_s.items()))
        for m in METHODS:
            print(f"   {m:12s} {1e3 * tm[m]:8.3f} ms   ratio vs dopri5 {tm[m] / tm['dopri5']:6.3f}   "
                  f"(dopri5 time / this = {tm['dopri5'] / tm[m]:5.2f})")

        report_training(prob, theta0, train_batches, batch(np.arange(n_pairs)), args)

        # ---- 4. scaling
        for hidden in args.hidden:
            p = Problem(hidden, args, Path(tmp), rng, reference=False)
            th = p.theta0
            bs = draw(args.scaling_reps + 2)
            gh = {m: p.value_and_grad(m, th, bs[0])[1] for m in METHODS}
            rows.append((hidden, p.P, args.scaling_reps, time_iterations(p, th, bs, args.scaling_reps),
                         max(rel(gh[m], gh["ett-forward"]) for m in METHODS), p.build_s))
    print("\n4. scaling: ms per training iteration (median), (ratio = time / dopri5's at the same size)")
    print(f"   {'hidden':>6s} {'params':>6s} {'reps':>4s}" + "".join(f"{m:>19s}" for m in METHODS)
          + f"{'grad diff':>11s}{'ett builds (s)':>16s}   fastest")
    for hidden, P, reps, tm, diff, build in rows:
        cells = "".join(f"{1e3 * tm[m]:10.2f} ({tm[m] / tm['dopri5']:5.2f})" for m in METHODS)
        builds = " / ".join(f"{build[m]:.2f}" for m in ("ett-forward", "ett-adjoint"))
        print(f"   {hidden:6d} {P:6d} {reps:4d}{cells}{diff:11.1e}{builds:>16s}   {min(tm, key=tm.get)}")
    print("   grad diff: max over the methods of max |g - g_ett-forward| / max |g_ett-forward| on the first "
          "mini-batch; ett builds: forward / adjoint, JIT, not in the times")


if __name__ == "__main__":
    main()
