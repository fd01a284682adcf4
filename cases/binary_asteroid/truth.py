"""Synthetic truth of the binary-asteroid case: the CR3BP with a mascon primary.

The case learns the irregular gravity of a Didymos-like primary as a neural term in the
rotating-frame Hamiltonian of the circular restricted three-body problem, then maps the
landing dispersion of a cubesat on Dimorphos. This module is the "truth" that the training
arcs are drawn from; run it as a script to write them::

    python cases/binary_asteroid/truth.py --out PATH [--arcs 100] [--seed 1] [--held-out 10]

Units and frame (nondimensional, rotating with the binary)
-----------------------------------------------------------
* length unit: the separation a = 1.19 km; time unit: 1/n = 6830 s (the frame rotates at
  rate 1 about +z); mass unit: the system mass 5.4e11 kg (so G = 1).
* mu = 4.3e9 / 5.4e11 = 0.0079629... (Dimorphos / system). The primary's centre of mass sits
  at (-mu, 0, 0), Dimorphos (a point mass mu) at (1 - mu, 0, 0). Both bodies are tidally
  locked, so both are fixed in this frame and the field is time independent. The frame's
  rotation rate is kept at exactly 1: the mutual orbit is not re-solved for the extended
  primary (a synthetic truth, not an ephemeris).
* state: q = (x, y, z) and the canonical momenta p = (px, py, pz) of
  H = |p|^2/2 + y*px - x*py + U(q), so px = vx - y, py = vy + x, pz = vz, with
  U_CR3BP = -(1 - mu)/r1 - mu/r2 and U_truth = -sum_k m_k/|q - q_k| - mu/r2.

The truth primary is a set of mascons: the nodes of a regular cubic grid (spacing 80 m)
inside the ellipsoid of semi-axes 0.41 x 0.40 x 0.30 km (408 nodes), weighted by a density
that is 50 % higher at the centre of a seeded off-centre Gaussian region and tilted linearly
so that the centre of mass stays exactly at (-mu, 0, 0); total mass exactly 1 - mu. The
perturbation U_truth - U_CR3BP therefore starts at the quadrupole (oblateness, elongation)
and the heavy region adds an irregular, asymmetric part.

Everything here is numeric and free of I/O except :func:`write_arcs` and :func:`main`.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

# --- physical constants and units -------------------------------------------------------
LENGTH_UNIT_KM = 1.19  # separation of the binary
TIME_UNIT_S = 6830.0  # 1/n, n the mean motion (period 11.92 h)
MASS_UNIT_KG = 5.4e11  # system mass
MASS_SECONDARY_KG = 4.3e9  # Dimorphos
MU = MASS_SECONDARY_KG / MASS_UNIT_KG  # 0.0079629...
PRIMARY = np.array([-MU, 0.0, 0.0])  # centre of mass of the primary, length units
SECONDARY = np.array([1.0 - MU, 0.0, 0.0])  # Dimorphos

# --- the mascon primary -----------------------------------------------------------------
SEMI_AXES_KM = (0.41, 0.40, 0.30)
SEMI_AXES = np.array(SEMI_AXES_KM) / LENGTH_UNIT_KM  # length units
GRID_SPACING_KM = 0.08  # 408 grid nodes inside the ellipsoid
HEAVY_CONTRAST = 0.5  # relative density excess at the centre of the heavy region
HEAVY_WIDTH_KM = 0.12  # Gaussian standard deviation of the heavy region
HEAVY_OFFSET = 0.5  # its centre, in ellipsoid-normalised radius (0 centre, 1 surface)
MASCON_SEED = 1  # the model's seed (the position of the heavy region)

# --- the training arcs ------------------------------------------------------------------
STATES = ("x", "y", "z", "px", "py", "pz")
SHELL = (0.2, 0.8)  # initial distance from Dimorphos, length units
PRIMARY_MIN_DISTANCE = 1.3 * SEMI_AXES[0]  # arcs coming closer to the primary centre are discarded
SECONDARY_MIN_DISTANCE = 0.16  # ... and closer to Dimorphos (about its Hill radius, 0.138)
DURATION = 0.5  # time units (57 min)
N_OBS = 20  # equally spaced observations per arc, both ends included


# ======================================================================================
# The mascon model
# ======================================================================================
def grid_nodes(spacing_km: float = GRID_SPACING_KM) -> np.ndarray:
    """Nodes of a cubic grid (cell centres, symmetric about the origin) inside the ellipsoid.

    Returns (N, 3) positions relative to the primary's centre, length units."""
    h = spacing_km / LENGTH_UNIT_KM
    axes = [(np.arange(-np.ceil(a / h), np.ceil(a / h)) + 0.5) * h for a in SEMI_AXES]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g[inside_ellipsoid(g)]


