"""Closed-loop refinement of the drone G&CNET by differentiable simulation.

Cloning and DAgger (``dagger.py``) teach the network the optimal *commands*; what the gate
needs is the *outcome*: the crossing point. A command error of 0.005 (the cloned network's
rms is 0.008) rolls the drone by ~1 rad/s^2, so small imitation errors become a crossing
spread of ~10 cm. This script trains the network on the closed loop's outcome itself: it flies
a batch of starts from the ETT box (uniform +-0.5 m, +-1 m/s about gate.yaml's nominal start)
through the 16-state model written in torch (RK4, fixed step ``--dt``), finds each flight's
crossing of the gate plane (linear interpolation inside the crossing step, so that the
crossing point is differentiable), and descends

    mean over flights of  |(y, z)_cross|^2 / (0.1 m)^2                  (the gate's 10 cm)
                        + w_v |v_cross - (2, 0, 0) m/s|^2 / (1 m/s)^2    (the OCP's crossing velocity)
                        + w_e int sum(u^2) dt                            (the OCP's energy)
                        + w_a mean |N(s) - N_start(s)|^2 / 0.01^2        (stay near the optimal commands)

through the whole flight (back-propagation through time; gradients clipped). The last term
anchors the network to the DAgger network's commands on the states flown (0.01: the scale
of a command error that matters), so the refined policy stays near the energy-optimal one.
Model selection on heyoka flights of the monitor starts (seed 7, 100 flights; tolerance 1e-12)
every ``--check`` steps; reported figures come from other seeds (closed_loop.py --seed 8,
validate's Monte Carlo).

The torch model is written from the equations (not from the case file) and checked against
heyoka's right-hand side of gate.yaml at random states before training (``--check-model``
reports the largest relative difference).

Usage: ``python cases/drone_racing/finetune.py --init-weights weights/gcnet_dagger.h5 --out W.h5``
(the committed ``weights/gcnet.h5``: these defaults, 250 steps, about 20 minutes on one core; two
runs gave the same monitor figures at every check)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from ettcli.torch_kernels import pin_torch_kernels

pin_torch_kernels()  # torch's CPU kernels as `ett train` pins them, before torch is imported

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from closed_loop import BOX, fly, held_out_starts, summary  # noqa: E402

V_GATE = (2.0, 0.0, 0.0)  # the crossing velocity the optimal trajectories were solved for (case.yaml)


def _portable_args(args) -> dict:
    """The command line as provenance, without this machine's paths: the input files relative to
    the repository (or their names, outside it); where the outputs went is not recorded."""
    root = HERE.parents[1]
    out = {k: v for k, v in vars(args).items() if k not in ("out", "log", "force")}
    for k in ("case", "init_weights"):
        p = Path(out[k]).resolve()
        out[k] = str(p.relative_to(root)) if p.is_relative_to(root) else p.name
    return out


def make_rhs(P: dict, net):
    """The 16-state Bebop closed loop in torch: ``rhs(s) -> (s', u)``, rows are flights."""
    import torch

    def rhs(s):
        x, y, z, vx, vy, vz, phi, th, psi, p, q, r, w1, w2, w3, w4 = s.unbind(1)
        u = net(s)
        wc = P["wmin"] + 0.5 * (u + 1.0) * (P["wmax"] - P["wmin"])
        w = s[:, 12:16]
        dw = (wc - w) / P["tau"]
        cph, sph, cth, sth, cps, sps = torch.cos(phi), torch.sin(phi), torch.cos(th), torch.sin(th), torch.cos(psi), torch.sin(psi)
        R11, R12, R13 = cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps
        R21, R22, R23 = cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps
        R31, R32, R33 = -sth, sph * cth, cph * cth
        vbx = R11 * vx + R21 * vy + R31 * vz
        vby = R12 * vx + R22 * vy + R32 * vz
        vbz = R13 * vx + R23 * vy + R33 * vz
        wsum = w1 + w2 + w3 + w4
        T = -P["kw"] * (w1**2 + w2**2 + w3**2 + w4**2) - P["kh"] * (vbx**2 + vby**2) - P["kz"] * vbz * wsum
        Dx, Dy = -P["kx"] * vbx * wsum, -P["ky"] * vby * wsum
        Mx = P["kp"] * (w1**2 - w2**2 - w3**2 + w4**2) + P["kpv"] * vby
        My = P["kq"] * (w1**2 + w2**2 - w3**2 - w4**2) + P["kqv"] * vbx
        Mz = P["kr1"] * (-w1 + w2 - w3 + w4) + P["kr2"] * (-dw[:, 0] + dw[:, 1] - dw[:, 2] + dw[:, 3]) - P["krr"] * r
        d = torch.stack([
            vx, vy, vz,
            R11 * Dx + R12 * Dy + R13 * T, R21 * Dx + R22 * Dy + R23 * T, P["g"] + R31 * Dx + R32 * Dy + R33 * T,
            p + (sph * q + cph * r) * sth / cth, cph * q - sph * r, (sph * q + cph * r) / cth,
            (Mx - (P["Iz"] - P["Iy"]) * q * r) / P["Ix"], (My - (P["Ix"] - P["Iz"]) * p * r) / P["Iy"],
            (Mz - (P["Iy"] - P["Ix"]) * p * q) / P["Iz"],
        ], 1)
        return torch.cat([d, dw], 1), u

    return rhs


def rollout(rhs, s0, dt: float, t_max: float, anchor=None):
    """Fly the rows of ``s0`` with RK4 to the plane x = 0 (increasing): the crossing states,
    the crossing times, the energy int sum(u^2) dt to the crossing, the anchor term, and
    which flights crossed. Steps stop once every flight has crossed or at ``t_max``."""
    import torch

    n = len(s0)
    s = s0
    crossed = torch.zeros(n, dtype=torch.bool)
    cross_s = torch.zeros_like(s0)
    cross_t = torch.zeros(n, dtype=s0.dtype)
    energy = torch.zeros(n, dtype=s0.dtype)
    anch = torch.zeros(n, dtype=s0.dtype)
    steps = int(np.ceil(t_max / dt))
    for k in range(steps):
        k1, u = rhs(s)
        k2, _ = rhs(s + 0.5 * dt * k1)
        k3, _ = rhs(s + 0.5 * dt * k2)
        k4, _ = rhs(s + dt * k3)
        s1 = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        live = (~crossed).to(s0.dtype)
        energy = energy + live * dt * torch.sum(u**2, 1)
        if anchor is not None:
            anch = anch + live * torch.mean((u - anchor(s).detach()) ** 2, 1)
        new = (~crossed) & (s[:, 0] < 0) & (s1[:, 0] >= 0)
        if new.any():
            a = (-s[:, 0] / (s1[:, 0] - s[:, 0])).unsqueeze(1)
            sc = s + a * (s1 - s)
            m = new.unsqueeze(1)
            cross_s = torch.where(m, sc, cross_s)
            cross_t = torch.where(new, (k + a[:, 0]) * dt, cross_t)
            crossed = crossed | new
        s = s1
        if bool(crossed.all()):
            break
        # a tumbling or diverging flight is stopped (as closed_loop.py counts it lost)
        bad = (~crossed) & ((s[:, 6].abs() > 1.4) | (s[:, 7].abs() > 1.4) | ~torch.isfinite(s).all(1))
        if bad.any():
            s = torch.where(bad.unsqueeze(1), s.detach().nan_to_num(0.0), s)
    n_steps = max(1, k + 1)
    return cross_s, cross_t, energy, anch / n_steps, crossed, s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default=str(HERE / "gate.yaml"))
    ap.add_argument("--init-weights", required=True)
    ap.add_argument("--out", required=True, help="the refined network's weights file")
    ap.add_argument("--log", default=None, help="a JSON log of the steps and monitor scores")
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--batch", type=int, default=128, help="flights per step")
    ap.add_argument("--dt", type=float, default=0.02, help="RK4 step, s")
    ap.add_argument("--lr", type=float, default=1e-5)
    ap.add_argument("--w-velocity", type=float, default=1.0)
    ap.add_argument("--w-energy", type=float, default=1.0)
    ap.add_argument("--w-anchor", type=float, default=0.01)
    ap.add_argument("--clip", type=float, default=1.0, help="gradient norm clip")
    ap.add_argument("--check", type=int, default=25, help="heyoka monitor flights every this many steps")
    ap.add_argument("--seed", type=int, default=77)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args()

    import torch

    from ettcli import build_system, load_case
    from ettcli.atomic import check_writable
    from ettcli.model.networks import load_weights, network_attrs, save_weights
    from ettcli.training.torchnet import TorchNetwork

    out = Path(args.out)
    check_writable(out, args.force)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    case = load_case(args.case)
    spec = case.model.networks["N"]
    t_max = float(case.model.event.t_max)
    layers0 = load_weights(spec, Path(args.init_weights), "init-weights")
    model = TorchNetwork(spec, layers0, dtype=torch.float64)
    start = TorchNetwork(spec, layers0, dtype=torch.float64)
    for p_ in start.parameters():
        p_.requires_grad_(False)
    system = build_system(case, weights={"N": layers0})  # the network trained from, not the case's
    P = dict(zip(system.par_names, map(float, system.par_values)))
    rhs = make_rhs(P, model)

    # the torch model against heyoka's compiled right-hand side of the case, at random states
    import heyoka as hy

    cf = hy.cfunc(system.rhs, system.state_vars)
    S = np.tile(system.x0, (64, 1))
    S[:, :6] += rng.uniform(-1, 1, (64, 6)) * BOX
    S[:, 6:12] += rng.uniform(-0.3, 0.3, (64, 6))
    S[:, 12:] += rng.uniform(-400, 400, (64, 4))
    hy_d = cf(np.ascontiguousarray(S.T), pars=np.repeat(system.par_values[:, None], 64, 1)).T
    with torch.no_grad():
        th_d = rhs(torch.tensor(S))[0].numpy()
    rel = float(np.max(np.abs(th_d - hy_d) / (np.abs(hy_d).max(0) + 1e-300)))
    print(f"torch model vs heyoka's right-hand side at 64 random states: max rel. difference {rel:.2e}", flush=True)
    if rel > 1e-10:
        raise SystemExit(f"the torch model disagrees with gate.yaml's ({rel:.2e}): not training on it")

    def monitor(layers):
        sysw = build_system(case, weights={"N": layers})
        return summary(fly(sysw, held_out_starts(sysw.x0, 100, 7), t_max))

    def score(t):
        """Monitor flights within 10 cm less those lost; ties (all within) by the 90% distance."""
        return (t.get("within_10cm", 0.0) - t["missed_plane"] / t["flights"], -t.get("q90_distance_m", np.inf))

    t0 = monitor(model.get_layers())
    best = (score(t0), model.get_layers(), 0)
    log = [{"step": 0, "monitor": t0}]
    print(f"step 0: monitor {json.dumps(t0)}", flush=True)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    x0 = torch.tensor(system.x0)
    vg = torch.tensor(V_GATE, dtype=torch.float64)
    for step in range(1, args.steps + 1):
        tic = time.perf_counter()
        s0 = x0.repeat(args.batch, 1)
        s0[:, :6] += torch.tensor(rng.uniform(-1, 1, (args.batch, 6)) * BOX)
        cs, ct, en, an, crossed, last = rollout(rhs, s0, args.dt, t_max, anchor=start)
        miss = (cs[:, 1] ** 2 + cs[:, 2] ** 2) / 0.1**2
        vel = torch.sum((cs[:, 3:6] - vg) ** 2, 1)
        # a flight that never crossed: pull it towards the plane (its last x) instead
        lost = torch.where(crossed, torch.zeros_like(miss), last[:, 0].clamp(max=0.0) ** 2 / 0.1**2 + 100.0)
        loss_i = torch.where(crossed, miss + args.w_velocity * vel, lost) + args.w_energy * en + args.w_anchor * an / 0.01**2
        loss = loss_i.mean()
        opt.zero_grad()
        loss.backward()
        gn = float(torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip))
        opt.step()
        d = torch.sqrt(cs[crossed, 1] ** 2 + cs[crossed, 2] ** 2).detach().numpy()
        row = {"step": step, "loss": float(loss.detach()), "grad_norm": gn, "crossed": int(crossed.sum()),
               "median_cm": float(np.median(d) * 100) if len(d) else None,
               "within_10cm": float(np.mean(d < 0.1)) if len(d) else 0.0,
               "energy": float(en.detach().mean()), "anchor": float(an.detach().mean()), "seconds": time.perf_counter() - tic}
        print(json.dumps(row), flush=True)
        if step % args.check == 0 or step == args.steps:
            t = monitor(model.get_layers())
            row["monitor"] = t
            print(f"step {step}: monitor {json.dumps(t)}", flush=True)
            if score(t) > best[0]:
                best = (score(t), model.get_layers(), step)
        log.append(row)
    print(f"kept the network of step {best[2]} (monitor: {best[0][0]:.3f} within 10 cm less lost, 90% distance "
          f"{-best[0][1]:.4f} m)", flush=True)
    save_weights(out, best[1], attrs={
        "trained_by": "cases/drone_racing/finetune.py (closed-loop refinement by differentiable simulation)",
        "seed": args.seed, "kept_step": best[2], "args": json.dumps(_portable_args(args), sort_keys=True),
        "init_weights_sha256": hashlib.sha256(Path(args.init_weights).read_bytes()).hexdigest(),
        "case_sha256": case.sha256, **network_attrs(spec)})
    if args.log:
        Path(args.log).write_text(json.dumps(log, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
