"""Behavioural cloning of a network from (input -> output) pairs, with torch.

The network is the torch twin of the case's (:class:`~ettcli._torchnet.TorchNetwork`: the
same SIREN convention and input normalisation), initialised as the paper's Methods say
(:func:`~ettcli._networks.siren_init`) and trained with Adam on the mean squared error in
float32 (the weights are written in float64). The input normalisation must be in the case
(``input_bounds``, the [min, max] of each input over the training set): it is part of the
network's structure; if it is missing ett says which bounds the data span.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ._atomic import atomic_path
from ._errors import InputError
from ._networks import siren_init
from ._progress import bar

log = logging.getLogger("ett")


def train_cloning(case, spec, paths, *, force: bool, resume: bool, progress) -> dict:
    import torch

    from ._torchnet import TorchNetwork
    from ._train import _spec_hash, _write_outputs, _write_summary
    from ._train_data import load_cloning

    c = case.model
    net = c.networks[spec.network]
    data = spec.data_model(case.at("training"))
    if data.generator is not None:  # generated pairs (BGOE): made first when the file is missing
        from ._bgoe import ensure_generated

        ensure_generated(case, data, case.at("training.data"), progress)
    X, Y = load_cloning(case.resolve(data.file), data, len(net.inputs), net.outputs, case.at("training.data"))
    lo, hi = X.min(axis=0), X.max(axis=0)
    if net.input_bounds is None:
        bounds = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(lo, hi))
        raise InputError(case.at(f"networks.{spec.network}.input_bounds"),
                         f"missing: the paper normalises each input's training range to [-1, 1]; the data span "
                         f"input_bounds: [{bounds}]")
    seed = case.settings.seed if spec.seed is None else spec.seed
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    perm = rng.permutation(len(X))
    n_val = int(round(spec.validation_fraction * len(X)))
    val, tr = perm[:n_val], perm[n_val:]
    layers = siren_init(net, rng)
    W, b = layers[-1]
    layers[-1] = (W * spec.init_scale, b * spec.init_scale)
    model = TorchNetwork(net, layers, dtype=torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=spec.learning_rate)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=spec.lr_decay)
    Xt = torch.tensor(X, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    history: list = []
    start = 0
    spec_hash = _spec_hash(case, spec)
    ckpt = paths["checkpoint"].with_suffix(".pt")
    if resume:
        if not ckpt.is_file():
            raise InputError("--resume", f"no checkpoint {ckpt} to resume from; run without --resume")
        st = torch.load(ckpt, weights_only=False)
        if st["spec_hash"] != spec_hash:
            raise InputError("--resume", f"{ckpt} belongs to another case or training block; delete it")
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        start, history = st["epoch"], st["history"]
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])

    import copy

    def snapshot(epoch):
        """Everything a resumed run needs, as of the end of ``epoch``."""
        return copy.deepcopy({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                              "epoch": epoch, "history": history, "rng": rng.bit_generator.state,
                              "torch_rng": torch.get_rng_state(), "spec_hash": spec_hash})

    def checkpoint(state):
        with atomic_path(ckpt, force=True) as tmp:
            torch.save(state, tmp)

    def mse(sel):
        if len(sel) == 0:
            return float("nan")
        with torch.no_grad():
            return float(torch.mean((model(Xt[sel]) - Yt[sel]) ** 2))

    t0 = time.perf_counter()
    bs = min(spec.batch_size, len(tr))
    last = snapshot(start)
    try:
        with bar(progress, "cloning", spec.epochs) as advance:
            advance(start)
            for epoch in range(start + 1, spec.epochs + 1):
                order = torch.as_tensor(rng.permutation(tr))
                for s in range(0, len(order), bs):
                    sel = order[s : s + bs]
                    opt.zero_grad()
                    loss = torch.mean((model(Xt[sel]) - Yt[sel]) ** 2)
                    loss.backward()
                    opt.step()
                sched.step()
                history.append([epoch, mse(tr), mse(val), time.perf_counter() - t0])
                if not np.isfinite(history[-1][1]):
                    raise InputError("training.learning_rate", f"the training diverged at epoch {epoch}; lower it")
                advance(1, f"mse {history[-1][1]:.4g}")
                last = snapshot(epoch)
                if epoch % spec.checkpoint_every == 0:
                    checkpoint(last)
                    log.debug("epoch %d: mse %.6g (validation %.6g)", epoch, history[-1][1], history[-1][2])
    except KeyboardInterrupt:
        checkpoint(last)  # the last completed epoch: resumes exactly
        log.warning("interrupted: checkpoint saved in %s; continue with 'ett train --resume'", ckpt)
        raise
    layers = model.get_layers()
    from ._networks import heyoka_parameters

    result = {"mode": "cloning", "epochs": spec.epochs, "seed": seed, "samples": int(len(tr)),
              "validation_samples": int(len(val)), "final_loss": history[-1][1], "final_validation_loss": history[-1][2],
              "seconds": time.perf_counter() - t0, "data_input_range": [lo.tolist(), hi.tolist()]}
    _write_outputs(case, spec, paths, net, heyoka_parameters(net, layers), history, result)
    from ._plots import cloning_fit

    sel = val if len(val) else tr[: min(len(tr), 20000)]
    with torch.no_grad():
        pred = model(Xt[sel]).double().numpy()
    result["figure"] = cloning_fit(Y[sel], pred, history, paths["figure"], c.name)
    _write_summary(paths, result)
    if ckpt.is_file():
        ckpt.unlink()
    return result