def inside_ellipsoid(r: np.ndarray) -> np.ndarray:
    """Whether points r (..., 3), relative to the primary's centre, lie in the ellipsoid."""
    return np.sum((np.asarray(r) / SEMI_AXES) ** 2, axis=-1) <= 1.0


def heavy_centre(seed: int = MASCON_SEED) -> np.ndarray:
    """Centre of the heavy region relative to the primary's centre: a seeded direction at
    ellipsoid-normalised radius HEAVY_OFFSET."""
    u = np.random.default_rng(seed).normal(size=3)
    return HEAVY_OFFSET * SEMI_AXES * u / np.linalg.norm(u)


def mascons(seed: int = MASCON_SEED) -> tuple[np.ndarray, np.ndarray]:
    """The truth primary: ``(positions (N, 3), masses (N,))`` in the rotating frame.

    Positions are absolute (centred at PRIMARY), masses sum to 1 - mu and their centre of
    mass is PRIMARY: the density is 1 + HEAVY_CONTRAST * exp(-|r - c|^2 / (2 w^2)) times a
    linear tilt 1 + b.r solved so that sum m_k r_k = 0 (the tilt removes the dipole the heavy
    region would add; it adds no mass since the grid is symmetric)."""
    r = grid_nodes()
    w = HEAVY_WIDTH_KM / LENGTH_UNIT_KM
    rho = 1.0 + HEAVY_CONTRAST * np.exp(-np.sum((r - heavy_centre(seed)) ** 2, axis=1) / (2 * w * w))
    # sum_k rho_k (1 + b.r_k) r_k = 0  <=>  (sum_k rho_k r_k r_k^T) b = -sum_k rho_k r_k
    b = np.linalg.solve((rho[:, None] * r).T @ r, -(rho @ r))
    m = rho * (1.0 + r @ b)
    if np.any(m <= 0):
        raise ValueError("density tilt makes a mascon mass non-positive")
    m *= (1.0 - MU) / m.sum()
    return r + PRIMARY, m


def point_mass_primary() -> tuple[np.ndarray, np.ndarray]:
    """The CR3BP primary as a one-mascon model: mass 1 - mu at PRIMARY."""
    return PRIMARY[None, :].copy(), np.array([1.0 - MU])


# ======================================================================================
# Potentials and accelerations in numpy (q of shape (..., 3), length units)
# ======================================================================================
def primary_potential(q, positions, masses) -> np.ndarray:
    """-sum_k m_k / |q - q_k|, shape q.shape[:-1]."""
    d = np.asarray(q, dtype=float)[..., None, :] - positions
    return -np.sum(masses / np.linalg.norm(d, axis=-1), axis=-1)


def primary_acceleration(q, positions, masses) -> np.ndarray:
    """-grad of :func:`primary_potential`: -sum_k m_k (q - q_k) / |q - q_k|^3, shape q.shape."""
    d = np.asarray(q, dtype=float)[..., None, :] - positions
    r3 = np.linalg.norm(d, axis=-1) ** 3
    return -np.sum((masses / r3)[..., None] * d, axis=-2)


def secondary_potential(q) -> np.ndarray:
    """-mu / r2 (Dimorphos, a point mass in both models)."""
    return -MU / np.linalg.norm(np.asarray(q, dtype=float) - SECONDARY, axis=-1)


def truth_potential(q, positions=None, masses=None) -> np.ndarray:
    """U_truth(q): the mascon primary (default: :func:`mascons`) plus Dimorphos."""
    if positions is None:
        positions, masses = mascons()
    return primary_potential(q, positions, masses) + secondary_potential(q)


def cr3bp_potential(q) -> np.ndarray:
    """U_CR3BP(q) = -(1 - mu)/r1 - mu/r2."""
    q = np.asarray(q, dtype=float)
    return -(1.0 - MU) / np.linalg.norm(q - PRIMARY, axis=-1) + secondary_potential(q)


