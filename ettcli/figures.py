"""PNG figures of a validation: MC vs ETT histograms, event states coloured by density,
and ETT error against the distance from the nominal inputs. Files are written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, force: bool) -> str:
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    _mpl().close(fig)
    return str(path)


def local_density(points: np.ndarray, bins: int = 40) -> np.ndarray:
    """Counts of the histogram cell each point falls in (a cheap local density)."""
    pts = np.asarray(points, dtype=np.float64)
    H, edges = np.histogramdd(pts, bins=bins)
    idx = [np.clip(np.searchsorted(e, pts[:, i], side="right") - 1, 0, bins - 1) for i, e in enumerate(edges)]
    return H[tuple(idx)]


def histograms(outputs, mc, ett, path: Path, force: bool, title: str) -> str:
    plt = _mpl()
    n = len(outputs)
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for i, o in enumerate(outputs):
        ax = axes[i // cols][i % cols]
        a, b = mc[:, i], ett[:, i]
        lo, hi = np.nanmin(np.r_[a, b]), np.nanmax(np.r_[a, b])
        if not np.isfinite(lo) or hi <= lo:
            lo, hi = lo - 0.5, lo + 0.5
        bins = np.linspace(lo, hi, 60)
        # densities: the map's draw is independent of the Monte Carlo's and larger
        ax.hist(a, bins=bins, density=True, histtype="stepfilled", alpha=0.35, label="Monte Carlo", color="tab:blue")
        ax.hist(b, bins=bins, density=True, histtype="step", lw=1.5, label="ETT", color="tab:red")
        ax.set_title(o)
        ax.ticklabel_format(useOffset=True, style="sci", scilimits=(-3, 4))
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path, force)


def manifold(names, points, path: Path, force: bool, title: str, color: str = "density",
             nominal=None, scale: float = 1.0, unit: str = "") -> str:
    """Event states (2 or 3 coordinates) coloured by local density (red high, blue low) or by
    their distance from the nominal event state (``color="deviation"``, times ``scale``)."""
    plt = _mpl()
    if color == "deviation":
        dens = scale * np.linalg.norm(points - np.asarray(nominal)[None, :], axis=1)
        label = "distance from the nominal point" + (f" [{unit}]" if unit else "")
    else:
        dens = local_density(points, bins=30 if points.shape[1] == 3 else 50)
        label = "local density (samples per cell)"
    order = np.argsort(dens)
    fig = plt.figure(figsize=(6, 5))
    if points.shape[1] == 3:
        ax = fig.add_subplot(111, projection="3d")
        sc = ax.scatter(*points[order].T, c=dens[order], cmap="jet", s=3)
        ax.set_zlabel(names[2])
    else:
        ax = fig.add_subplot(111)
        sc = ax.scatter(*points[order].T, c=dens[order], cmap="jet", s=3)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    fig.colorbar(sc, ax=ax, label=label, shrink=0.8)
    ax.set_title(title)
    return _save(fig, path, force)


def error_vs_distance(distance, error, order: int, path: Path, force: bool, title: str) -> str:
    """ETT error against the input distance, with the slope k+1 of a truncated order-k map."""
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ok = (distance > 0) & (error > 0) & np.isfinite(error)
    ax.loglog(distance[ok], error[ok], ".", ms=2, alpha=0.5, label="samples")
    if ok.sum() > 10:
        d = np.sort(distance[ok])
        ref_x = np.array([d[len(d) // 10], d[-1]])
        # anchor the reference line at the upper envelope near the largest distances
        sel = distance[ok] > np.quantile(distance[ok], 0.9)
        anchor = np.quantile(error[ok][sel], 0.9) if sel.any() else error[ok].max()
        ax.loglog(ref_x, anchor * (ref_x / ref_x[-1]) ** (order + 1), "k--", label=f"slope {order + 1}")
    from matplotlib.ticker import NullFormatter

    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("distance of the inputs from nominal (in standard deviations)")
    ax.set_ylabel("max over outputs of |ETT - MC| / MC std")
    ax.legend()
    ax.set_title(title)
    return _save(fig, path, force)


def trajectory_fit(system, pars, arcs, held, history, path: Path, name: str) -> str:
    """Observed arcs (dots) against the trained model integrated from each arc's first
    observation (lines), and the loss curve."""
    import heyoka as hy

    plt = _mpl()
    n = system.n_states
    show = arcs[:4]
    fig, axes = plt.subplots(1, n + 1, figsize=(4.2 * (n + 1), 3.4), squeeze=False)
    ta = hy.taylor_adaptive(system.ode, np.zeros(n), compact_mode=True)
    npar = len(ta.pars)
    for k, arc in enumerate(show):
        ta.state[:] = arc.x[0]
        ta.time = float(arc.t[0])
        ta.pars[:] = pars[:npar]
        grid = np.linspace(arc.t[0], arc.t[-1], 400)
        sol = ta.propagate_grid(grid)[-1]
        tag = " (held out)" if arcs.index(arc) in held else ""
        for i in range(n):
            ax = axes[0][i]
            line = ax.plot(grid, sol[:, i], lw=1.2, label=f"model, arc {arc.name}{tag}")[0]
            ax.plot(arc.t, arc.x[:, i], "o", ms=3, color=line.get_color(), label=f"data, arc {arc.name}{tag}")
    for i in range(n):
        axes[0][i].set_title(system.state_names[i])
        axes[0][i].set_xlabel("t")
    axes[0][0].legend(fontsize=6)
    ax = axes[0][n]
    if history:
        h = np.asarray(history, dtype=float)
        ax.semilogy(h[:, 0], h[:, 1], label="training loss")
        if np.isfinite(h[:, 2]).any():
            ax.semilogy(h[:, 0], h[:, 2], label="validation loss")
        ax.set_xlabel("epoch")
        ax.legend(fontsize=8)
    ax.set_title("loss")
    fig.suptitle(f"{name}: trained model against the data")
    return _save(fig, path, True)


def cloning_fit(Y_true, Y_pred, history, path: Path, name: str) -> str:
    plt = _mpl()
    n = Y_true.shape[1]
    fig, axes = plt.subplots(1, n + 1, figsize=(3.8 * (n + 1), 3.4), squeeze=False)
    for i in range(n):
        ax = axes[0][i]
        ax.plot(Y_true[:, i], Y_pred[:, i], ".", ms=1, alpha=0.4)
        lo, hi = np.min(Y_true[:, i]), np.max(Y_true[:, i])
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set_xlabel(f"output {i}: data")
        ax.set_ylabel("network")
    h = np.asarray(history, dtype=float)
    ax = axes[0][n]
    if len(h):
        ax.semilogy(h[:, 0], h[:, 1], label="training")
        if np.isfinite(h[:, 2]).any():
            ax.semilogy(h[:, 0], h[:, 2], label="validation")
        ax.legend(fontsize=8)
        ax.set_xlabel("epoch")
    ax.set_title("loss (MSE)")
    fig.suptitle(f"{name}: behavioural cloning (validation samples)")
    return _save(fig, path, True)


def closed_loop_fit(history, monitors, kept_step: int, path: Path, name: str) -> str:
    """Closed-loop training: the loss of each step's flights, and the monitor flights' success
    fraction and mean terminal loss at each check, the kept network's step marked."""
    plt = _mpl()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), squeeze=False)
    h = np.asarray(history, dtype=float)
    ax = axes[0][0]
    if len(h):
        ax.semilogy(h[:, 0], h[:, 1], lw=1)
    ax.set_xlabel("step")
    ax.set_title("loss of the step's flights")
    ax = axes[0][1]
    if monitors:
        st = [m["step"] for m in monitors]
        l1 = ax.plot(st, [m["success"] for m in monitors], "o-", label="success fraction (left)")
        ax.set_ylim(-0.02, 1.02)
        ax2 = ax.twinx()
        l2 = ax2.semilogy(st, [m["terminal_loss"] for m in monitors], "s--", color="C1",
                          label="mean terminal loss (right)")
        ax2.set_ylabel("mean terminal loss")
        l3 = [ax.axvline(kept_step, color="k", lw=0.8, ls=":", label="kept")]
        ax.legend(handles=l1 + l2 + l3, fontsize=8, loc="center right")
    ax.set_xlabel("step")
    ax.set_title("monitor flights (heyoka)" if monitors else "no monitor flights")
    fig.suptitle(f"{name}: closed-loop training (kept: step {kept_step})")
    return _save(fig, path, True)


