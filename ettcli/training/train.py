"""``ett train``: fit a case's network (and chosen physical parameters) to data.

* ``trajectory`` mode: observed time series; the loss over consecutive observations with
  gradients from heyoka (:mod:`ettcli.training.sensitivities`), Adam in numpy.
* ``cloning`` mode: behavioural cloning of (state -> control) pairs with torch
  (:mod:`ettcli.training.cloning`).
* ``closed_loop`` mode: training on the closed loop's outcome at the event, by differentiable
  simulation of the case's dynamics in torch (:mod:`ettcli.training.closed_loop`).
* ``dagger`` mode: cloning on optimal-control labels of the states the closed loop visits,
  round after round (:mod:`ettcli.training.dagger`).

All are seeded, show a progress bar with the loss, checkpoint every
``checkpoint_every`` epochs (and on Ctrl-C) so a resumed run continues an interrupted one
exactly (dagger mode, whose rounds are flights and solves, keeps no checkpoint), write the weights where the case's network points (never overwriting without
``force``), a CSV training log and a PNG of the fit beside them.

An epoch costs the same at epoch 20,000 as at epoch 1: the in-memory history is only
appended to, a checkpoint names how many of its rows it covers, and the rows themselves go
to an append-only journal beside the checkpoint (:class:`HistoryJournal`); the full history
is written once, to the log, at the end.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, check_writable
from ..engine.cache import IntegratorCache
from ..errors import InputError
from ..figures import trajectory_fit
from ..io.case import LoadedCase, training_spec
from ..io.case_system import build_system
from ..model.networks import file_sha256, heyoka_parameters, parameter_scales, siren_init
from .cloning import train_cloning, validation_split
from .data import load_arcs, pairs
from .loop import (HistoryJournal, check_finite_parameters, checkpoint_tie, outputs_together, resume_from,
                   rhs_uses_parameters, run_epochs, training_seconds)
from .loop import write_outputs as _write_outputs
from .loop import write_summary as _write_summary
from .optim import Adam
from .sensitivities import TrajectoryLoss

__all__ = ["train", "output_paths", "HistoryJournal"]

log = logging.getLogger("ett")


def output_paths(case: LoadedCase, spec) -> dict:
    net = case.model.networks[spec.network] if spec.network else None
    if net is not None and net.weights is None:
        raise InputError(case.at(f"networks.{spec.network}.weights"), "missing: set the file the trained weights "
                                                                      "are written to, e.g. weights/u.h5")
    if net is not None:
        w = case.resolve(net.weights)
        if w.suffix.lower() not in (".h5", ".hdf5"):
            raise InputError(case.at(f"networks.{spec.network}.weights"), f"{net.weights!r}: ett train writes "
                                                                          "HDF5 weights; use a .h5 path")
        base = w
    else:
        base = case.directory / f"{case.name}.parameters"
    return {"weights": base if net is not None else None, "log": base.with_name(base.name + ".log.csv"),
            "figure": base.with_name(base.name + ".fit.png"), "checkpoint": base.with_name(base.name + ".ckpt.h5"),
            "summary": base.with_name(base.name + ".train.json")}


def _tie(case: LoadedCase, spec, data_path: Path) -> dict:
    """The checkpoint's tie to its case, training block and data (:func:`ettcli.training.loop.checkpoint_tie`);
    checkpoints of the era of physical parameters in absolute units differ."""
    return checkpoint_tie(case.sha256, spec, file_sha256(data_path), "physical-parameters-relative")


def _save_checkpoint(path: Path, payload: dict) -> None:
    import h5py

    with atomic_path(path, force=True) as tmp:
        with h5py.File(tmp, "w") as f:
            for k, v in payload.items():
                if isinstance(v, (dict, list, str)):
                    f.attrs[k] = json.dumps(v)
                else:
                    f.create_dataset(k, data=np.asarray(v))


def _load_checkpoint(path: Path) -> dict:
    """A trajectory-mode checkpoint (HDF5) as a dict; an unreadable file is an error at ``resume``."""
    import h5py

    out = {}
    try:
        with h5py.File(path, "r") as f:
            for k, v in f.attrs.items():
                out[k] = json.loads(v)
            for k in f:
                out[k] = f[k][()]
    except (OSError, ValueError) as exc:
        raise InputError("resume", f"{path} is not a checkpoint ett wrote ({type(exc).__name__}); delete it and run "
                                   "without resuming") from None
    return out


def train(case: LoadedCase, *, force: bool = False, resume: bool = False, progress=None,
          cache: IntegratorCache | None = None, epochs: int | None = None) -> dict:
    """Train ``case``'s network (and chosen parameters) in its training mode; the summary dict."""
    spec = training_spec(case)
    if epochs is not None and spec.mode == "dagger":  # the stages' own epochs would override it unseen
        raise InputError("epochs", "dagger mode trains epochs per round, set in the training block (training.epochs, "
                                   "a stage's epochs): remove the option")
    if epochs is not None:
        spec.epochs = epochs
    paths = output_paths(case, spec)
    if spec.mode == "dagger":  # the aggregate pairs, beside the weights
        paths["pairs"] = paths["weights"].with_name(paths["weights"].name + ".pairs.h5")
    for key in ("weights", "log", "figure", "summary", "pairs"):
        if paths.get(key) is not None and not resume:
            check_writable(paths[key], force)
    # a run overwrites, then deletes, the checkpoint of an interrupted one: not without force
    ckpt = paths["checkpoint"].with_suffix(".pt") if spec.mode in ("cloning", "closed_loop") else paths["checkpoint"]
    if not resume and not force and ckpt.exists():
        raise InputError("resume", f"{ckpt} is the checkpoint of an interrupted run; pass `resume` to continue it, "
                                   "or `force` to start over (it is then replaced)")
    if spec.mode == "cloning":
        return train_cloning(case, spec, paths, force=force, resume=resume, progress=progress)
    if spec.mode == "closed_loop":
        from .closed_loop import train_closed_loop  # imports torch: only in this mode

        return train_closed_loop(case, spec, paths, force=force, resume=resume, progress=progress)
    if spec.mode == "dagger":
        from .dagger import train_dagger  # imports torch: only in this mode

        return train_dagger(case, spec, paths, force=force, resume=resume, progress=progress)
    return _train_trajectory(case, spec, paths, resume=resume, progress=progress, cache=cache)