def perturbation_potential(q, positions=None, masses=None) -> np.ndarray:
    """U_truth(q) - U_CR3BP(q): what the network learns (Dimorphos cancels)."""
    if positions is None:
        positions, masses = mascons()
    return primary_potential(q, positions, masses) - primary_potential(q, *point_mass_primary())


def perturbation_acceleration(q, positions=None, masses=None) -> np.ndarray:
    """-grad of :func:`perturbation_potential`, shape q.shape."""
    if positions is None:
        positions, masses = mascons()
    return primary_acceleration(q, positions, masses) - primary_acceleration(q, *point_mass_primary())


def hamiltonian(state, positions=None, masses=None) -> np.ndarray:
    """The truth Hamiltonian at states (..., 6) = (x, y, z, px, py, pz)."""
    s = np.asarray(state, dtype=float)
    q, p = s[..., :3], s[..., 3:]
    return (0.5 * np.sum(p * p, axis=-1) + q[..., 1] * p[..., 0] - q[..., 0] * p[..., 1]
            + truth_potential(q, positions, masses))


def to_momenta(q, v) -> np.ndarray:
    """Canonical momenta from rotating-frame velocities: p = v + (-y, x, 0)."""
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    return v + np.stack([-q[..., 1], q[..., 0], np.zeros_like(q[..., 0])], axis=-1)


# ======================================================================================
# heyoka dynamics
# ======================================================================================
def state_vars():
    """The heyoka variables x, y, z, px, py, pz."""
    import heyoka as hy

    return list(hy.make_vars(*STATES))


def truth_hamiltonian(positions=None, masses=None):
    """``(vars, H)``: the heyoka variables (x, y, z, px, py, pz) and the truth Hamiltonian
    with the given mascons (default :func:`mascons`; :func:`point_mass_primary` gives the
    CR3BP)."""
    import heyoka as hy

    if positions is None:
        positions, masses = mascons()
    v = state_vars()
    x, y, z, px, py, pz = v

    def inv_dist(c):
        return 1.0 / hy.sqrt((x - float(c[0])) ** 2 + (y - float(c[1])) ** 2 + (z - float(c[2])) ** 2)

    U = -hy.sum([float(m) * inv_dist(c) for c, m in zip(positions, masses)]) - MU * inv_dist(SECONDARY)
    H = 0.5 * (px ** 2 + py ** 2 + pz ** 2) + y * px - x * py + U
    return v, H


def hamilton_equations(vars_, H):
    """Hamilton's equations as heyoka ``(var, rhs)`` pairs: dq/dt = dH/dp, dp/dt = -dH/dq,
    derived with ``heyoka.diff``."""
    import heyoka as hy

    q, p = vars_[:3], vars_[3:]
    return ([(qi, hy.diff(H, pi)) for qi, pi in zip(q, p)]
            + [(pi, -hy.diff(H, qi)) for qi, pi in zip(q, p)])


def truth_dynamics(positions=None, masses=None):
    """The truth equations of motion as heyoka ``(var, rhs)`` pairs, state order STATES."""
    return hamilton_equations(*truth_hamiltonian(positions, masses))


def collision_events(vars_):
    """Terminal events: entering the sphere of radius PRIMARY_MIN_DISTANCE about the primary
    or SECONDARY_MIN_DISTANCE about Dimorphos (arcs that do so are discarded)."""
    import heyoka as hy

    x, y, z = vars_[:3]

    def sphere(c, r):
        return hy.t_event((x - float(c[0])) ** 2 + (y - float(c[1])) ** 2 + (z - float(c[2])) ** 2 - r * r)

    return [sphere(PRIMARY, PRIMARY_MIN_DISTANCE), sphere(SECONDARY, SECONDARY_MIN_DISTANCE)]


def truth_integrator(positions=None, masses=None, tol: float | None = None):
    """A heyoka integrator of the truth dynamics (compact mode, for the many mascons), with
    the collision events. ``tol`` defaults to machine epsilon."""
    import heyoka as hy

    vars_, H = truth_hamiltonian(positions, masses)
    kw = {} if tol is None else {"tol": tol}
    return hy.taylor_adaptive(hamilton_equations(vars_, H), [0.0] * 6, compact_mode=True,
                              t_events=collision_events(vars_), **kw)


