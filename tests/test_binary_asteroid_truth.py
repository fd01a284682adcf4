"""The binary-asteroid truth model (cases/binary_asteroid/truth.py): the mascon primary, its
far field against the point mass and MacCullagh's quadrupole, Hamilton's equations against
the hand-written CR3BP, energy conservation along arcs, and the arcs file."""

import importlib.util
from types import SimpleNamespace

import h5py
import heyoka as hy
import numpy as np
import pytest

from conftest import CASES


def _load_truth():
    spec = importlib.util.spec_from_file_location("binary_asteroid_truth", CASES / "binary_asteroid" / "truth.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


T = _load_truth()
MU = T.MU


@pytest.fixture(scope="module")
def model():
    return T.mascons()


@pytest.fixture(scope="module")
def ta(model):
    """One compiled truth integrator, shared (generate_arcs resets its state per arc)."""
    return T.truth_integrator(*model)


def unit_vectors(rng, n):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


# --- the mascon model --------------------------------------------------------------------
def test_units_and_mass_ratio():
    assert MU == pytest.approx(0.0079629629629, rel=1e-11)
    assert T.SEMI_AXES == pytest.approx(np.array([0.41, 0.40, 0.30]) / 1.19, rel=1e-15)
    assert T.PRIMARY.tolist() == [-MU, 0.0, 0.0] and T.SECONDARY.tolist() == [1 - MU, 0.0, 0.0]


def test_mascons_mass_centre_and_ellipsoid(model):
    pos, m = model
    assert 200 <= len(m) <= 1000 and pos.shape == (len(m), 3)
    # a sum of ~400 positive doubles: rounding error a few ulps of 1
    assert abs(m.sum() - (1 - MU)) < 1e-14
    assert np.all(m > 0)
    rel = pos - T.PRIMARY
    assert np.all(np.sum((rel / T.SEMI_AXES) ** 2, axis=1) <= 1.0)
    # the density tilt cancels the dipole: centre of mass at the primary to rounding
    assert np.abs(m @ rel).max() < 1e-15
    # irregular but mild: masses vary by tens of percent, not by orders of magnitude
    assert 1.1 < m.max() / m.min() < 3.0
    # the heavy region moves with the seed
    assert not np.allclose(T.mascons(2)[1], m)


def test_far_field_approaches_point_mass_like_the_quadrupole(model):
    """|U_mascon - U_pm| / |U_pm| ~ J/r^2; the remainder after MacCullagh's quadrupole,
    computed independently from the mascons' second moments, is O(R/r) smaller still."""
    pos, m = model
    rel = pos - T.PRIMARY
    second = (m[:, None, None] * rel[:, :, None] * rel[:, None, :]).sum(0)  # sum m x x^T
    u = unit_vectors(np.random.default_rng(3), 300)
    radii = [2.0, 4.0, 8.0, 16.0]
    rms, scaled = [], []
    for r in radii:
        q = T.PRIMARY + r * u
        U = T.primary_potential(q, pos, m)
        U0 = T.primary_potential(q, *T.point_mass_primary())
        d = U - U0
        x = q - T.PRIMARY
        quad = -(3 * np.einsum("ni,ij,nj->n", x, second, x) - r * r * np.trace(second)) / (2 * r ** 5)
        # octupole / quadrupole ~ R/r with R = 0.345 the largest semi-axis: bound R/r
        assert np.max(np.abs(d - quad)) < T.SEMI_AXES[0] / r * np.max(np.abs(quad))
        rel_rms = np.sqrt(np.mean((d / U0) ** 2))
        rms.append(rel_rms)
        scaled.append(rel_rms * r * r)
    assert rms[0] < 2e-3 and all(a > b for a, b in zip(rms, rms[1:]))
    # 1/r^2: rms * r^2 constant to the O(R/r)^2 octupole corrections (observed 1e-5 relative)
    assert np.ptp(scaled) < 1e-3 * np.mean(scaled)


def test_perturbation_potential_is_truth_minus_cr3bp(model):
    q = T.SECONDARY + 0.5 * unit_vectors(np.random.default_rng(4), 50)
    direct = T.truth_potential(q, *model) - T.cr3bp_potential(q)
    # both are differences of O(1) potentials: agree to a few ulps
    assert np.allclose(T.perturbation_potential(q, *model), direct, rtol=0, atol=1e-15)
    assert np.allclose(T.perturbation_potential(q), direct, rtol=0, atol=1e-15)  # default model
    # the field is genuinely irregular near Dimorphos, but a perturbation (percent level)
    irr = T.irregularity(*model)
    assert 3e-3 < irr["near_dimorphos"] < 0.1 and irr["near_dimorphos"] < irr["near_primary"] < 0.3


# --- Hamilton's equations ----------------------------------------------------------------
def rhs_at(dynamics, states):
    """Evaluate heyoka (var, rhs) pairs at states (n, 6) with a compiled function."""
    vars_ = [v for v, _ in dynamics]
    cf = hy.cfunc([f for _, f in dynamics], vars=vars_, compact_mode=True)
    return cf(np.ascontiguousarray(states.T)).T


def random_states(rng, n):
    q = T.SECONDARY + rng.uniform(0.2, 0.8, size=(n, 1)) * unit_vectors(rng, n)
    return np.hstack([q, rng.normal(scale=0.3, size=(n, 3))])


def test_point_mass_truth_reduces_to_textbook_cr3bp():
    """One mascon of mass 1 - mu at (-mu, 0, 0): the symbolically derived equations must be
    the rotating-frame CR3BP, x'' - 2y' - x = -(1-mu)(x+mu)/r1^3 - mu(x-1+mu)/r2^3 etc."""
    s = random_states(np.random.default_rng(5), 200)
    f = rhs_at(T.truth_dynamics(*T.point_mass_primary()), s)
    x, y, z, px, py, pz = s.T
    # velocities: the Legendre map p = v + (-y, x, 0)
    v = f[:, :3]
    assert np.allclose(v, np.stack([px + y, py - x, pz], axis=1), rtol=0, atol=1e-15)
    # accelerations: d/dt (p - (-y, x, 0)) = pdot + (ydot, -xdot, 0)
    acc = f[:, 3:] + np.stack([v[:, 1], -v[:, 0], np.zeros(len(s))], axis=1)
    r1 = np.sqrt((x + MU) ** 2 + y ** 2 + z ** 2)
    r2 = np.sqrt((x - 1 + MU) ** 2 + y ** 2 + z ** 2)
    g1, g2 = (1 - MU) / r1 ** 3, MU / r2 ** 3
    textbook = np.stack([2 * v[:, 1] + x - g1 * (x + MU) - g2 * (x - 1 + MU),
                         -2 * v[:, 0] + y - g1 * y - g2 * y,
                         -g1 * z - g2 * z], axis=1)
    # O(1)-sized terms summed in different orders: agreement to ~10 ulps
    assert np.allclose(acc, textbook, rtol=0, atol=1e-14)


def test_mascon_equations_match_numpy_acceleration(model):
    """The 408-mascon heyoka gradient against the direct numpy sum of point-mass pulls."""
    pos, m = model
    s = random_states(np.random.default_rng(6), 200)
    f = rhs_at(T.truth_dynamics(pos, m), s)
    q, p = s[:, :3], s[:, 3:]
    grav = T.primary_acceleration(q, pos, m) - MU * (q - T.SECONDARY) / np.linalg.norm(
        q - T.SECONDARY, axis=1, keepdims=True) ** 3
    pdot = np.stack([p[:, 1], -p[:, 0], np.zeros(len(s))], axis=1) + grav  # -dH/dq
    # sums of ~400 terms of size up to ~5, different order: 1e-13 is a few hundred ulps
    assert np.allclose(f[:, 3:], pdot, rtol=0, atol=1e-13)


# --- arcs --------------------------------------------------------------------------------
def test_hamiltonian_conserved_along_arcs(model, ta):
    arcs = T.generate_arcs(4, seed=11, positions=model[0], masses=model[1], ta=ta)
    H = T.hamiltonian(arcs.states, *model)
    drift = np.abs(H - H[:, :1]) / np.abs(H[:, :1])
    # Taylor integration at tol = eps over 0.5 time units: observed ~1e-15; the brief asks < 1e-10
    assert drift.max() < 1e-12


def test_arcs_stay_in_the_landing_region(model, ta):
    arcs = T.generate_arcs(8, seed=12, positions=model[0], masses=model[1], ta=ta)
    assert arcs.states.shape == (8, T.N_OBS, 6)
    assert np.allclose(arcs.t, np.linspace(0, T.DURATION, T.N_OBS), rtol=0, atol=0)
    q = arcs.states[..., :3]
    d2 = np.linalg.norm(q - T.SECONDARY, axis=-1)
    d1 = np.linalg.norm(q - T.PRIMARY, axis=-1)
    assert np.all((d2[:, 0] >= 0.2) & (d2[:, 0] <= 0.8))
    assert d2.min() > T.SECONDARY_MIN_DISTANCE and d1.min() > T.PRIMARY_MIN_DISTANCE


def test_generation_is_reproducible(model, ta):
    kw = dict(positions=model[0], masses=model[1], ta=ta)
    a, b = T.generate_arcs(3, seed=7, **kw), T.generate_arcs(3, seed=7, **kw)
    assert np.array_equal(a.states, b.states) and a.n_rejected == b.n_rejected
    assert not np.allclose(T.generate_arcs(3, seed=8, **kw).states, a.states)
    assert np.array_equal(T.held_out_indices(100, 10, 1), T.held_out_indices(100, 10, 1))


def test_script_writes_the_documented_file(tmp_path, model, ta):
    out = tmp_path / "arcs.h5"
    assert T.main(["--out", str(out), "--arcs", "5", "--held-out", "2", "--seed", "3"]) == 0
    ref = T.generate_arcs(5, seed=3, positions=model[0], masses=model[1], ta=ta)
    with h5py.File(out, "r") as f:
        assert sorted(f["arcs"]) == ["0", "1", "2", "3", "4"]
        for i in range(5):
            g = f["arcs"][str(i)]
            assert np.array_equal(g["t"][()], ref.t)
            for j, name in enumerate(T.STATES):
                assert np.array_equal(g[name][()], ref.states[i, :, j])
        a = f.attrs
        assert a["mu"] == MU and a["seed"] == 3 and a["n_mascons"] == len(model[1])
        assert a["length_unit_km"] == 1.19 and a["time_unit_s"] == 6830.0
        assert list(a["semi_axes_km"]) == [0.41, 0.40, 0.30]
        held = list(a["held_out"])
        assert len(held) == 2 and held == sorted(held) and set(held) <= set(range(5))
        assert np.array_equal(f["mascons/masses"][()], model[1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arcs.h5"]  # no temporary left behind
    # refuses to overwrite without --force
    before = out.read_bytes()
    assert T.main(["--out", str(out), "--arcs", "2", "--held-out", "0"]) == 2
    assert out.read_bytes() == before
    assert T.main(["--out", str(out), "--arcs", "2", "--held-out", "0", "--force"]) == 0
    with h5py.File(out, "r") as f:
        assert sorted(f["arcs"]) == ["0", "1"]


def test_ett_reads_the_arcs(tmp_path):
    """The file loads through ett's trajectory-training reader, states in case order."""
    from ettcli.training.data import load_arcs

    out = tmp_path / "arcs.h5"
    assert T.main(["--out", str(out), "--arcs", "3", "--held-out", "1"]) == 0
    spec = SimpleNamespace(states=None, time="t", time_offset=0.0)
    arcs = load_arcs(out, spec, list(T.STATES), "training")
    assert [a.name for a in arcs] == ["0", "1", "2"]
    with h5py.File(out, "r") as f:
        assert np.array_equal(arcs[2].x[:, 4], f["arcs/2/py"][()])
