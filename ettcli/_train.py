"""``ett train``: fit a case's network (and chosen physical parameters) to data.

* ``trajectory`` mode: observed time series; the loss over consecutive observations with
  gradients from heyoka (:mod:`ettcli._sensitivities`), Adam in numpy.
* ``cloning`` mode: behavioural cloning of (state -> control) pairs with torch
  (:mod:`ettcli._cloning`).

Both are seeded, show a progress bar with the loss, checkpoint every
``checkpoint_every`` epochs (and on Ctrl-C) so ``--resume`` continues an interrupted run
exactly, write the weights where the case's network points (never overwriting without
``--force``), a CSV training log and a PNG of the fit beside them.

An epoch costs the same at epoch 20,000 as at epoch 1: the in-memory history is only
appended to, a checkpoint names how many of its rows it covers, and the rows themselves go
to an append-only journal beside the checkpoint (:class:`HistoryJournal`); the full history
is written once, to the log, at the end.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from ._atomic import atomic_path, check_writable
from ._cache import IntegratorCache
from ._case import LoadedCase, training_spec
from ._errors import InputError
from ._networks import heyoka_parameters, layers_from_heyoka, parameter_scales, save_weights, siren_init
from ._progress import bar

__all__ = ["train", "output_paths"]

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


def _spec_hash(case: LoadedCase, spec) -> str:
    return hashlib.sha256(json.dumps([case.sha256, spec.model_dump(mode="json")], sort_keys=True).encode()).hexdigest()


def _save_checkpoint(path: Path, payload: dict) -> None:
    import h5py

    with atomic_path(path, force=True) as tmp:
        with h5py.File(tmp, "w") as f:
            for k, v in payload.items():
                if isinstance(v, (dict, list, str)):
                    f.attrs[k] = json.dumps(v)
                else:
                    f.create_dataset(k, data=np.asarray(v))


class HistoryJournal:
    """The training history of a checkpoint, kept append-only beside it (``<checkpoint>.history``).

    Rows are ``[epoch, loss, validation_loss, seconds]`` as raw little-endian float64. A
    checkpoint records how many rows it covers; :meth:`sync` appends only the rows since the
    last checkpoint, so a checkpoint costs O(rows since the last one) instead of rewriting the
    whole history (which made every checkpoint, and so the run, slower as it went on). The
    journal is appended *before* the checkpoint is replaced, so a crash between the two leaves
    extra rows, which :meth:`load` drops.
    """

    WIDTH = 4

    def __init__(self, checkpoint: Path):
        self.path = checkpoint.with_name(checkpoint.name + ".history")
        self.written = 0

    def reset(self) -> None:
        """Start an empty journal (a fresh run)."""
        self.path.unlink(missing_ok=True)
        self.written = 0

    def sync(self, history: list, n: int) -> None:
        """Make the journal hold exactly the first ``n`` rows of ``history`` (appending the new ones)."""
        if n > self.written:
            rows = np.asarray(history[self.written:n], dtype="<f8").reshape(-1, self.WIDTH)
            self.path.parent.mkdir(parents=True, exist_ok=True)  # as the checkpoint's atomic write does
            with self.path.open("ab") as fh:
                fh.write(rows.tobytes())
            self.written = n

    def load(self, n: int, where: str) -> list:
        """The first ``n`` rows (epochs as ints); the journal is cut back to them."""
        try:
            data = np.fromfile(self.path, dtype="<f8") if n else np.zeros(0)
        except OSError as exc:
            raise InputError(where, f"the checkpoint's history {self.path} cannot be read ({exc.strerror or exc}); "
                                    "delete the checkpoint and run without --resume") from None
        if data.size < n * self.WIDTH:
            raise InputError(where, f"the checkpoint's history {self.path} holds {data.size // self.WIDTH} of its "
                                    f"{n} epochs; delete the checkpoint and run without --resume")
        with self.path.open("ab") as fh:
            fh.truncate(n * self.WIDTH * 8)
        self.written = n
        return [[int(r[0]), *map(float, r[1:])] for r in data[: n * self.WIDTH].reshape(n, self.WIDTH)]


def _load_checkpoint(path: Path) -> dict:
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for k, v in f.attrs.items():
            out[k] = json.loads(v)
        for k in f:
            out[k] = f[k][()]
    return out


def train(case: LoadedCase, *, force: bool = False, resume: bool = False, progress=None,
          cache: IntegratorCache | None = None, epochs: int | None = None) -> dict:
    spec = training_spec(case)
    if epochs is not None:
        spec.epochs = epochs
    paths = output_paths(case, spec)
    for key in ("weights", "log", "figure", "summary"):
        if paths[key] is not None and not resume:
            check_writable(paths[key], force)
    if spec.mode == "cloning":
        from ._cloning import train_cloning

        return train_cloning(case, spec, paths, force=force, resume=resume, progress=progress)
    return _train_trajectory(case, spec, paths, resume=resume, progress=progress, cache=cache)


def _train_trajectory(case, spec, paths, *, resume, progress, cache) -> dict:
    from ._sensitivities import TrajectoryLoss
    from ._system import build_system
    from ._train_data import load_arcs, pairs

    c = case.model
    cache = cache or IntegratorCache(enabled=False)
    seed = case.settings.seed if spec.seed is None else spec.seed
    rng = np.random.default_rng(seed)
    data = spec.data_model(case.at("training"))
    system = build_system(case, need_weights=False)
    arcs = load_arcs(case.resolve(data.file), data, list(c.state), case.at("training.data"))
    held = set(data.held_out)
    train_arcs = [a for i, a in enumerate(arcs) if i not in held]
    if not train_arcs:
        raise InputError(case.at("training.data.held_out"), "holds out every arc; keep at least one for training")
    t0, x0, t1, x1 = pairs(train_arcs)
    n_pairs = len(t0)
    perm = rng.permutation(n_pairs)
    n_val = int(round(spec.validation_fraction * n_pairs))
    val, tr = perm[:n_val], perm[n_val:]
    if len(tr) == 0:
        raise InputError(case.at("training.validation_fraction"), "leaves no training pair; lower it")
    # the trainable vector: the network's weights in file units, then physical parameters
    net_spec = c.networks[spec.network] if spec.network else None
    idx, scales = [], []
    if net_spec is not None:
        off = system.par_names.index(f"{spec.network}.0")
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
    scales.append(np.ones(len(phys)))
    scale_vec = np.concatenate(scales)
    theta = np.r_[theta_net, system.par_values[phys]]
    loss_scale = np.array([(spec.loss_scale or {}).get(s, 1.0) for s in c.state])
    tol = spec.tolerance or case.settings.integrator.tolerance
    engine, method = TrajectoryLoss(system, idx, loss_scale, tol, cache, spec.gradient)
    log.info("training %d parameters on %d observation pairs (%d validation) with %s gradients", len(theta),
             len(tr), len(val), method)

    from ._optim import Adam

    opt = Adam(len(theta), spec.learning_rate)
    start_epoch = 0
    history = []
    spec_hash = _spec_hash(case, spec)
    journal = HistoryJournal(paths["checkpoint"])
    if not resume:
        journal.reset()
    if resume:
        if not paths["checkpoint"].is_file():
            raise InputError("--resume", f"no checkpoint {paths['checkpoint']} to resume from; run without --resume")
        ck = _load_checkpoint(paths["checkpoint"])
        if ck.get("spec_hash") != spec_hash:
            raise InputError("--resume", f"{paths['checkpoint']} belongs to another case or training block; delete it "
                                         "or run without --resume")
        theta = np.asarray(ck["theta"])
        opt.load({"m": ck["adam_m"], "v": ck["adam_v"], "t": int(ck["adam_t"]), "lr": float(ck["lr"])})
        start_epoch = int(ck["epoch"])
        if "history" in ck:  # a checkpoint of an older ett, with the history inside
            history = ck["history"]
            journal.reset()
        else:
            history = journal.load(int(ck["history_rows"]), "--resume")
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
                "rng": rng.bit_generator.state, "spec_hash": spec_hash}

    def save(state):
        journal.sync(history, state["history_rows"])  # first the rows, then the checkpoint naming them
        _save_checkpoint(paths["checkpoint"], state)

    t_start = time.perf_counter()
    bs = min(spec.batch_size, len(tr))
    last = snapshot(start_epoch)
    try:
        with bar(progress, "training", spec.epochs) as advance:
            advance(start_epoch)
            for epoch in range(start_epoch + 1, spec.epochs + 1):
                order = rng.permutation(tr)
                for s in range(0, len(order), bs):
                    sel = order[s : s + bs]
                    loss, grad = engine.value_and_grad(full_pars(theta), t0[sel], x0[sel], t1[sel], x1[sel])
                    theta = opt.step(theta, grad * scale_vec / len(sel))
                    if not np.all(np.isfinite(theta)):
                        raise InputError("training.learning_rate", f"the training diverged at epoch {epoch} "
                                                                   "(non-finite parameters); lower learning_rate")
                opt.lr *= spec.lr_decay
                history.append([epoch, mean_loss(theta, tr), mean_loss(theta, val), time.perf_counter() - t_start])
                advance(1, f"loss {history[-1][1]:.4g}")
                last = snapshot(epoch)
                if epoch % spec.checkpoint_every == 0:
                    save(last)
                    log.debug("epoch %d: loss %.6g%s", epoch, history[-1][1],
                             f" (validation {history[-1][2]:.6g})" if len(val) else "")
    except KeyboardInterrupt:
        save(last)  # the last completed epoch: resumes exactly
        log.warning("interrupted: checkpoint saved in %s; continue with 'ett train --resume'", paths["checkpoint"])
        raise
    result = {
        "mode": "trajectory",
        "gradient": method,
        "epochs": spec.epochs,
        "seed": seed,
        "pairs": int(len(tr)),
        "validation_pairs": int(len(val)),
        "final_loss": history[-1][1] if history else mean_loss(theta, tr),
        "final_validation_loss": history[-1][2] if history else mean_loss(theta, val),
        "parameters": {p: float(theta[len(theta_net) + i]) for i, p in enumerate(spec.parameters)},
        "held_out_arcs": sorted(held),
        "seconds": time.perf_counter() - t_start,
    }
    _write_outputs(case, spec, paths, net_spec, theta[: len(theta_net)] * scale_vec[: len(theta_net)]
                   if net_spec is not None else None, history, result)
    from ._plots import trajectory_fit

    pars = full_pars(theta)
    files = [trajectory_fit(system, pars, arcs, held, history, paths["figure"], c.name)]
    result["figure"] = files[0]
    _write_summary(paths, result)
    if paths["checkpoint"].is_file():
        paths["checkpoint"].unlink()
    journal.reset()
    return result


def _write_outputs(case, spec, paths, net_spec, block_hy, history, result) -> None:
    from ._version import __version__

    if net_spec is not None:
        layers = layers_from_heyoka(net_spec, block_hy)
        save_weights(paths["weights"], layers, attrs={
            "trained_by": f"ett train ({result['mode']})", "ettcli_version": __version__, "case_name": case.name,
            "case_sha256": case.sha256, "seed": result["seed"], "epochs": result["epochs"],
            "final_loss": float(result["final_loss"])})
        result["weights"] = str(paths["weights"])
    with atomic_path(paths["log"], force=True) as tmp:
        with tmp.open("w") as fh:
            fh.write("epoch,loss,validation_loss,seconds\n")
            for row in history:
                fh.write(",".join(f"{v:.10g}" for v in row) + "\n")
    result["log"] = str(paths["log"])


def _write_summary(paths, result) -> None:
    from ._json import dumps

    with atomic_path(paths["summary"], force=True) as tmp:
        tmp.write_text(dumps(result))
    result["summary"] = str(paths["summary"])
