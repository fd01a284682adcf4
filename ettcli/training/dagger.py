"""DAgger: optimal-control labels on the states the closed loop itself visits.

Cloning a network on optimal trajectories teaches it the optimal commands *on* them, not the
feedback that brings a perturbed system back: a small command error takes the closed loop off
the data, where the network was never taught, and the error grows (the drone case: a 0.005
differential command is ~1 rad/s^2 of roll). DAgger (Ross, Gordon & Bagnell 2011) aggregates
data where the learned policy goes. A round of ``training.dagger``:

1. fly the current network from ``flights`` starts drawn uniformly in the ``initial`` box of
   ``labels_from``'s collocation generator (the box the optimal-control data came from; the
   other states at the case's ``initial_state``), with heyoka at ``tolerance``, recording the
   state every ``record_every`` until the event, ``event.t_max`` or a zero of one of
   ``stop_events`` (a tumble);
2. keep the finite recorded states where ``label_if`` holds (states the optimal-control problem
   can start from) and solve that problem (:func:`ettcli.generators.collocation.solve_many`:
   Hermite-Simpson and IPOPT, every solution checked, failures dropped and counted) from
   ``labels`` of them, drawn without replacement;
3. add every node of the solutions to the pairs, score the network on the new pairs before it
   has seen them (its error where it flies: the round's held-out figure), and train on the
   aggregate for ``epochs`` epochs (Adam, a new optimiser each round, the learning rate decaying).

``stages`` run one after another on the same network and pairs, each with its own seed and
rounds; a stage with ``keep: best`` ends with the network that scored best on the ``monitor``
flights (the full system, as ``validate`` flies it) before any of its rounds or after its last.
The pairs are written beside the weights (``<weights>.pairs.h5``), with their provenance, so
``ett train`` in cloning mode can train on them, as on any other cloning data. Training is in
float32 on one torch thread, with torch's kernels pinned (:mod:`ettcli.torch_kernels`), seeded:
a run is reproduced bit for bit on the same machine. There is no checkpoint: an interrupted run
writes nothing and is run again.
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError, TrainingDiverged
from ..figures import cloning_fit
from ..model.expressions import parse
from ..model.networks import file_sha256, heyoka_parameters, load_weights, siren_init
from ..torch_kernels import pin_torch_kernels, torch_kernels
from .cloning import adam_epoch, cloning_pairs
from .loop import outputs_together, write_outputs, write_summary
from .monitor import Names, checked_expression, monitor_outcomes, selection_score, success_mask
from .torch_run import one_torch_thread

__all__ = ["train_dagger"]

log = logging.getLogger("ett")


def train_dagger(case, spec, paths, *, force: bool, resume: bool, progress) -> dict:
    """Dagger mode (module docstring), on one torch thread with torch's kernels pinned."""
    if resume:
        raise InputError("resume", "dagger mode keeps no checkpoint (a round is flights and optimal-control solves, "
                                   "not epochs): run it again without resuming")
    pin_torch_kernels()
    with one_torch_thread():
        return _train(case, spec, paths, progress=progress)


def _fit(model, X, Y, *, epochs: int, lr: float, decay: float, batch: int, rng) -> None:
    """``epochs`` epochs of Adam (a new optimiser) on the mean squared error, minibatches in a
    permutation drawn from ``rng`` each epoch, the learning rate times ``decay`` after each."""
    import torch

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=decay)
    Xt = torch.tensor(X, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    for _ in range(epochs):
        adam_epoch(model, opt, sched, Xt, Yt, len(X), batch, rng)


def _mse(model, X, Y) -> float:
    import torch

    if len(X) == 0:
        return float("nan")
    with torch.no_grad():
        return float(torch.mean((model(torch.tensor(X, dtype=torch.float32)) - torch.tensor(Y, dtype=torch.float32))
                                ** 2))


def _recorder(system, t_end: float, tol: float, stops: list):
    """``fly(system, starts, every)``: the states visited every ``every`` by flights of ``system``
    from the full initial states ``starts``, one list entry per flight. Compiled once, for the
    structure of ``system``: each call flies with the parameters (the weights) of the ``system``
    it is given."""
    import heyoka as hy

    from ..engine.integrators import DIRECTIONS, integrator_kwargs

    ev = system.problem.event
    events = [hy.t_event(ev.expression, direction=getattr(hy.event_direction, DIRECTIONS[ev.direction]))]
    events += [hy.t_event(g) for g in stops]
    kw = {k: v for k, v in integrator_kwargs(system).items() if k != "tol"}
    ta = hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values, tol=tol, t_events=events, **kw)
    n_events = len(events)

    def fly(current, starts: np.ndarray, every: float) -> list[np.ndarray]:
        ta.pars[:] = current.par_values
        visited = []
        for x0 in starts:
            ta.state[:] = x0
            ta.time = system.t0
            seen = []
            while True:
                seen.append(ta.state.copy())
                oc = int(ta.propagate_until(min(ta.time + every, t_end))[0])
                if -n_events <= oc <= -1 or ta.time >= t_end or not np.all(np.isfinite(ta.state)):
                    break  # the event, a stop event, t_max, or a blown-up state
            visited.append(np.array(seen))
        return visited

    return fly


