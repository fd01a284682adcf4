"""DAgger for the drone G&CNET: optimal-control labels on the states the closed loop visits.

Cloning only the energy-optimal trajectories of ``ett generate case.yaml`` teaches the network
the optimal commands *on* those trajectories, not the feedback that brings a perturbed drone
back: a small command error rolls the drone (a 0.005 differential command is ~1 rad/s^2 of
roll acceleration), the closed loop leaves the data, and the gate is missed. DAgger (Ross,
Gordon & Bagnell 2011) aggregates data where the learned policy goes:

  round r: fly the current network from ``--flights`` starts drawn in the data's initial box
  (x..vz; seeds disjoint from the training data's and the held-out test's); record the state
  every ``--every`` s; solve the energy-optimal problem (case.yaml's Hermite-Simpson + IPOPT,
  ``ettcli.generators.collocation.solve_many``, every solution checked, failures dropped and counted) from
  up to ``--labels`` of those states; add every node of the new optimal trajectories; continue
  training on the aggregate (``--epochs`` epochs, Adam, the learning rate decaying).

The result is a cloning data file (``inputs``, ``outputs``, provenance: seeds, rounds, counts,
the base file's sha256) that ``ett train gate.yaml`` clones from scratch, as any other. The
closed-loop gate accuracy on the held-out starts (seed 7, the ETT box) is printed each round.

Usage: ``python cases/drone_racing/dagger.py [--base data/optimal.h5] [--out data/dagger.h5]``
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

from closed_loop import fly, held_out_starts, summary  # noqa: E402


def _train(model, X, Y, *, epochs, lr, decay, batch, rng, Xv=None, Yv=None):
    import torch

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=decay)
    _train_with(model, opt, sched, X, Y, epochs=epochs, batch=batch, rng=rng)
    Xt = torch.tensor(X, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    with torch.no_grad():
        tr = float(torch.mean((model(Xt) - Yt) ** 2))
        va = float("nan") if Xv is None else float(torch.mean((model(torch.tensor(Xv, dtype=torch.float32))
                                                               - torch.tensor(Yv, dtype=torch.float32)) ** 2))
    return tr, va


def _score(t: dict) -> float:
    """The monitor's figure of merit: the fraction within 10 cm less the fraction lost."""
    return t.get("within_10cm", 0.0) - t["missed_plane"] / t["flights"]


