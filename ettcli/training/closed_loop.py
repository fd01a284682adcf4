"""Closed-loop training: a network trained on the outcome of the closed loop at the event.

Cloning teaches a G&CNET the optimal *commands*; a requirement at the event (a gate's 10 cm, a
landing's speed) is about the *outcome*, and small imitation errors can add up to a large
spread there. This mode trains the network on that outcome itself, by differentiable
simulation (back-propagation through time):

1. each step draws ``batch_size`` starts from the case's ``uncertainty`` (its expansion
   variables about the nominal point; other states at their nominal values);
2. flies them with classical RK4 of fixed step ``closed_loop.step`` through the case's
   dynamics written in torch (:mod:`ettcli.training.torch_system`; checked against heyoka's
   right-hand side of the same case before the first step, to :data:`RHS_AGREEMENT`);
3. finds each flight's event: the first step over which the event function crosses zero in
   the event's direction, the crossing state by linear interpolation of the event function
   inside that step (a function of the weights: differentiable), or the fixed final time (the
   last step is shortened to end at it, or at ``event.t_max``); a flight that has reached its
   event is frozen there, so that nothing past its event is evaluated;
4. descends, with Adam, the mean over flights of ``terminal`` (an expression of the case's
   outputs at the event) + the integral of ``running`` to the event (rectangle rule at each
   step's start, the crossing step counted to the crossing) + the anchor to the starting
   network (each flight's mean over its steps), with a lost flight's loss instead of
   ``terminal`` for flights that were stopped (``stop`` held, or the state stopped being
   finite) or did not reach the event by ``event.t_max``. A non-finite loss term is an error
   naming it, a non-finite gradient or parameter stops the run;
5. with ``curvature``, each start is flown with two copies displaced along a random direction
   (:func:`displaced_triplets`), and the mean over the triplets whose three flights reached the
   event of their outputs' squared second differences (:func:`curvature_penalty`) is added:
   a penalty on the outcome's nonlinearity in the start, which a single map cannot follow.

Before the first step, every ``monitor.every`` steps and after the last, the network flies ``monitor.flights`` starts of its own seed
through the full system, integrated by heyoka as ``ett validate`` integrates it; the network
kept is the best on those flights (:class:`~ettcli.io.config.MonitorSpec`), step 0 (the starting
network) included. Figures to report come from other seeds.

RK4 at a fixed step is the training's model of the flight, not the reference: its error
against heyoka's integration is what the monitor flights measure, and ``step`` should be small
against the system's fastest time scale.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError, TrainingDiverged
from ..figures import closed_loop_fit
from ..model.expressions import parse
from ..model.networks import file_sha256, heyoka_parameters, layers_from_heyoka, load_weights, siren_init
from ..torch_kernels import pin_torch_kernels, torch_kernels
from .monitor import Names, checked_expression, monitor_outcomes, selection_score, success_mask
from .torch_run import one_torch_thread, read_torch_checkpoint, restore_torch_state, torch_state
from .loop import (HistoryJournal, check_finite_parameters, checkpoint_tie, outputs_together, resume_from,
                   rhs_uses_parameters, run_epochs, training_seconds, write_outputs, write_summary)
from .torch_system import RHS_AGREEMENT, TorchSystem, check_against_heyoka

__all__ = ["train_closed_loop", "rollout", "displaced_triplets", "curvature_penalty"]

log = logging.getLogger("ett")

#: Starts and steps of the states the torch and heyoka right-hand sides are compared at, before
#: training: 32 flights of the first kind the training flies, every 10th RK4 step of them.
CHECK_FLIGHTS, CHECK_EVERY = 32, 10


def rollout(tsys: TorchSystem, s0, pars: dict, *, t0: float, dt: float, t_end: float, fixed_time: bool,
            running=None, stop=None, trained: str | None = None, anchor=None, record_every: int | None = None):
    """Fly the rows of ``s0`` (n, n_states) with RK4 of step ``dt`` from ``t0`` to ``t_end``.

    To the event of ``tsys`` (its expression crossing zero in its direction), or, with
    ``fixed_time``, to ``t_end`` exactly; the last step is shortened to end at ``t_end`` either way.
    A row that has reached its event or was stopped is frozen there (its state replaced by the
    detached event state), so that nothing past its event is evaluated. Returns a dict: ``state``
    and ``time`` at the event (a stopped row: its last finite state and time, detached),
    ``reached`` and ``stopped`` (n,) bool, ``last`` and ``last_time`` (where each row ended),
    ``running`` (the integral of ``running`` to the event: the rectangle rule at each step's start,
    the crossing step counted to the crossing), ``anchor`` (the mean over the row's steps of
    mean((N - anchor(N))^2) for the network ``trained``), ``steps`` and, with ``record_every``,
    ``visited`` (the live states every that many steps, detached).
    """
    import torch

    n = len(s0)
    s, t = s0, float(t0)
    zero = torch.zeros(n, dtype=s0.dtype)
    done = torch.zeros(n, dtype=torch.bool)  # reached the event, or stopped
    reached = torch.zeros(n, dtype=torch.bool)
    stopped = torch.zeros(n, dtype=torch.bool)
    cross_s, cross_t = s0.detach().clone(), torch.full((n,), float(t0), dtype=s0.dtype)
    run_acc, anch_acc, n_live = zero, zero, zero
    visited = []
    g0 = None if fixed_time else tsys.at(s, t, pars).column(tsys.event)
    steps = max(1, math.ceil((t_end - t0) / dt - 1e-9))
    k = 0
    for k in range(steps):
        h = min(dt, t_end - t)
        live_b = ~done
        live = live_b.to(s0.dtype)
        p1 = tsys.at(s, t, pars)
        k1 = tsys.rhs(p1)
        run_k = None
        if running is not None:
            run_k = torch.where(live_b, p1.column(running), zero)
            run_acc = run_acc + h * run_k
        if anchor is not None:
            z = p1.net_in[trained]
            anch_acc = anch_acc + torch.where(live_b, torch.mean((p1.net_out[trained] - anchor(z).detach()) ** 2, 1),
                                              zero)
            n_live = n_live + live
        if record_every and k % record_every == 0:
            visited.append(s.detach()[live_b])
        k2 = tsys.rhs(tsys.at(s + 0.5 * h * k1, t + 0.5 * h, pars))
        k3 = tsys.rhs(tsys.at(s + 0.5 * h * k2, t + 0.5 * h, pars))
        k4 = tsys.rhs(tsys.at(s + h * k3, t + h, pars))
        s1 = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        t1 = t + h
        finite = torch.isfinite(s1).all(1)
        # the step's end (a non-finite row: its start, detached), where the event and the stop are read
        p_end = tsys.at(torch.where(finite.unsqueeze(1), s1, s.detach()), t1, pars)
        if fixed_time:
            new = live_b & finite if k == steps - 1 else torch.zeros(n, dtype=torch.bool)
            idx = torch.nonzero(new)[:, 0]
            if len(idx):
                cross_s = cross_s.index_put((idx,), s1[idx])
                cross_t = cross_t.index_put((idx,), torch.full((len(idx),), t1, dtype=s0.dtype))
        else:
            g1 = p_end.column(tsys.event)
            if tsys.direction == "increasing":
                cross = (g0 < 0) & (g1 >= 0)
            elif tsys.direction == "decreasing":
                cross = (g0 > 0) & (g1 <= 0)
            else:
                cross = ((g0 < 0) & (g1 >= 0)) | ((g0 > 0) & (g1 <= 0))
            new = live_b & finite & cross
            idx = torch.nonzero(new)[:, 0]
            if len(idx):  # by index: the other rows (maybe NaN) stay out of the interpolation's graph
                a = -g0[idx] / (g1[idx] - g0[idx])
                cross_s = cross_s.index_put((idx,), s[idx] + a.unsqueeze(1) * (s1[idx] - s[idx]))
                cross_t = cross_t.index_put((idx,), t + a * h)
                if run_k is not None:  # the crossing step counts to the crossing only
                    run_acc = run_acc.index_put((idx,), run_acc[idx] - (1.0 - a) * h * run_k[idx])
        reached = reached | new
        done = done | new
        bad = ~done & ~finite
        if stop is not None:
            bad = bad | (~done & p_end.column(stop).bool())
        if bad.any():  # stopped: kept (detached, finite) as their last state, and lost
            idx = torch.nonzero(bad)[:, 0]
            last_ok = torch.where(finite.unsqueeze(1), s1, s).detach()
            cross_s = cross_s.index_put((idx,), last_ok[idx])
            t_last = torch.where(finite, torch.full_like(cross_t, t1), torch.full_like(cross_t, t))
            cross_t = cross_t.index_put((idx,), t_last[idx])
            stopped = stopped | bad
            done = done | bad
        # frozen rows: the detached event (or stop) state, so nothing past it is evaluated
        s = torch.where(done.unsqueeze(1), cross_s.detach(), s1)
        t = t1
        if not fixed_time:
            g0 = torch.where(done, torch.ones_like(g1), g1)
        if bool(done.all()):
            break
    last = torch.where(done.unsqueeze(1), cross_s, s)
    last_time = torch.where(done, cross_t, torch.full_like(cross_t, t))
    out = {"state": cross_s, "time": cross_t, "reached": reached, "stopped": stopped, "last": last,
           "last_time": last_time, "running": run_acc, "anchor": anch_acc / n_live.clamp(min=1.0), "steps": k + 1}
    if record_every:
        out["visited"] = visited
    return out


def displaced_triplets(rng: np.random.Generator, d: np.ndarray, sigma: np.ndarray, offset: float) -> np.ndarray:
    """``(3 n, m)``: the starts ``d`` (``(n, m)`` deviations), then ``d + offset * u * sigma``, then
    ``d - offset * u * sigma``, with ``u`` a unit direction drawn uniformly per start over the
    variables whose ``sigma`` is not 0 (a fixed variable is not displaced)."""
    n, m = d.shape
    free = np.asarray(sigma, dtype=float) > 0
    u = np.zeros((n, m))
    u[:, free] = rng.standard_normal((n, int(free.sum())))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    step = offset * u * np.asarray(sigma, dtype=float)[None, :]
    return np.vstack([d, d + step, d - step])


def curvature_penalty(values: dict, scales: dict, reached, n: int):
    """The mean over the ``n`` triplets of :func:`displaced_triplets` of
    sum_o ((f_o(+) + f_o(-) - 2 f_o(0)) / scale_o)^2, ``values[o]`` a (3 n,) tensor of output ``o``
    at the event of every flight (anything where it did not reach it), ``reached`` (3 n,) bool; a
    triplet with a flight that did not reach the event counts 0 (its loss is the lost flight's).
    Returns ``(penalty, triplets counted)``."""
    import torch

    ok = reached[:n] & reached[n:2 * n] & reached[2 * n:]
    total = torch.zeros(n, dtype=torch.float64)
    for name, scale in scales.items():
        v = values[name]
        second = (v[n:2 * n] + v[2 * n:] - 2.0 * v[:n]) / scale
        total = total + torch.where(ok, second, torch.zeros_like(second)) ** 2
    return total.mean(), int(ok.sum())


def train_closed_loop(case, spec, paths, *, force: bool, resume: bool, progress) -> dict:
    """Closed-loop mode (module docstring), on one torch thread in double precision, with torch's
    CPU kernels pinned before torch is imported (:mod:`ettcli.torch_kernels`)."""
    pin_torch_kernels()
    with one_torch_thread():
        return _train(case, spec, paths, force=force, resume=resume, progress=progress)


def _output_expressions(names: list[str], where: str) -> dict:
    """Output name -> its parsed expression (None for the event time ``t``), parsed once and
    read at every step by :func:`_outputs_at`."""
    return {n: None if n == "t" else parse(n, where) for n in names}


def _outputs_at(tsys, state, time_, pars, outputs: dict):
    """The case's outputs ``outputs`` (name -> parsed expression, None for ``t``) at the event
    states: name -> (n,) tensor."""
    out = Names()
    p = tsys.at(state, time_, pars)
    for name, expr in outputs.items():
        out[name] = time_ if expr is None else p.column(expr)
    return out


def _require_condition(expr, text: str, where: str) -> None:
    """A condition (comparisons, and/or/not), not a number: ``x - 3`` would hold wherever x != 3."""
    if not expr.is_condition:
        raise InputError(where, f"{text!r} is not a condition; write a comparison such as 'abs(x) < 0.1'")


def _require_finite(values, where: str, text: str, epoch: int, what: str) -> None:
    """The loss term ``values`` must be finite for every flight (a NaN is not a loss)."""
    import torch

    bad = int((~torch.isfinite(values)).sum())
    if bad:
        raise InputError(where, f"{text!r} is NaN or inf for {bad} of {len(values)} flights {what} (step {epoch}); "
                                "write a loss defined at every state the flights reach")


def _check_names(expr, allowed: list[str], where: str, what: str) -> None:
    for name in sorted(expr.names):
        if name not in allowed and name != "pi":
            raise InputError(where, f"{name!r} is not {what}; use {', '.join(allowed)}")


def _train(case, spec, paths, *, force: bool, resume: bool, progress) -> dict:
    import torch

    from ..io.case_system import build_system
    from ..uncertainty.distributions import input_model
    from .torchnet import TorchNetwork

    c = case.model
    where = case.at("training.closed_loop")
    cl = spec.closed_loop_model(case.at("training"))
    net = c.networks[spec.network]
    fixed_time = not hasattr(c.event, "expression")
    # --- the expressions, checked before any work
    outputs = list(case.outputs)
    terminal = parse(cl.terminal, f"{where}.terminal")
    _check_names(terminal, outputs, f"{where}.terminal", "an output of the case (the terminal loss is a function of "
                                                         "the outputs at the event)")
    if terminal.networks:
        raise InputError(f"{where}.terminal", "uses a network; the terminal loss is a function of the outputs")
    terminal_outputs = _output_expressions(sorted(terminal.names - {"pi"}), case.at("outputs"))
    cv = cl.curvature
    curvature_outputs = {}
    if cv is not None:
        for name in cv.outputs:
            if name not in outputs:
                raise InputError(f"{where}.curvature.outputs.{name}", f"{name!r} is not an output of the case; use "
                                                                      f"{', '.join(outputs)}")
        curvature_outputs = _output_expressions(list(cv.outputs), case.at("outputs"))
    running = parse(cl.running, f"{where}.running") if cl.running is not None else None
    stop = parse(cl.stop, f"{where}.stop", logic=True) if cl.stop is not None else None
    success = None
    if cl.monitor is not None:
        success = checked_expression(cl.monitor.success, f"{where}.monitor.success", outputs, "an output of the case",
                                     condition=True)
    if stop is not None:
        _require_condition(stop, cl.stop, f"{where}.stop")
    mon_stops = [checked_expression(text, f"{where}.monitor.stop_events[{i}]", list(c.state) + list(c.parameters),
                                    "a state or parameter")
                 for i, text in enumerate(cl.monitor.stop_events if cl.monitor is not None else [])]
    if cl.anchor is not None and cl.init_weights is None:
        raise InputError(f"{where}.anchor", "anchors the network to the one it starts from, and there is none: set "
                                            "closed_loop.init_weights, or remove the anchor")
    if cl.init_weights is not None and "init_scale" in c.training:
        raise InputError(case.at("training.init_scale"), "scales a random start's last layer, and this run starts "
                                                         "from closed_loop.init_weights: remove it")
    own = c.training.get("closed_loop") or {}
    if fixed_time and isinstance(own.get("lost"), dict) and "scale" in own["lost"]:
        raise InputError(f"{where}.lost.scale", "scales the pull towards an event expression; this case's event is a "
                                                "fixed time (a flight is lost only when stopped): remove it")
    t0 = float(c.t0)
    t_end = float(c.event.time) if fixed_time else float(c.event.t_max)
    end_key = case.at("event.time" if fixed_time else "event.t_max")
    if not t_end > t0:
        raise InputError(end_key, f"{t_end:g} is not after t0 = {t0:g}; closed-loop training flies forward in time")
    if not cl.step < t_end - t0:
        raise InputError(f"{where}.step", f"{cl.step:g} is not shorter than the flight ({end_key.split()[-1]} - t0 = "
                                          f"{t_end - t0:g}); choose a step small against the system's fastest time "
                                          "scale")
    if c.uncertainty is None:
        raise InputError(case.at("uncertainty"), "missing: closed-loop training draws its starts from the case's "
                                                 "uncertainty; give one for the expansion variables")
    variables = list(c.expansion.variables)
    model_in = input_model(c.uncertainty, variables, case.at("uncertainty"))
    model_in.require_sampling("closed-loop training's starts")
    sigma = model_in.scales()
    if cv is not None and not np.any(sigma > 0):
        raise InputError(f"{where}.curvature", "displaces the starts by the uncertainty's standard deviations, and "
                                               "every one is 0; give the expansion variables a spread, or remove it")
    seed = case.settings.seed if spec.seed is None else spec.seed
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    # --- the starting network, the heyoka system and its torch form
    if cl.init_weights is not None:
        init_path = case.resolve(cl.init_weights)
        layers0 = load_weights(net, init_path, f"{where}.init_weights")
        init_sha = file_sha256(init_path)
    else:
        init_path, init_sha = None, "siren-init"
        layers0 = siren_init(net, rng)
        W, b = layers0[-1]
        layers0[-1] = (W * spec.init_scale, b * spec.init_scale)
    system = build_system(case, weights={spec.network: layers0})
    off = system.par_names.index(f"{spec.network}.0")
    if not rhs_uses_parameters(system, range(off, off + net.n_parameters)):
        raise InputError(case.at("training.network"), f"network {spec.network!r} is not in the dynamics, so the "
                                                      "closed loop's outcome does not depend on it; train a network "
                                                      "the dynamics use")
    model = TorchNetwork(net, layers0, dtype=torch.float64)
    anchor_net = None
    if cl.anchor is not None:
        anchor_net = TorchNetwork(net, layers0, dtype=torch.float64)
        for p_ in anchor_net.parameters():
            p_.requires_grad_(False)
    nets = {}
    for name, other in c.networks.items():  # the other networks stay as the case's files give them
        if name == spec.network:
            nets[name] = model
        else:
            i0 = system.par_names.index(f"{name}.0")
            fixed = TorchNetwork(other, layers_from_heyoka(other, system.par_values[i0:i0 + other.n_parameters]),
                                 dtype=torch.float64)
            for p_ in fixed.parameters():
                p_.requires_grad_(False)
            nets[name] = fixed
    tsys = TorchSystem(case, nets)
    x0 = torch.tensor(system.x0, dtype=torch.float64)
    s_idx = [(j, c.state.index(v)) for j, v in enumerate(variables) if v in c.state]
    p_idx = [(j, v) for j, v in enumerate(variables) if v in c.parameters]
    with torch.no_grad():  # the flight's expressions at the nominal point: a bad name or index before any work
        p_nom = tsys.at(x0.unsqueeze(0), t0)
        for expr in (e for e in (running, stop) if e is not None):
            p_nom.column(expr)

    def starts(d: np.ndarray):
        s0 = x0.repeat(len(d), 1)
        for j, i in s_idx:
            s0[:, i] = s0[:, i] + torch.tensor(d[:, j])
        pars = {v: tsys.pars[v] + torch.tensor(d[:, j]) for j, v in p_idx}
        return s0, pars

    def fly(d, **kw):
        s0, pars = starts(d)
        return rollout(tsys, s0, pars, t0=t0, dt=cl.step, t_end=t_end, fixed_time=fixed_time, running=running,
                       stop=stop, trained=spec.network, anchor=anchor_net, **kw), pars

    # --- the torch system against heyoka's, on states of the kind the training flies
    with torch.no_grad():
        chk, _ = fly(model_in.sample(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,))),
                                     CHECK_FLIGHTS)[1], record_every=CHECK_EVERY)
    S = torch.cat(chk["visited"]).numpy()
    S = S[np.isfinite(S).all(1)]
    rel = check_against_heyoka(tsys, system, S, t0)
    log.info("torch closed loop vs heyoka's right-hand side at %d states: largest relative difference %.2e", len(S),
             rel)
    if not rel <= RHS_AGREEMENT:
        raise InputError(where, f"the case's dynamics written in torch differ from heyoka's by {rel:.2e} (relative; "
                                f"allowed {RHS_AGREEMENT:g}) at states the training flies: an expression torch "
                                "evaluates differently; report it")
    # --- monitor flights: the full system, integrated by heyoka as validate does
    mon_d = None
    if cl.monitor is not None:
        mon_d = model_in.sample(np.random.default_rng(cl.monitor.seed), cl.monitor.flights)[1]

    def monitor(layers) -> dict:
        cols, hit = monitor_outcomes(build_system(case, weights={spec.network: layers}), mon_d, mon_stops)
        ok = success_mask(success, cols, hit)
        with np.errstate(all="ignore"):  # a miss's outputs are NaN; a NaN loss is refused below
            term = np.asarray(terminal.evaluate(cols.__getitem__, backend="numpy"), dtype=float)
        term = term[hit] if np.ndim(term) else np.full(int(hit.sum()), float(term))
        if not np.isfinite(term).all():
            raise InputError(f"{where}.terminal", f"{cl.terminal!r} is NaN or inf for "
                                                  f"{int(np.sum(~np.isfinite(term)))} of {len(term)} monitor flights "
                                                  "at the event; write a loss defined at every state the flights "
                                                  "reach")
        return {"flights": int(len(hit)), "missed": int(np.sum(~hit)), "success": float(np.mean(ok)),
                "terminal_loss": float(np.mean(term)) if len(term) else float("inf")}

    def score(m):
        return (selection_score(m), -m["terminal_loss"])

    # --- the optimisation, in the epoch loop of ett train (an epoch is one step)
    opt = torch.optim.Adam(model.parameters(), lr=spec.learning_rate)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=spec.lr_decay)
    history: list = []
    monitors: list = []
    best = {"score": None, "layers": None, "step": 0}
    start = 0
    expected = {**checkpoint_tie(case.sha256, spec, init_sha),
                "data_label": "the starting network (training.closed_loop.init_weights)"}
    ckpt = paths["checkpoint"].with_suffix(".pt")
    journal = HistoryJournal(ckpt)
    if not resume:
        journal.reset()
        if cl.monitor is not None:
            m0 = monitor(model.get_layers())
            monitors.append({"step": 0, **m0})
            best = {"score": score(m0), "layers": model.get_layers(), "step": 0}
            log.info("step 0 (the starting network): monitor %s", m0)
    else:
        st, history = resume_from(ckpt, read_torch_checkpoint, expected, journal)
        start = restore_torch_state(st, model, opt, sched, rng)
        monitors = list(st["monitors"])
        if st["best_layers"]:
            best = {"score": tuple(st["best_score"]), "step": int(st["best_step"]),
                    "layers": [(W.numpy().copy(), b.numpy().copy()) for W, b in st["best_layers"]]}

    def snapshot(epoch):
        bl = [(torch.tensor(W), torch.tensor(b)) for W, b in best["layers"]] if best["layers"] else []
        return torch_state(epoch, model, opt, sched, rng, history_rows=len(history), monitors=monitors,
                           best_layers=bl, best_score=list(best["score"]) if best["score"] else [],
                           best_step=best["step"], **expected)

    def checkpoint(state):
        journal.sync(history, state["history_rows"])
        with atomic_path(ckpt, force=True) as tmp:
            torch.save(state, tmp)

    last = {"loss": float("nan"), "monitor": float("nan"), "curvature": float("nan")}
    lost = cl.lost

    def epoch_step(epoch):
        _, d = model_in.sample(rng, spec.batch_size)
        if cv is not None:  # each start with its two displaced copies (3 x batch_size flights)
            d = displaced_triplets(rng, d, sigma, cv.offset)
        r, pars = fly(d)
        n = len(d)
        loss_i = torch.zeros(n, dtype=torch.float64)
        idx = torch.nonzero(r["reached"])[:, 0]
        if len(idx):
            sub = {k: v[idx] for k, v in pars.items()}
            outs = _outputs_at(tsys, r["state"][idx], r["time"][idx], sub, terminal_outputs)
            term = terminal.evaluate(outs.__getitem__, backend="torch")
            if not isinstance(term, torch.Tensor) or term.ndim == 0:
                term = torch.full((len(idx),), float(term), dtype=torch.float64)
            _require_finite(term, f"{where}.terminal", cl.terminal, epoch, "at the event")
            loss_i = loss_i.index_put((idx,), term)
        miss = torch.nonzero(~r["reached"])[:, 0]
        if len(miss):
            pen = torch.full((len(miss),), float(lost.penalty), dtype=torch.float64)
            if not fixed_time:
                sub = {k: v[miss] for k, v in pars.items()}
                g = tsys.at(r["last"][miss], r["last_time"][miss], sub).column(tsys.event)
                pen = pen + torch.nan_to_num(g / lost.scale) ** 2
            loss_i = loss_i.index_put((miss,), pen)
        if running is not None:
            _require_finite(r["running"], f"{where}.running", cl.running, epoch, "integrated along the flight")
            loss_i = loss_i + r["running"]
        if cl.anchor is not None:
            loss_i = loss_i + cl.anchor.weight * r["anchor"] / cl.anchor.scale**2
        loss = loss_i.mean()
        if cv is not None:
            vals = {name: torch.zeros(n, dtype=torch.float64) for name in curvature_outputs}
            if len(idx):
                sub = {k: v[idx] for k, v in pars.items()}
                outs = _outputs_at(tsys, r["state"][idx], r["time"][idx], sub, curvature_outputs)
                for name in vals:
                    _require_finite(outs[name], f"{where}.curvature.outputs.{name}", name, epoch, "at the event")
                vals = {name: v.index_put((idx,), outs[name]) for name, v in vals.items()}
            pen, _ = curvature_penalty(vals, cv.outputs, r["reached"], spec.batch_size)
            last["curvature"] = float(pen.detach())
            loss = loss + cv.weight * pen
        opt.zero_grad()
        loss.backward()
        grads = [p_.grad for p_ in model.parameters() if p_.grad is not None]
        if not all(bool(torch.isfinite(g_).all()) for g_ in grads):
            n_stop = int(r["stopped"].sum())
            raise TrainingDiverged(f"{where}: the gradient of step {epoch} is not finite: a flight's state became "
                                   f"NaN or inf within a step ({n_stop} of {n} flights were stopped in this step's "
                                   "batch), which poisons the gradient of the whole batch; add a `stop` condition "
                                   "that ends a flight before it leaves the dynamics' domain, or shorten `step`")
        if cl.gradient_clip is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cl.gradient_clip)
        opt.step()
        sched.step()
        check_finite_parameters(np.concatenate([p_.detach().numpy().ravel() for p_ in model.parameters()]), epoch)
        last["loss"] = float(loss.detach())
        if cv is not None:
            log.debug("step %d: loss %.6g, curvature penalty %.6g (before its weight)", epoch, last["loss"],
                      last["curvature"])
        last["monitor"] = float("nan")
        if cl.monitor is not None and (epoch % cl.monitor.every == 0 or epoch == spec.epochs):
            m = monitor(model.get_layers())
            monitors.append({"step": epoch, **m})
            last["monitor"] = m["terminal_loss"]
            if score(m) > best["score"]:
                best.update(score=score(m), layers=model.get_layers(), step=epoch)
            log.info("step %d: monitor %s%s", epoch, m, "" if cv is None else
                     f"; this step's curvature penalty {last['curvature']:.4g} (before its weight)")

    t_start = time.perf_counter()
    run_epochs(label="closed-loop training", epochs=spec.epochs, start=start, history=history,
               epoch_step=epoch_step, losses=lambda: (last["loss"], last["monitor"]), snapshot=snapshot,
               save=checkpoint, checkpoint_every=spec.checkpoint_every, progress=progress, loss_name="loss",
               checkpoint_path=ckpt)
    kept = best["layers"] if best["layers"] is not None else model.get_layers()
    kept_step = best["step"] if best["layers"] is not None else spec.epochs
    result = {"mode": "closed_loop", "epochs": spec.epochs, "seed": seed,
              "flights_per_step": spec.batch_size * (1 if cv is None else 3),
              "step": cl.step, "final_loss": history[-1][1], "kept_step": kept_step,
              "monitor": monitors, "rhs_agreement": rel,
              "seconds": training_seconds(history, t_start),
              "init_weights": None if init_path is None else str(init_path), "init_weights_sha256": init_sha,
              "torch_kernels": torch_kernels()}
    if cv is not None:
        result["final_curvature_penalty"] = last["curvature"]  # the last step's, before its weight
    if monitors:
        result["kept_monitor"] = next(m for m in monitors if m["step"] == kept_step)
    with outputs_together(paths):
        write_outputs(case, paths, net, heyoka_parameters(net, kept), history, result)
        result["figure"] = closed_loop_fit(history, monitors, kept_step, paths["figure"], c.name)
        write_summary(paths, result)
    if ckpt.is_file():
        ckpt.unlink()
    journal.reset()
    return result