# ======================================================================================
# Training arcs
# ======================================================================================
def sample_initial_state(rng: np.random.Generator) -> np.ndarray:
    """One initial state (x, y, z, px, py, pz) around Dimorphos.

    Position: uniform distance in SHELL from Dimorphos, isotropic direction, redrawn until it
    is farther than PRIMARY_MIN_DISTANCE from the primary. Rotating-frame velocity: isotropic,
    speed uniform in [0, v_esc] with v_esc = sqrt(2 mu / d) the escape speed from Dimorphos
    at distance d (0.14 to 0.28 here: of the order of the local orbital speed)."""
    while True:
        u = rng.normal(size=3)
        d = rng.uniform(*SHELL)
        q = SECONDARY + d * u / np.linalg.norm(u)
        if np.linalg.norm(q - PRIMARY) > PRIMARY_MIN_DISTANCE:
            break
    w = rng.normal(size=3)
    v = rng.uniform(0.0, np.sqrt(2.0 * MU / d)) * w / np.linalg.norm(w)
    return np.concatenate([q, to_momenta(q, v)])


class ArcSet(NamedTuple):
    """Arcs sharing one observation grid (a NamedTuple: importable without sys.modules)."""

    t: np.ndarray  # (n_obs,) observation times, 0 to duration
    states: np.ndarray  # (n_arcs, n_obs, 6), columns in STATES order
    n_rejected: int  # arcs discarded for a close approach


def generate_arcs(n_arcs: int = 100, seed: int = 1, duration: float = DURATION, n_obs: int = N_OBS,
                  positions=None, masses=None, ta=None, max_tries: int = 100_000) -> ArcSet:
    """``n_arcs`` truth arcs, each from :func:`sample_initial_state` (``default_rng(seed)``),
    observed at ``linspace(0, duration, n_obs)``; arcs that trigger a collision event are
    discarded and redrawn. ``ta`` may be a prebuilt :func:`truth_integrator` for these
    mascons (default: built here)."""
    if ta is None:
        ta = truth_integrator(positions, masses)
    import heyoka as hy

    rng = np.random.default_rng(seed)
    grid = np.linspace(0.0, duration, n_obs)
    arcs, rejected = [], 0
    for _ in range(max_tries):
        if len(arcs) == n_arcs:
            break
        ta.time = 0.0
        ta.state[:] = sample_initial_state(rng)
        ta.reset_cooldowns()
        out = ta.propagate_grid(grid)
        if out[0] == hy.taylor_outcome.time_limit:
            arcs.append(np.array(out[-1]))
        else:
            rejected += 1
    else:
        raise RuntimeError(f"only {len(arcs)} of {n_arcs} arcs in {max_tries} tries")
    return ArcSet(grid, np.array(arcs).reshape(n_arcs, n_obs, 6), rejected)


def held_out_indices(n_arcs: int, n_held: int, seed: int) -> np.ndarray:
    """Sorted indices of the held-out arcs: a seeded choice, independent of the arcs' stream."""
    if not 0 <= n_held <= n_arcs:
        raise ValueError(f"cannot hold out {n_held} of {n_arcs} arcs")
    return np.sort(np.random.default_rng([seed, 7]).choice(n_arcs, n_held, replace=False))


def irregularity(positions=None, masses=None, seed: int = 0, n: int = 2000) -> dict[str, float]:
    """RMS of |perturbation acceleration| / |point-mass primary acceleration| over random
    points: in the training shell around Dimorphos, and on the sphere of radius
    PRIMARY_MIN_DISTANCE about the primary."""
    if positions is None:
        positions, masses = mascons()
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    near_sec = SECONDARY + rng.uniform(*SHELL, size=(n, 1)) * u
    near_sec = near_sec[np.linalg.norm(near_sec - PRIMARY, axis=1) > PRIMARY_MIN_DISTANCE]
    near_pri = PRIMARY + PRIMARY_MIN_DISTANCE * u

    def ratio(q):
        a = np.linalg.norm(perturbation_acceleration(q, positions, masses), axis=1)
        a0 = np.linalg.norm(primary_acceleration(q, *point_mass_primary()), axis=1)
        return float(np.sqrt(np.mean((a / a0) ** 2)))

    return {"near_dimorphos": ratio(near_sec), "near_primary": ratio(near_pri)}


