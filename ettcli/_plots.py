"""PNG figures of a validation: MC vs ETT histograms, event states coloured by density,
and ETT error against the distance from the nominal inputs. Files are written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._atomic import atomic_path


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
        ax.hist(a, bins=bins, histtype="stepfilled", alpha=0.35, label="Monte Carlo", color="tab:blue")
        ax.hist(b, bins=bins, histtype="step", lw=1.5, label="ETT", color="tab:red")
        ax.set_title(o)
        ax.ticklabel_format(useOffset=True, style="sci", scilimits=(-3, 4))
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path, force)


def manifold(names, points, path: Path, force: bool, title: str) -> str:
    """Event states (2 or 3 coordinates) coloured by local density (red high, blue low)."""
    plt = _mpl()
    dens = local_density(points, bins=30 if points.shape[1] == 3 else 50)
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
    fig.colorbar(sc, ax=ax, label="local density (samples per cell)", shrink=0.8)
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