def _train_with(model, opt, sched, X, Y, *, epochs, batch, rng):
    import torch

    Xt = torch.tensor(X, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    for _ in range(epochs):
        order = torch.as_tensor(rng.permutation(len(X)))
        for s in range(0, len(X), batch):
            sel = order[s:s + batch]
            opt.zero_grad()
            torch.mean((model(Xt[sel]) - Yt[sel]) ** 2).backward()
            opt.step()
        sched.step()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=str(HERE / "data" / "optimal.h5"))
    ap.add_argument("--out", default=str(HERE / "data" / "dagger.h5"))
    ap.add_argument("--weights-out", default=None, help="also write the last round's network here")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--flights", type=int, default=200)
    ap.add_argument("--every", type=float, default=0.25, help="record a visited state every this many seconds")
    ap.add_argument("--labels", type=int, default=600, help="optimal-control problems solved per round")
    ap.add_argument("--init-weights", default=None, help="start from this network (no round-0 training)")
    ap.add_argument("--epochs0", type=int, default=150, help="epochs of the first network")
    ap.add_argument("--epochs", type=int, default=60, help="epochs after each aggregation")
    ap.add_argument("--polish", type=int, default=0, help="epochs of a last training on the aggregate (learning "
                    "rate 5e-4 decaying 0.97 per epoch), keeping the best network on the monitor flights every 25")
    ap.add_argument("--keep-best", action="store_true", help="end with the network that scored best on the "
                    "monitor flights (before each round and after the last), not the last one")
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args()

    import h5py
    import torch

    from ettcli import build_system, load_case
    from ettcli.atomic import atomic_path, check_writable
    from ettcli.training.torch_run import one_torch_thread
    from ettcli.generators.collocation import collocation_spec, solve_many
    from ettcli.model.networks import save_weights, siren_init
    from ettcli.training.torchnet import TorchNetwork

    out = Path(args.out)
    check_writable(out, args.force)
    ocp_case = load_case(HERE / "case.yaml")
    spec = collocation_spec(ocp_case)
    gate = load_case(HERE / "gate.yaml")
    net = gate.model.networks["N"]
    t_max = float(gate.model.event.t_max)
    with h5py.File(args.base, "r") as f:
        X, Y = f["inputs"][()], f["outputs"][()]
    base_sha = hashlib.sha256(Path(args.base).read_bytes()).hexdigest()
    n_base = len(X)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    lo = np.array([spec.initial[s][0] for s in ocp_case.model.state[:6]])
    hi = np.array([spec.initial[s][1] for s in ocp_case.model.state[:6]])
    log = []
    best = (-np.inf, None, -1)
    with one_torch_thread():
        if args.init_weights:
            from ettcli.model.networks import load_weights

            model = TorchNetwork(net, load_weights(net, Path(args.init_weights), "init-weights"), dtype=torch.float32)
        else:
            model = TorchNetwork(net, siren_init(net, rng), dtype=torch.float32)
        t0 = time.perf_counter()
        tr, _ = _train(model, X, Y, epochs=0 if args.init_weights else args.epochs0, lr=3e-3, decay=0.98,
                       batch=1024, rng=rng)
        print(f"round 0: {len(X)} pairs, mse {tr:.3g} ({time.perf_counter() - t0:.0f} s)", flush=True)
        for r in range(1, args.rounds + 1):
            system = build_system(gate, weights={"N": model.get_layers()})
            test = summary(fly(system, held_out_starts(system.x0, 100, 7), t_max))
            print(f"  held-out closed loop before round {r}: {json.dumps(test)}", flush=True)
            if _score(test) > best[0]:
                best = (_score(test), model.get_layers(), r - 1)
            starts = np.tile(system.x0, (args.flights, 1))
            starts[:, :6] = rng.uniform(lo, hi, (args.flights, 6))
            t1 = time.perf_counter()
            _, visited = fly(system, starts, t_max, tol=1e-10, record_dt=args.every)
            V = np.concatenate(visited)
            V = V[np.all(np.isfinite(V), axis=1)]
            # states the OCP can start from: inside the path bounds, before the gate plane
            keep = (np.abs(V[:, 6]) < 1.0) & (np.abs(V[:, 7]) < 1.0) & (V[:, 0] < -0.05)
            V = V[keep]
            pick = V[rng.choice(len(V), size=min(args.labels, len(V)), replace=False)]
            res = solve_many(ocp_case, spec, pick)
            Xn = np.concatenate([s.x for s in res.solutions]) if res.solutions else np.zeros((0, 16))
            Yn = np.concatenate([s.u for s in res.solutions]) if res.solutions else np.zeros((0, 4))
            va = float(np.mean((model(torch.tensor(Xn, dtype=torch.float32)).detach().numpy() - Yn) ** 2))
            X, Y = np.concatenate([X, Xn]), np.concatenate([Y, Yn])
            t2 = time.perf_counter()
            tr, _ = _train(model, X, Y, epochs=args.epochs, lr=1e-3, decay=0.97, batch=1024, rng=rng)
            row = {"round": r, "visited": int(len(V)), "solved": len(res.solutions), "failed": len(res.failures),
                   "mse_on_new_before": va, "pairs": int(len(X)), "mse": tr, "test_before": test,
                   "seconds_fly_solve": t2 - t1, "seconds_train": time.perf_counter() - t2}
            log.append(row)
            print(f"round {r}: {len(V)} visited states, {len(res.solutions)} solved / {len(res.failures)} failed; "
                  f"mse on the new states before {va:.3g}; {len(X)} pairs, mse {tr:.3g} "
                  f"({t2 - t1:.0f} s fly+solve, {row['seconds_train']:.0f} s train)", flush=True)
        system = build_system(gate, weights={"N": model.get_layers()})
        test = summary(fly(system, held_out_starts(system.x0, 100, 7), t_max))
        print(f"  held-out closed loop after round {args.rounds}: {json.dumps(test)}", flush=True)
        if _score(test) > best[0]:
            best = (_score(test), model.get_layers(), args.rounds)
        if args.keep_best and best[1] is not None:
            model.set_layers(best[1])
            print(f"  kept the network after round {best[2]} (monitor score {best[0]:.3f})", flush=True)
            log.append({"kept_round": best[2]})
        if args.polish:
            # model selection on the monitor flights (seed 7); the figures reported come from
            # other seeds (closed_loop.py --seed 8, validate's Monte Carlo)
            score = _score
            best, best_layers = score(test), model.get_layers()
            opt = torch.optim.Adam(model.parameters(), lr=5e-4)
            sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.97)
            for e in range(0, args.polish, 25):
                _train_with(model, opt, sched, X, Y, epochs=min(25, args.polish - e), batch=1024, rng=rng)
                system = build_system(gate, weights={"N": model.get_layers()})
                t = summary(fly(system, held_out_starts(system.x0, 100, 7), t_max))
                print(f"  polish {e + 25}: {json.dumps(t)}", flush=True)
                if score(t) > best:
                    best, best_layers = score(t), model.get_layers()
                log.append({"polish_epochs": e + 25, "test": t})
            model.set_layers(best_layers)
    with atomic_path(out, args.force) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("inputs", data=X, chunks=(min(4096, len(X)), 16))
            f.create_dataset("outputs", data=Y, chunks=(min(4096, len(X)), 4))
            f.create_dataset("from_base", data=np.arange(len(X)) < n_base)
            a = f.attrs
            a["generator"] = "cases/drone_racing/dagger.py (DAgger: OCP labels on closed-loop states)"
            a["base_file_sha256"] = base_sha
            a["base_pairs"] = n_base
            a["init_weights_sha256"] = (hashlib.sha256(Path(args.init_weights).read_bytes()).hexdigest()
                                        if args.init_weights else "")
            a["case_sha256"] = ocp_case.sha256
            a["gate_case_sha256"] = gate.sha256
            a["args"] = json.dumps(vars(args), sort_keys=True)
            a["rounds"] = json.dumps(log)
    if args.weights_out:
        from ettcli.model.networks import network_attrs

        # the normalisation and activation it was trained under, so a case naming it otherwise is refused
        save_weights(Path(args.weights_out), model.get_layers(), attrs={"trained_by": "cases/drone_racing/dagger.py",
                                                                         "seed": args.seed, **network_attrs(net)})
    print(f"wrote {out}: {len(X)} pairs ({n_base} base)")


if __name__ == "__main__":
    main()
