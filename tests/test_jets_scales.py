"""The directional engine's coefficients do not depend on the uncertainty, nor on units.

Issue: the directional-jet engine used to scale its lattice by the case's uncertainty; with
one variable at ``std: 1e-5`` and the others without one, its maps were off by 1e4..1e7 of
the largest coefficient. The scales now come from the map (:func:`ettcli.engine.jets.balanced_scales`).

References, each independent of the directional recovery:

* the multivariate engine (the order-k variational equations in all variables at once: no
  directions, no recovery);
* direct heyoka integration of displaced initial states *and parameters* to the event,
  with the ODE written out in this file, not taken from the case parser.

Cases mix states and parameters, up to 6 variables, orders 2 to 6, and a rocket whose
variables span positions in km (~7e3), velocities in km/s, a mass in kg (~1e3), a thrust in
N and the Earth's GM in km^3/s^2 (~4e5): the map's coefficients span ~30 orders of magnitude.
"""

from __future__ import annotations

import copy
import math

import heyoka as hy
import numpy as np
import pytest

from conftest import CASES, harmonic
from ettcli import NumericalError, build_system, load_case
from ettcli.engine import jets as _jets
from ettcli.engine.expansion import expand

ROCKET = {
    "name": "rocket",
    "description": "Thrusting spacecraft leaving a 7000 km orbit; event at r = 7050 km. Mixed units.",
    "state": ["x", "y", "vx", "vy", "m"],  # km, km, km/s, km/s, kg
    "parameters": {"mu": 398600.4418, "T": 500.0, "Isp": 300.0, "g0": 9.80665},  # km^3/s^2, N, s, m/s^2
    "definitions": {"r": "sqrt(x**2 + y**2)", "v": "sqrt(vx**2 + vy**2)"},
    "dynamics": {
        "x": "vx",
        "y": "vy",
        "vx": "-mu*x/r**3 + 0.001*T/m*vx/v",  # N / kg = m/s^2 = 1e-3 km/s^2
        "vy": "-mu*y/r**3 + 0.001*T/m*vy/v",
        "m": "-T/(Isp*g0)",
    },
    "initial_state": {"x": 7000.0, "y": 0.0, "vx": 0.5, "vy": 7.546, "m": 1000.0},
    "event": {"expression": "r - 7050.0", "direction": "increasing", "t_max": 2000.0},
    "expansion": {"variables": ["x", "vy", "m", "T", "mu", "Isp"], "order": 2},
    "outputs": ["x", "y", "vx", "vy", "m", "t"],
}
#: natural deviation sizes of the rocket's variables (the uncertainty a user would state)
ROCKET_SIZES = {"x": 1.0, "y": 1.0, "vx": 1e-3, "vy": 1e-3, "m": 10.0, "T": 5.0, "mu": 4.0, "Isp": 3.0}


def _kepler(**over):
    import yaml

    data = yaml.safe_load((CASES / "kepler_sphere" / "case.yaml").read_text())
    data.pop("settings", None)
    data.update(over)
    return data


def _siren(**over):
    import yaml

    data = yaml.safe_load((CASES / "siren_lander" / "case.yaml").read_text())
    data["networks"]["u"]["weights"] = str(CASES / "siren_lander" / "weights" / "u.h5")
    data.update(over)
    return data


#: (label, case dict): states and parameters mixed, 3 to 6 variables, orders 2 to 6
CASES_UNDER_TEST = [
    # (v is pinned to 0 by the event: its coefficients are rounding noise, so it is not an output)
    ("harmonic-x-v-k-order6", harmonic(expansion={"variables": ["x", "v", "k"], "order": 6}, outputs=["x", "t"])),
    ("kepler-states-mu-order4", _kepler(expansion={"variables": ["x", "y", "vx", "vy", "mu"], "order": 4},
                                        uncertainty=None)),
    ("rocket-6vars-order2", dict(ROCKET)),
    ("rocket-4vars-order4", {**ROCKET, "expansion": {"variables": ["x", "vx", "m", "T"], "order": 4}}),
    ("siren-x-vz-kp-order5", _siren(expansion={"variables": ["x", "vz", "kp"], "order": 5}, uncertainty=None)),
]