def _train_trajectory(case, spec, paths, *, resume, progress, cache) -> dict:
    """Trajectory mode: Adam on the loss over observation pairs, gradients from heyoka."""
    c = case.model
    cache = cache or IntegratorCache(enabled=False)
    seed = case.settings.seed if spec.seed is None else spec.seed
    rng = np.random.default_rng(seed)
    data = spec.data_model(case.at("training"))
    system = build_system(case, need_weights=False)
    arcs = load_arcs(case.resolve(data.file), data, list(c.state), case.at("training.data"))
    for j, i in enumerate(data.held_out):  # indices into the arcs in natural order of their names
        if not 0 <= i < len(arcs):
            shown = ", ".join(f"{k}: {a.name!r}" for k, a in enumerate(arcs[:5])) + (", ..." if len(arcs) > 5 else "")
            raise InputError(case.at(f"training.data.held_out[{j}]"),
                             f"got {i}; held_out lists arc indices 0..{len(arcs) - 1} in the natural order of their "
                             f"names ({shown}); an index outside held out nothing")
    held = set(data.held_out)
    train_arcs = [a for i, a in enumerate(arcs) if i not in held]
    if not train_arcs:
        raise InputError(case.at("training.data.held_out"), "holds out every arc; keep at least one for training")
    t0, x0, t1, x1 = pairs(train_arcs)
    n_pairs = len(t0)
    val, tr = validation_split(rng, n_pairs, spec.validation_fraction)  # at least one pair when asked for
    if len(tr) == 0:
        raise InputError(case.at("training.validation_fraction"), "leaves no training pair; lower it")
    # the trainable vector: the network's weights in file units, then physical parameters
    net_spec = c.networks[spec.network] if spec.network else None
    idx, scales = [], []
    if net_spec is not None:
        off = system.par_names.index(f"{spec.network}.0")
        if not rhs_uses_parameters(system, range(off, off + net_spec.n_parameters)):
            # its gradient is zero: Adam left the random start, written as trained (a review)
            raise InputError(case.at("training.network"), f"network {spec.network!r} is not in the dynamics, so "
                                                          "fitting trajectories cannot train it; put it in the "
                                                          "dynamics, train it in cloning mode, or set "
                                                          "training.network to a network the dynamics use")
        idx += list(range(off, off + net_spec.n_parameters))
        scales.append(parameter_scales(net_spec))
        layers = siren_init(net_spec, rng)
        W, b = layers[-1]
        layers[-1] = (W * spec.init_scale, b * spec.init_scale)
        theta_net = heyoka_parameters(net_spec, layers) / parameter_scales(net_spec)
    else:
        theta_net = np.zeros(0)
    phys = [system.par_names.index(p) for p in spec.parameters]
    idx += phys
    # physical parameters are optimised relative to their starting values (p = theta * |p0|): Adam's
    # steps are ~learning_rate per coordinate, so in absolute units a parameter of 2e-6 next to
    # one of 1.1 could not be fitted at any rate (a review: diverged at 1e-2 and 1e-4, stalled at
    # 1e-7); a parameter that starts at 0 keeps the unit scale
    p0 = system.par_values[phys]
    scales.append(np.where(p0 != 0.0, np.abs(p0), 1.0))
    scale_vec = np.concatenate(scales)
    theta = np.r_[theta_net, p0 / scales[-1]]
    loss_scale = np.array([(spec.loss_scale or {}).get(s, 1.0) for s in c.state])
    tol = spec.tolerance or case.settings.integrator.tolerance
    engine, method = TrajectoryLoss(system, idx, loss_scale, tol, cache, spec.gradient)
    log.info("training %d parameters on %d observation pairs (%d validation) with %s gradients", len(theta),
             len(tr), len(val), method)

    opt = Adam(len(theta), spec.learning_rate)
    start_epoch = 0
    history = []
    expected = _tie(case, spec, case.resolve(data.file))
    journal = HistoryJournal(paths["checkpoint"])
    if not resume:
        journal.reset()
    else:
        ck, history = resume_from(paths["checkpoint"], _load_checkpoint, expected, journal)
        theta = np.asarray(ck["theta"])
        opt.load({"m": ck["adam_m"], "v": ck["adam_v"], "t": int(ck["adam_t"]), "lr": float(ck["lr"])})
        start_epoch = int(ck["epoch"])
        rng.bit_generator.state = ck["rng"]
        log.info("resuming from epoch %d", start_epoch)

    def full_pars(th):
        p = system.par_values.copy()
        p[idx] = th * scale_vec
        return p

    def mean_loss(th, sel):
        if len(sel) == 0:
            return float("nan")
        return engine.loss(full_pars(th), t0[sel], x0[sel], t1[sel], x1[sel]) / len(sel)

    def snapshot(epoch):
        """Everything a resumed run needs, as of the end of ``epoch``. The history is append-only:
        its length stands for it (copying it every epoch made each epoch slower than the last)."""
        return {"theta": theta.copy(), "adam_m": opt.m.copy(), "adam_v": opt.v.copy(), "adam_t": opt.t,
                "lr": opt.lr, "epoch": epoch, "history_rows": len(history),
                "rng": rng.bit_generator.state, **expected}

    def save(state):
        journal.sync(history, state["history_rows"])  # first the rows, then the checkpoint naming them
        _save_checkpoint(paths["checkpoint"], state)

    bs = min(spec.batch_size, len(tr))

    def epoch_step(epoch):
        nonlocal theta
        order = rng.permutation(tr)
        for s in range(0, len(order), bs):
            sel = order[s : s + bs]
            loss, grad = engine.value_and_grad(full_pars(theta), t0[sel], x0[sel], t1[sel], x1[sel])
            theta = opt.step(theta, grad * scale_vec / len(sel))
            check_finite_parameters(theta, epoch)
        opt.lr *= spec.lr_decay

    t_start = time.perf_counter()
    run_epochs(label="training", epochs=spec.epochs, start=start_epoch, history=history, epoch_step=epoch_step,
               losses=lambda: (mean_loss(theta, tr), mean_loss(theta, val)), snapshot=snapshot, save=save,
               checkpoint_every=spec.checkpoint_every, progress=progress, loss_name="loss",
               checkpoint_path=paths["checkpoint"])
    result = {
        "mode": "trajectory",
        "gradient": method,
        "epochs": spec.epochs,
        "seed": seed,
        "pairs": int(len(tr)),
        "validation_pairs": int(len(val)),
        "final_loss": history[-1][1] if history else mean_loss(theta, tr),
        "final_validation_loss": history[-1][2] if history else mean_loss(theta, val),
        "parameters": {p: float(theta[len(theta_net) + i] * scale_vec[len(theta_net) + i])
                       for i, p in enumerate(spec.parameters)},
        "held_out_arcs": sorted(held),
        "held_out_arc_names": [arcs[i].name for i in sorted(held)],
        "seconds": training_seconds(history, t_start),
    }
    with outputs_together(paths):
        _write_outputs(case, paths, net_spec, theta[: len(theta_net)] * scale_vec[: len(theta_net)]
                       if net_spec is not None else None, history, result, data_path=case.resolve(data.file))
        pars = full_pars(theta)
        result["figure"] = trajectory_fit(system, pars, arcs, held, history, paths["figure"], c.name)
        _write_summary(paths, result)
    if paths["checkpoint"].is_file():
        paths["checkpoint"].unlink()
    journal.reset()
    return result