# ======================================================================================
# Script entry point (the only I/O)
# ======================================================================================
def model_attributes(seed: int, mascon_seed: int, masses: np.ndarray, held_out: np.ndarray,
                     n_rejected: int, duration: float, n_obs: int) -> dict:
    """Root attributes of the arcs file."""
    return {
        "description": "binary asteroid truth arcs: rotating-frame CR3BP with a mascon primary "
                       "(cases/binary_asteroid/truth.py)",
        "frame": "rotating with the binary at rate 1 about +z; primary at (-mu,0,0), Dimorphos at (1-mu,0,0)",
        "hamiltonian": "H = (px^2+py^2+pz^2)/2 + y*px - x*py - sum_k m_k/|q-q_k| - mu/r2",
        "states": list(STATES),
        "mu": MU,
        "length_unit_km": LENGTH_UNIT_KM,
        "time_unit_s": TIME_UNIT_S,
        "mass_unit_kg": MASS_UNIT_KG,
        "seed": seed,
        "mascon_seed": mascon_seed,
        "n_mascons": len(masses),
        "semi_axes_km": np.array(SEMI_AXES_KM),
        "semi_axes": SEMI_AXES,
        "grid_spacing_km": GRID_SPACING_KM,
        "heavy_contrast": HEAVY_CONTRAST,
        "heavy_width_km": HEAVY_WIDTH_KM,
        "heavy_centre_from_primary": heavy_centre(mascon_seed),
        "shell": np.array(SHELL),
        "primary_min_distance": PRIMARY_MIN_DISTANCE,
        "secondary_min_distance": SECONDARY_MIN_DISTANCE,
        "duration": duration,
        "n_obs": n_obs,
        "n_rejected": n_rejected,
        "held_out": np.asarray(held_out, dtype=np.int64),
    }


def write_arcs(path: Path, arcs: ArcSet, attrs: dict, positions, masses, force: bool = False) -> None:
    """Write ``/arcs/<i>/{t, x, y, z, px, py, pz}`` (i = 0, 1, ...), ``/mascons/{positions,
    masses}`` and root ``attrs`` to ``path`` atomically (a temporary file beside it, then
    ``os.replace``). Refuses to overwrite an existing file unless ``force``."""
    import h5py

    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists (use --force to overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            for k, v in attrs.items():
                f.attrs[k] = v
            g = f.create_group("arcs")
            for i, s in enumerate(arcs.states):
                a = g.create_group(str(i))
                a.create_dataset("t", data=arcs.t)
                for j, name in enumerate(STATES):
                    a.create_dataset(name, data=s[:, j])
            m = f.create_group("mascons")
            m.create_dataset("positions", data=positions)
            m.create_dataset("masses", data=masses)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="HDF5 file to write")
    ap.add_argument("--arcs", type=int, default=100, help="number of arcs (default 100)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the initial conditions (default 1)")
    ap.add_argument("--held-out", type=int, default=10, help="arcs marked held out (default 10)")
    ap.add_argument("--mascon-seed", type=int, default=MASCON_SEED, help="seed of the mascon model (default 1)")
    ap.add_argument("--duration", type=float, default=DURATION, help="arc length, time units (default 0.5)")
    ap.add_argument("--obs", type=int, default=N_OBS, help="observations per arc (default 20)")
    ap.add_argument("--force", action="store_true", help="overwrite an existing file")
    a = ap.parse_args(argv)
    if a.out.exists() and not a.force:
        print(f"truth.py: error: {a.out} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    pos, m = mascons(a.mascon_seed)
    arcs = generate_arcs(a.arcs, a.seed, a.duration, a.obs, pos, m)
    held = held_out_indices(a.arcs, a.held_out, a.seed)
    write_arcs(a.out, arcs, model_attributes(a.seed, a.mascon_seed, m, held, arcs.n_rejected, a.duration,
                                             a.obs), pos, m, force=a.force)
    irr = irregularity(pos, m)
    print(f"wrote {a.out}: {a.arcs} arcs x {a.obs} observations ({arcs.n_rejected} discarded), "
          f"{len(m)} mascons, mu = {MU:.10g}, held out {held.tolist()}; "
          f"RMS |da|/|a| {irr['near_dimorphos']:.3g} near Dimorphos, {irr['near_primary']:.3g} near the primary; "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