def _train(case, spec, paths, *, progress) -> dict:
    import torch

    from ..generators.collocation import collocation_spec, solve_many
    from ..io.case import load_case
    from ..io.case_system import build_system
    from ..uncertainty.distributions import input_model
    from .torchnet import TorchNetwork

    c = case.model
    where = case.at("training.dagger")
    dg = spec.dagger_model(case.at("training"))
    net = c.networks[spec.network]
    if not hasattr(c.event, "expression"):
        raise InputError(case.at("event"), "dagger mode flies the closed loop to an event {expression, direction, "
                                           "t_max}; this case has none")
    # --- the optimal-control case that labels states, against this one
    try:
        ocp_case = load_case(case.resolve(dg.labels_from))
        ocp = collocation_spec(ocp_case)
    except InputError as exc:
        raise InputError(f"{where}.labels_from", f"{dg.labels_from!r} does not label states ({exc}); name the "
                                                 "optimal-control case with a training.data.generator of kind "
                                                 "collocation") from None
    missing = [s for s in ocp_case.model.state if s not in c.state]
    if missing:
        raise InputError(f"{where}.labels_from", f"{dg.labels_from!r} has state(s) {missing} this case does not "
                                                 f"have; its problems start from this case's states "
                                                 f"({', '.join(c.state)})")
    not_ocp = [s for s in net.inputs if s not in ocp_case.model.state]
    if not_ocp:
        raise InputError(case.at(f"networks.{spec.network}.inputs"), f"{not_ocp} are not states of "
                                                                     f"{dg.labels_from!r}; its labels give the "
                                                                     "network's inputs from its states")
    if net.outputs != len(ocp.controls):
        raise InputError(case.at(f"networks.{spec.network}.outputs"), f"{net.outputs} outputs, and {dg.labels_from!r} "
                                                                      f"labels {len(ocp.controls)} controls "
                                                                      f"({', '.join(ocp.controls)})")
    ocp_from_case = [c.state.index(s) for s in ocp_case.model.state]  # this case's columns of the OCP's states
    net_from_ocp = [ocp_case.model.state.index(s) for s in net.inputs]  # the OCP's columns of the network's inputs
    box = sorted(ocp.initial, key=c.state.index)
    box_idx = [c.state.index(s) for s in box]
    lo = np.array([ocp.initial[s][0] for s in box], dtype=np.float64)
    hi = np.array([ocp.initial[s][1] for s in box], dtype=np.float64)
    # --- the expressions, checked before any work
    known = list(c.state) + list(c.parameters)
    label_if = None if dg.label_if is None else checked_expression(dg.label_if, f"{where}.label_if", known,
                                                         "a state or parameter", condition=True)
    stops = [checked_expression(text, f"{where}.stop_events[{i}]", known, "a state or parameter")
             for i, text in enumerate(dg.stop_events)]
    success = None if dg.monitor is None else checked_expression(dg.monitor.success, f"{where}.monitor.success",
                                                       list(case.outputs), "an output of the case", condition=True)
    for i, st in enumerate(dg.stages):
        if st.keep == "best" and dg.monitor is None:
            raise InputError(f"{where}.stages[{i}].keep", "best keeps the network that scored best on the monitor "
                                                          "flights, and there are none: add dagger.monitor, or keep "
                                                          "last")
    raw = c.training.get("dagger") or {}
    data_raw = c.training.get("data") or {}
    for key in ("logit_outputs", "groups"):
        if key in data_raw:
            raise InputError(case.at(f"training.data.{key}"), "is a cloning-mode key ("
                                                              + ("labels are the problem's controls as they are"
                                                                 if key == "logit_outputs" else
                                                                 "groups hold out validation data, and dagger holds "
                                                                 "out none") + "): remove it")
    if not dg.first_epochs:
        for key in ("first_learning_rate", "first_lr_decay"):
            if key in raw:
                raise InputError(f"{where}.{key}", "applies to first_epochs, and there are none: remove it, or set "
                                                   "first_epochs")
    if all(st.epochs is not None for st in dg.stages) and "epochs" in c.training:
        raise InputError(case.at("training.epochs"), "every stage sets its own epochs, so this one is not used: "
                                                     "remove it, or remove a stage's")
    if dg.init_weights is not None and dg.first_epochs:
        raise InputError(f"{where}.first_epochs", "trains a random start on the base pairs, and this run starts from "
                                                  "dagger.init_weights: remove it")
    if dg.init_weights is not None and "init_scale" in c.training:
        raise InputError(case.at("training.init_scale"), "scales a random start's last layer, and this run starts "
                                                         "from dagger.init_weights: remove it")
    mon_d = None
    if dg.monitor is not None:
        if c.uncertainty is None:
            raise InputError(case.at("uncertainty"), "missing: the monitor flights are drawn from the case's "
                                                     "uncertainty; give one, or remove dagger.monitor")
        model_in = input_model(c.uncertainty, list(c.expansion.variables), case.at("uncertainty"))
        model_in.require_sampling("the monitor flights of dagger mode")
        mon_d = model_in.sample(np.random.default_rng(dg.monitor.seed), dg.monitor.flights)[1]
    t_end = float(c.event.t_max)
    if not dg.record_every < t_end - float(c.t0):
        raise InputError(f"{where}.record_every", f"{dg.record_every:g} is not shorter than the flight (event.t_max - "
                                                  f"t0 = {t_end - float(c.t0):g}); record a few states per flight")
    # --- the base pairs and the starting network
    data = spec.data_model(case.at("training"))
    base_path = case.resolve(data.file)
    inputs = {base_path.resolve(): case.at("training.data.file")}
    if dg.init_weights is not None:
        inputs[case.resolve(dg.init_weights).resolve()] = f"{where}.init_weights"
    for key in ("pairs", "weights"):
        if paths[key].resolve() in inputs:
            raise InputError(inputs[paths[key].resolve()], f"{paths[key]} is also where this run writes its {key}; "
                                                           "write them elsewhere (the output option), or read "
                                                           "another file")
    X, Y, _ = cloning_pairs(case, spec, data, progress)
    n_base = len(X)
    seed0 = case.settings.seed if spec.seed is None else spec.seed
    init_sha = "siren-init"
    layers = None
    if dg.init_weights is not None:
        init_path = case.resolve(dg.init_weights)
        layers = load_weights(net, init_path, f"{where}.init_weights")
        init_sha = file_sha256(init_path)
    system = build_system(case, weights={spec.network: layers} if layers is not None else None,
                          need_weights=layers is not None)  # the case's system builds, before any work
    fly = _recorder(system, t_end, dg.tolerance, [system.resolver.expression(e) for e in stops])
    rounds_log: list = []
    history: list = []  # [epochs so far, mse on the aggregate, mse on the round's new pairs before, seconds]
    t_start = time.perf_counter()
    epochs_done = 0
    round_of = np.zeros(n_base, dtype=np.int64)  # the round that added each pair (0: the base pairs)
    traj_of = np.full(n_base, -1, dtype=np.int64)  # the new optimal trajectory each pair is a node of (-1: base)
    model = None
    kept = []

    def monitor(system) -> dict:
        cols, hit = monitor_outcomes(system, mon_d, stops)
        ok = success_mask(success, cols, hit)
        return {"flights": int(len(hit)), "missed": int(np.sum(~hit)), "success": float(np.mean(ok))}

    n_round = 0
    for k, stage in enumerate(dg.stages):
        seed = seed0 if stage.seed is None else stage.seed
        epochs = spec.epochs if stage.epochs is None else stage.epochs
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        if model is None:
            if layers is None:
                layers = siren_init(net, rng)
                W, b = layers[-1]
                layers[-1] = (W * spec.init_scale, b * spec.init_scale)
            model = TorchNetwork(net, layers, dtype=torch.float32)
            if dg.first_epochs:
                _fit(model, X, Y, epochs=dg.first_epochs, lr=dg.first_learning_rate or spec.learning_rate,
                     decay=dg.first_lr_decay, batch=spec.batch_size, rng=rng)
                epochs_done += dg.first_epochs
                history.append([epochs_done, _mse(model, X, Y), float("nan"), time.perf_counter() - t_start])
                if not np.isfinite(history[-1][1]):
                    raise TrainingDiverged(f"{where}.first_learning_rate: the training on the base pairs diverged "
                                           f"(mse {history[-1][1]!r}); lower it")
                log.info("dagger: %d base pairs, %d epochs: mse %.4g", n_base, dg.first_epochs, history[-1][1])
        best = (-np.inf, None, -1)
        for r in range(1, stage.rounds + 1):
            n_round += 1
            system = build_system(case, weights={spec.network: model.get_layers()})
            before = None
            if dg.monitor is not None:
                before = monitor(system)
                if selection_score(before) > best[0]:
                    best = (selection_score(before), model.get_layers(), r - 1)
            t1 = time.perf_counter()
            starts = np.tile(system.x0, (dg.flights, 1))
            starts[:, box_idx] = rng.uniform(lo, hi, (dg.flights, len(box_idx)))
            V = np.concatenate(fly(system, starts, dg.record_every))
            V = V[np.all(np.isfinite(V), axis=1)]
            n_visited = len(V)
            if label_if is not None:
                cols = Names({s: V[:, i] for i, s in enumerate(c.state)})
                cols.update({p: float(v) for p, v in c.parameters.items()})
                with np.errstate(all="ignore"):
                    V = V[np.broadcast_to(np.asarray(label_if.evaluate(cols.__getitem__, backend="numpy"),
                                                     dtype=bool), (len(V),))]
            if len(V) == 0:
                raise InputError(f"{where}.label_if", f"holds at none of the {n_visited} states the flights of stage "
                                                      f"{k + 1}, round {r} visited: no problem to solve; loosen it")
            pick = V[rng.choice(len(V), size=min(dg.labels, len(V)), replace=False)]
            res = solve_many(ocp_case, ocp, np.ascontiguousarray(pick[:, ocp_from_case]), progress)
            Xn = (np.concatenate([s.x[:, net_from_ocp] for s in res.solutions]) if res.solutions
                  else np.zeros((0, len(net.inputs))))
            Yn = np.concatenate([s.u for s in res.solutions]) if res.solutions else np.zeros((0, net.outputs))
            if not res.solutions:
                log.warning("dagger stage %d round %d: every one of the %d optimal-control problems failed (%s): no "
                            "pairs were added", k + 1, r, len(res.failures),
                            "; ".join(sorted({f.reason for f in res.failures})))
            new_before = _mse(model, Xn, Yn)
            X, Y = np.concatenate([X, Xn]), np.concatenate([Y, Yn])
            round_of = np.concatenate([round_of, np.full(len(Xn), n_round, dtype=np.int64)])
            first = int(traj_of.max()) + 1
            traj_of = np.concatenate([traj_of] + [np.full(len(s.t), first + j, dtype=np.int64)
                                                  for j, s in enumerate(res.solutions)])
            t2 = time.perf_counter()
            _fit(model, X, Y, epochs=epochs, lr=spec.learning_rate, decay=spec.lr_decay, batch=spec.batch_size,
                 rng=rng)
            epochs_done += epochs
            mse = _mse(model, X, Y)
            if not np.isfinite(mse):
                raise TrainingDiverged(f"{case.at('training.learning_rate')}: the training diverged in round "
                                       f"{n_round} (mse {mse!r}); lower it")
            history.append([epochs_done, mse, new_before, time.perf_counter() - t_start])
            row = {"stage": k + 1, "round": r, "seed": seed, "visited": n_visited, "labelled_from": int(len(V)),
                   "solved": len(res.solutions), "failed": len(res.failures),
                   "failure_reasons": sorted({s.reason for s in res.failures}), "new_pairs": int(len(Xn)),
                   "mse_on_new_before": new_before, "pairs": int(len(X)), "mse": mse, "monitor_before": before,
                   "seconds_fly_solve": t2 - t1, "seconds_train": time.perf_counter() - t2}
            rounds_log.append(row)
            log.info("dagger stage %d round %d: %d visited states (%d labellable), %d solved / %d failed; mse on the "
                     "new pairs before %.4g; %d pairs, mse %.4g%s", k + 1, r, n_visited, len(V), len(res.solutions),
                     len(res.failures), new_before, len(X), mse,
                     "" if before is None else f"; monitor before {before}")
        if dg.monitor is not None:
            after = monitor(build_system(case, weights={spec.network: model.get_layers()}))
            rounds_log.append({"stage": k + 1, "monitor_after": after})
            log.info("dagger stage %d: monitor after its last round %s", k + 1, after)
            if selection_score(after) > best[0]:
                best = (selection_score(after), model.get_layers(), stage.rounds)
            if stage.keep == "best":
                model.set_layers(best[1])
                log.info("dagger stage %d: kept the network after round %d (monitor score %.3f)", k + 1, best[2],
                         best[0])
        kept.append(best[2] if stage.keep == "best" else stage.rounds)
    layers = model.get_layers()
    result = {"mode": "dagger", "epochs": epochs_done, "seed": seed0, "stages": [s.model_dump() for s in dg.stages],
              "kept_rounds": kept, "rounds": rounds_log, "base_pairs": n_base, "pairs": int(len(X)),
              # the written network's (a stage that kept an earlier one ends with it, not the last round's)
              "final_loss": _mse(model, X, Y), "dagger": dg.model_dump(),
              "seconds": time.perf_counter() - t_start, "init_weights_sha256": init_sha,
              "labels_from": str(case.resolve(dg.labels_from)), "labels_case_sha256": ocp_case.sha256,
              "torch_kernels": torch_kernels()}
    with outputs_together(paths):
        _write_pairs(paths["pairs"], X, Y, round_of, traj_of, n_base, case, base_path, list(net.inputs), result)
        result["pairs_file"] = str(paths["pairs"])
        write_outputs(case, paths, net, heyoka_parameters(net, layers), history, result, data_path=base_path)
        sel = np.flatnonzero(round_of > 0)
        sel = sel if len(sel) else np.arange(min(len(X), 20000))
        with torch.no_grad():
            pred = model(torch.tensor(X[sel], dtype=torch.float32)).double().numpy()
        result["figure"] = cloning_fit(Y[sel], pred, history, paths["figure"], c.name)
        write_summary(paths, result)
    return result


