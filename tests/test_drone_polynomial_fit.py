"""cases/drone_racing/polynomial_fit.py (the README's statement that no order-4 polynomial
represents the gate crossing over the ETT box) on synthetic samples whose answer is known: an
output that is a cubic polynomial of the start (every fit of order >= 3 reproduces it on the
held-out flights) and one that is a cubic plus independent noise (no fit can explain the noise:
the held-out residual is the noise's std)."""

import importlib.util

import h5py
import numpy as np
import pytest

from conftest import CASES

SPEC = importlib.util.spec_from_file_location("polynomial_fit", CASES / "drone_racing" / "polynomial_fit.py")
pf = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(pf)

BOX = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
NOISE = 2e-3


def _cubic(d):
    s = d / BOX
    return 0.01 * s[:, 0] - 0.02 * s[:, 1] * s[:, 3] + 0.005 * s[:, 2] ** 3 + 0.003 * s[:, 4] * s[:, 5] * s[:, 0]


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    rng = np.random.default_rng(5)
    n = 4000
    d = rng.uniform(-1, 1, (n, 6)) * BOX
    y = _cubic(d)
    z = _cubic(d[:, ::-1]) + rng.normal(0, NOISE, n)
    mc = np.column_stack([y, z])
    reached = np.ones(n, dtype=bool)
    reached[:7] = False  # misses are left out of every figure
    path = tmp_path_factory.mktemp("fit") / "samples.h5"
    with h5py.File(path, "w") as f:
        f["deviations"] = d
        f["monte_carlo"] = np.where(reached[:, None], mc, np.nan)
        f["ett"] = mc + 0.01  # a map off by exactly 1 cm everywhere
        f["reached"] = reached
        f["outputs"] = np.array([b"y", b"z"])
        f["variables"] = np.array([b"x", b"y", b"z", b"vx", b"vy", b"vz"])
    return path, d[reached], mc[reached]


def test_fits_reproduce_a_polynomial_and_leave_noise_unexplained(samples):
    path, d, mc = samples
    rep = pf.report(pf.read_samples(path), [2, 3, 4], [0.02, 0.005], fit_fraction=0.7)
    assert rep["missed"] == 7 and rep["fitted_on"] + rep["scored_on"] == len(d)
    assert rep["terms"] == {"2": 28, "3": 84, "4": 210}  # C(6 + k, k)
    y, z = rep["outputs"]
    # the cubic: represented exactly from order 3 on (to rounding of a least-squares solve on
    # ~3,000 rows: 1e-12 of the output's std), not by order 2 (its cubic terms are 30% of the spread)
    assert y["fit_rms_residual"]["2"] > 0.1 * y["std"]
    for k in ("3", "4"):
        assert y["fit_rms_residual"][k] < 1e-12 * y["std"], (k, y)
    # the noise: no polynomial explains it. The held-out residual is the noise's std times
    # sqrt(1 + p/(n - p)) for p terms fitted on n flights (1.04 at order 4, 2,795 flights), with a
    # relative sampling error of 1/sqrt(2 * 1,198) = 2%: within [0.94, 1.12] of NOISE by 3 sigma
    for k in ("3", "4"):
        assert 0.94 * NOISE < z["fit_rms_residual"][k] < 1.12 * NOISE, (k, z)
    # the map's error, exactly its 1 cm offset (to rounding)
    assert y["ett_rms_error"] == pytest.approx(0.01, rel=1e-12)
    held = slice(rep["fitted_on"], None)
    dist = np.hypot(mc[held, 0], mc[held, 1])
    for p, lev in zip(rep["distance"], (0.02, 0.005)):
        assert p["level"] == lev
        assert p["monte_carlo"] == np.mean(dist < lev)
        assert p["ett"] == np.mean(np.hypot(mc[held, 0] + 0.01, mc[held, 1] + 0.01) < lev)


def test_fits_are_scored_on_flights_they_were_not_fitted_to(samples):
    """With 210 terms fitted to 596 flights, the residual on the fitted flights would be the
    noise's std times sqrt(1 - p/n) = 0.80; on held-out flights it is above the noise's std
    (1.25-1.40 over eight seeds, measured): a fit scored on its own flights would pass the
    bound above for no reason."""
    path, _, _ = samples
    z = pf.report(pf.read_samples(path), [4], [], fit_fraction=0.15)["outputs"][1]
    assert z["fit_rms_residual"]["4"] > 1.1 * NOISE, z


def test_fit_refuses_an_order_with_more_terms_than_flights(samples):
    path, _, _ = samples
    s = pf.read_samples(path)
    s = {**s, "deviations": s["deviations"][:100], "monte_carlo": s["monte_carlo"][:100], "ett": s["ett"][:100]}
    with pytest.raises(SystemExit, match="order 4: 210 terms, more than the 70 flights"):
        pf.report(s, [4], [0.1])