def nominal_trajectory(system, problem, t_end: float, names, path: Path, force: bool, title: str,
                       units: dict | None = None) -> str:
    """The nominal trajectory of an unswitched case: the chosen states (3: a 3D path)."""
    import heyoka as hy

    plt = _mpl()
    units = units or {}
    idx = [system.state_names.index(n) for n in names]
    ta = hy.taylor_adaptive(system.ode, problem.x0, compact_mode=True)
    ta.pars[:] = problem.pars[: len(ta.pars)]
    ta.time = problem.t0
    grid = np.linspace(problem.t0, t_end, 600)
    sol = ta.propagate_grid(grid)[-1]
    fig = plt.figure(figsize=(11, 4.5))
    if len(idx) >= 3:
        ax = fig.add_subplot(121, projection="3d")
        ax.plot(*sol[:, idx[:3]].T, lw=1.5)
        ax.plot(*sol[0, idx[:3]], "ko", label="start")
        ax.plot(*sol[-1, idx[:3]], "rs", label="event")
        ax.set_zlabel(names[2])
    else:
        ax = fig.add_subplot(121)
        ax.plot(*sol[:, idx[:2]].T, lw=1.5)
        ax.plot(*sol[0, idx[:2]], "ko", label="start")
        ax.plot(*sol[-1, idx[:2]], "rs", label="event")
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.legend(fontsize=8)
    ax2 = fig.add_subplot(122)
    for i, n in zip(idx, names):
        ax2.plot(grid, sol[:, i], label=n + (f" [{units[n]}]" if n in units else ""))
    ax2.set_xlabel("t" + (f" [{units['t']}]" if "t" in units else ""))
    ax2.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path, force)