def _write_pairs(path, X, Y, round_of, traj_of, n_base, case, base_path, inputs, result) -> None:
    """The aggregate pairs as cloning data (``inputs``, ``outputs``; ``round``: the round that
    added the pair, 0 for the base pairs; ``trajectory``: the new optimal trajectory it is a node
    of, in order, -1 for the base pairs), named columns and provenance."""
    import h5py

    from ..generators.collocation import load_casadi
    from ..jsonout import dumps
    from ..version import software_versions

    with atomic_path(path, force=True) as tmp:
        with h5py.File(tmp, "w") as f:
            chunk = max(1, min(4096, len(X)))
            f.create_dataset("inputs", data=X, chunks=(chunk, X.shape[1]))
            f.create_dataset("outputs", data=Y, chunks=(chunk, Y.shape[1]))
            f.create_dataset("round", data=round_of, chunks=(chunk,))
            f.create_dataset("trajectory", data=traj_of, chunks=(chunk,))
            a = f.attrs
            a["generator"] = "ett train (dagger): optimal-control labels on the states the closed loop visits"
            a["input_names"] = json.dumps(inputs)
            a["case"] = case.name
            a["case_sha256"] = case.sha256
            a["base_file"] = str(base_path)
            a["base_file_sha256"] = file_sha256(base_path)
            a["base_pairs"] = n_base
            a["labels_from"] = result["labels_from"]
            a["labels_case_sha256"] = result["labels_case_sha256"]
            a["init_weights_sha256"] = result["init_weights_sha256"]
            if getattr(case, "training_file", None) is not None:  # the block came from this file
                a["training_file"] = str(case.training_file)
                a["training_sha256"] = case.training_sha256
            a["dagger"] = dumps(result["dagger"])
            a["rounds"] = dumps(result["rounds"])  # strict JSON: a NaN error (no new pairs) is null
            a["torch_kernels"] = dumps(result["torch_kernels"])
            a.update(software_versions())
            a["casadi_version"] = load_casadi().__version__