def _uncertainty_variants(variables: list[str], seed: int) -> list[dict | None]:
    """No uncertainty; one variable with a tiny std (the issue's reproduction); all variables
    with stds log-uniform over 1e-8..1e2; a random half without one; uniform half-widths."""
    rng = np.random.default_rng(seed)
    out: list[dict | None] = [None, {variables[0]: {"distribution": "normal", "std": 1e-5}}]
    out.append({v: {"distribution": "normal", "std": float(10 ** rng.uniform(-8, 2))} for v in variables})
    keep = rng.permutation(len(variables))[: max(1, len(variables) // 2)]
    out.append({variables[i]: {"distribution": "normal", "std": float(10 ** rng.uniform(-8, 2))} for i in keep})
    out.append({v: {"distribution": "uniform", "half_width": float(10 ** rng.uniform(-8, 2))} for v in variables})
    return out


def _expand(write_case, data, method, uncertainty="keep"):
    data = copy.deepcopy(data)
    if uncertainty != "keep":
        data.pop("uncertainty", None)
        if uncertainty:
            data["uncertainty"] = uncertainty
    if data.get("uncertainty") is None:
        data.pop("uncertainty", None)
    return expand(build_system(load_case(write_case(data))), method=method)


@pytest.mark.parametrize("label,data", CASES_UNDER_TEST, ids=[c[0] for c in CASES_UNDER_TEST])
def test_coefficients_independent_of_uncertainty_and_equal_to_multivariate(write_case, label, data):
    variables = data["expansion"]["variables"]
    reference = _expand(write_case, data, "multivariate", None)
    maps = [_expand(write_case, data, "directional", u) for u in _uncertainty_variants(variables, len(label))]
    for m in maps[1:]:
        # the scales come from the map alone: the same case gives the same bits whatever it says of uncertainty
        assert np.array_equal(m.coefficients, maps[0].coefficients)
    C, R = maps[0].coefficients, reference.coefficients
    rel = np.abs(C - R).max(axis=1) / np.abs(R).max(axis=1)
    # 1e-10 of each output's largest coefficient: what ett promises of every coefficient; the
    # directional recovery measures 1e-15..5e-12 here, the old uncertainty-scaled one 1e4 and more
    assert rel.max() < 1e-10, (label, rel)
    assert maps[0].attrs["recovery_check"] < _jets.RECOVERY_TOLERANCE


def _rocket_direct(variables: list[str], deltas: np.ndarray) -> np.ndarray:
    """Outputs (x, y, vx, vy, m, t) at r = 7050 km for each displaced state/parameter vector.

    The ODE is written here in heyoka, independently of ett's case parser.
    """
    x, y, vx, vy, m = hy.make_vars("x", "y", "vx", "vy", "m")
    mu, T, Isp, g0 = (hy.par[i] for i in range(4))
    r = hy.sqrt(x * x + y * y)
    v = hy.sqrt(vx * vx + vy * vy)
    a = 0.001 * T / m / v
    sys_ = [(x, vx), (y, vy), (vx, -mu * x / r**3 + a * vx), (vy, -mu * y / r**3 + a * vy), (m, -T / (Isp * g0))]
    ev = hy.t_event(x * x + y * y - 7050.0**2, direction=hy.event_direction.positive)
    nominal = dict(ROCKET["initial_state"]) | dict(ROCKET["parameters"])
    ta = hy.taylor_adaptive(sys_, [0.0] * 5, pars=[0.0] * 4, t_events=[ev], tol=1e-16)
    out = []
    for d in deltas:
        vals = dict(nominal)
        for name, dv in zip(variables, d):
            vals[name] += dv
        ta.state[:] = [vals[k] for k in ("x", "y", "vx", "vy", "m")]
        ta.pars[:] = [vals[k] for k in ("mu", "T", "Isp", "g0")]
        ta.time = 0.0
        ta.reset_cooldowns()
        oc = ta.propagate_until(2000.0)[0]
        assert int(oc) == -1
        out.append(list(ta.state) + [ta.time])
    return np.array(out)


def mixed_units_slope(m, reference, variables: list[str], hs) -> tuple[float, list[float]]:
    """The fitted slope of the map ``m``'s error against ``reference(deviations)`` (direct
    integration) over displacements ``h * u * ROCKET_SIZES`` (6 seeded unit directions ``u``),
    each output in units of its spread over the largest displacements (mixed units); and the errors."""
    rng = np.random.default_rng(3)
    u = rng.normal(size=(6, len(variables)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    sizes = np.array([ROCKET_SIZES[v] for v in variables])
    errors, spread = [], None
    for h in hs:
        d = h * u * sizes[None, :]
        ref = reference(d)
        if spread is None:
            spread = np.abs(ref - m.nominal_outputs).max(axis=0)
        errors.append((np.abs(m.evaluate(d) - ref) / spread).max())
    return float(np.polyfit(np.log(hs), np.log(errors), 1)[0]), errors


@pytest.mark.parametrize("variables,order,hs", [
    (["x", "vy", "m", "T", "mu", "Isp"], 2, [8.0, 4.0, 2.0, 1.0]),
    (["x", "vx", "m", "T"], 4, [8.0, 4.0, 2.0, 1.0]),
])
def test_mixed_units_map_error_shrinks_like_h_to_the_k_plus_1(write_case, variables, order, hs):
    """With an uncertainty that names one variable only (the issue's trigger) the map's error
    against direct integration of displaced states and parameters has slope k + 1."""
    data = {**ROCKET, "expansion": {"variables": variables, "order": order},
            "uncertainty": {variables[0]: {"distribution": "normal", "std": 1e-8}}}
    m = _expand(write_case, data, "directional")
    slope, errors = mixed_units_slope(m, lambda d: _rocket_direct(variables, d), variables, hs)
    # the leading neglected term is O(h^(k+1)); the next one bends a 4-point fit by a few tenths
    assert order + 1 - 0.35 <= slope <= order + 1 + 0.6, (slope, errors)
    # and the map is accurate at the smallest displacement: truncation, not rounding, dominates
    assert errors[-1] < 1e-3 if order == 2 else errors[-1] < 1e-6, errors


def test_self_check_refuses_a_badly_scaled_recovery(write_case, monkeypatch):
    """The pre-fix behaviour (one variable at 1e-5, the rest at 1) must now fail loudly (exit 3)."""
    monkeypatch.setattr(_jets, "balanced_scales", lambda pure: np.r_[1e-5, np.ones(pure.shape[1] - 1)])
    with pytest.raises(NumericalError, match="self-check") as err:
        _expand(write_case, _kepler(expansion={"variables": ["x", "y", "vx", "vy"], "order": 4}), "directional")
    assert err.value.exit_code == 3


def _random_pure(rng, n, m, k):
    pure = np.abs(rng.normal(size=(n, m, k))) * 10.0 ** rng.uniform(-3, 3, size=(n, m, k))
    return pure


@pytest.mark.parametrize("seed", range(20))
def test_balanced_scales_balance_every_variable_whatever_the_units(seed):
    """Property: at the scales, no pure term exceeds its row's Ruiz scale, and every variable
    reaches it (linearly, or at its cap) in some row: max_r,j |c_{r,je_i}| s_i^j / rho_r == 1;
    also after measuring variable i in a unit lambda_i smaller (|c_{r, j e_i}| / lambda_i^j) and
    output r in a unit mu_r larger (|c| mu_r), lambda and mu spanning 1e-6..1e6."""
    rng = np.random.default_rng(100 + seed)
    n, m, k = int(rng.integers(1, 6)), int(rng.integers(1, 7)), int(rng.integers(1, 6))
    pure = _random_pure(rng, n, m, k)
    if seed % 2:
        lam, mu = 10.0 ** rng.uniform(-6, 6, size=m), 10.0 ** rng.uniform(-6, 6, size=n)
        pure = pure * mu[:, None, None] / lam[None, :, None] ** np.arange(1, k + 1)[None, None, :]
    s = _jets.balanced_scales(pure)
    assert np.all(np.isfinite(s)) and np.all(s > 0)
    j = np.arange(1, k + 1)
    terms = pure * s[None, :, None] ** j[None, None, :]  # (n, m, k)
    rho, _ = _jets.ruiz(pure[:, :, 0])
    col_peak = (terms / rho[:, None, None]).max(axis=(0, 2))
    np.testing.assert_allclose(col_peak, 1.0, rtol=1e-6)


def test_balanced_scales_without_first_order_effect_and_without_any_effect():
    pure = np.zeros((2, 3, 3))
    pure[:, 0, 0] = [2.0, 0.5]  # variable 0: linear
    pure[0, 1, 1] = 8.0  # variable 1: quadratic only, |c| = 8 -> s = sqrt(rho / 8)
    s = _jets.balanced_scales(pure)  # variable 2: no pure effect at all
    rho, s_lin = _jets.ruiz(pure[:, :, 0])
    assert s[0] == s_lin[0] and rho[0] * s_lin[0] > 0
    np.testing.assert_allclose(pure[:, 0, 0] * s[0] / rho, 1.0, rtol=1e-9)  # both rows equilibrated
    rho0 = rho[0]
    assert s[1] == pytest.approx((rho0 / 8.0) ** 0.5, rel=1e-9)
    assert s[2] == pytest.approx(np.sqrt(s[0] * s[1]), rel=1e-12)  # the others' geometric mean


@pytest.mark.slow
def test_siren_lander3d_six_variables_two_without_uncertainty(write_case):
    """The issue's second reproduction: the 2,500-parameter SIREN lander in six variables, two
    of them without uncertainty (was off by 3.6e-5 of the largest coefficient). About 4 minutes:
    the multivariate reference dominates."""
    import yaml

    data = yaml.safe_load((CASES / "siren_lander3d" / "case.yaml").read_text())
    for net in data["networks"].values():
        net["weights"] = str(CASES / "siren_lander3d" / net["weights"])
    data["expansion"] = {"variables": ["x", "y", "vx", "vy", "m", "kp"], "order": 4}  # states, mass, a gain
    data["uncertainty"] = {v: {"distribution": "normal", "std": 1e-3} for v in ["x", "y", "vx", "vy"]}
    a = _expand(write_case, data, "directional")
    b = _expand(write_case, data, "multivariate")
    rel = np.abs(a.coefficients - b.coefficients).max(axis=1) / np.abs(b.coefficients).max(axis=1)
    assert rel.max() < 1e-10, rel


@pytest.mark.parametrize("m, k", [(2, 3), (3, 4), (4, 5), (8, 3)])
def test_recovery_matrices_invert_every_degree_of_the_lattice(m, k):
    # each degree's matrix is a left inverse of that degree's monomial matrix on the lattice
    # (Householder QR, or LU for the square top degree, then one Newton-Schulz step). The references:
    # the definition, P V = I, and numpy's SVD pseudo-inverse (another algorithm). 1e-10: the
    # engine's bound (these lattices' residuals are 1e-15..1e-13); a wrong-degree or
    # wrong-lattice P is off by O(1)
    from ettcli.algebra.polynomial import basis

    b = basis(m, k)
    dirs = _jets.lattice(m, k)
    mats = _jets.recovery_matrices(m, k)
    for j in range(1, k + 1):
        V = _jets.monomial_matrix(dirs, b.exponents[b.degree_slices[j]])
        assert mats[j].shape == (V.shape[1], V.shape[0])
        assert np.abs(mats[j] @ V - np.eye(V.shape[1])).max() < 1e-10, (m, k, j)
        assert np.allclose(mats[j], np.linalg.pinv(V), rtol=0, atol=1e-9 * np.abs(mats[j]).max())
    assert mats[k].shape[0] == mats[k].shape[1]  # the top degree is the square case


def test_large_lattices_keep_their_recovery_matrices_in_the_integrator_cache(tmp_path):
    # from RECOVERY_CACHE_FROM directions the matrices (a function of m, k alone) are stored in
    # the authenticated integrator cache and a later process loads them: the same bits. Below it
    # nothing is stored. An authentic entry of the wrong shapes (an older layout) is recomputed.
    from ettcli.engine.cache import IntegratorCache, clear_memory

    cache = IntegratorCache(tmp_path / "cache")
    small = _jets.lattice_recovery(4, 3, cache)  # 20 directions
    assert not list((tmp_path / "cache").glob("*.pickle"))
    assert all(np.array_equal(a, b) for a, b in zip(small[1:], _jets.recovery_matrices(4, 3)[1:]))
    m, k = 8, 4  # 330 directions
    assert math.comb(m + k - 1, k) >= _jets.RECOVERY_CACHE_FROM
    built = _jets.lattice_recovery(m, k, cache)
    files = list((tmp_path / "cache").glob("*.pickle"))
    assert len(files) == 1 and f"m{m}-k{k}" in files[0].name
    clear_memory()
    _jets.recovery_matrices.cache_clear()  # as in a new process
    loaded, source = cache.get(files[0].stem, lambda: pytest.fail("not loaded from disk"))
    assert source == "disk"
    clear_memory()
    again = _jets.lattice_recovery(m, k, cache)
    assert len(again) == k + 1 and again[0] is None
    assert all(np.array_equal(a, b) for a, b in zip(again[1:], built[1:]))
    clear_memory()
    cache._store(files[0].stem, cache._secret(), (None, np.zeros((2, 2))))  # authentic, wrong shapes
    fixed = _jets.lattice_recovery(m, k, cache)
    assert all(np.array_equal(a, b) for a, b in zip(fixed[1:], built[1:]))
    clear_memory()


def test_a_rank_deficient_monomial_matrix_is_refused():
    square = np.array([[1.0, 2.0], [2.0, 4.0 + 1e-15]])  # LU succeeds: the condition estimate refuses it
    singular = np.array([[1.0, 2.0], [2.0, 4.0]])  # LU fails
    tall = np.array([[1.0, 2.0], [2.0, 4.0], [3.0, 6.0]])
    for V in (square, singular, tall):
        with pytest.raises(np.linalg.LinAlgError, match="rank deficient"):
            _jets._left_inverse(V)