def switched_trajectory(sw, segments, names, path: Path, force: bool, title: str, units: dict | None = None) -> str:
    """The nominal switched trajectory: chosen states against time with the intervals where
    each control takes its ``when_positive`` value shaded, and the phase plane of the first two."""
    import heyoka as hy

    plt = _mpl()
    units = units or {}
    aug = sw.aug
    idx = [aug.state_names.index(n) for n in names]
    ta = hy.taylor_adaptive(aug.ode, np.zeros(aug.n_states), compact_mode=True)
    npar = len(ta.pars)
    fig, axes = plt.subplots(1, len(idx) + 1, figsize=(4.4 * (len(idx) + 1), 3.6), squeeze=False)
    ax_phase = axes[0][-1]
    for seg in segments:
        grid = np.linspace(seg.t_start, seg.t_end, 200)
        ta.state[:] = seg.x_start
        ta.time = seg.t_start
        ta.pars[:] = seg.pars[:npar]
        sol = ta.propagate_grid(grid)[-1]
        on = any(m == "positive" for m in seg.modes.values())
        color = "tab:red" if on else "tab:blue"
        for k, i in enumerate(idx):
            axes[0][k].plot(grid, sol[:, i], color=color, lw=1.5)
            if on:
                axes[0][k].axvspan(seg.t_start, seg.t_end, color="tab:red", alpha=0.08)
        if len(idx) >= 2:
            ax_phase.plot(sol[:, idx[0]], sol[:, idx[1]], color=color, lw=1.5)
    for k, n in enumerate(names):
        axes[0][k].set_title(n + (f" [{units[n]}]" if n in units else ""))
        axes[0][k].set_xlabel("t" + (f" [{units['t']}]" if "t" in units else ""))
    if len(idx) >= 2:
        ax_phase.plot(*segments[0].x_start[idx[:2]], "ko", label="start")
        ax_phase.plot(*segments[-1].x_end[idx[:2]], "ks", label="end")
        ax_phase.set_xlabel(names[0])
        ax_phase.set_ylabel(names[1])
        ax_phase.plot([], [], color="tab:red", label="control on (when_positive)")
        ax_phase.plot([], [], color="tab:blue", label="control off")
        ax_phase.legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path, force)


def event_time(mc_t, ett_t, moments: dict, path: Path, force: bool, title: str, unit: str = "") -> str:
    """The distribution of the event time: Monte Carlo and ETT samples, with the ETT's exact
    mean, standard deviation and skewness."""
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6, 4))
    lo, hi = np.nanmin(np.r_[mc_t, ett_t]), np.nanmax(np.r_[mc_t, ett_t])
    bins = np.linspace(lo, hi, 50) if hi > lo else 10
    ax.hist(mc_t, bins=bins, density=True, alpha=0.35, color="tab:blue", label="Monte Carlo (full system)")
    ax.hist(ett_t, bins=bins, density=True, histtype="step", lw=1.5, color="tab:red", label="ETT polynomial")
    m, s, g = moments["mean"], moments["std"], moments["skewness"]
    ax.axvline(m, color="k", lw=1, ls="--", label=f"exact mean {m:.6g}")
    ax.set_xlabel("event time t" + (f" [{unit}]" if unit else ""))
    ax.set_ylabel("density")
    ax.set_title(f"{title}\nstd {s:.3g}, skewness {g:.3g} (exact, from the ETTs)", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, path, force)
