"""The binary-asteroid case on its shipped, trained network (the fast tests; the full
training run is marked slow)."""

import importlib.util
import json
import sys

import h5py
import heyoka as hy
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CASES
from ettcli import build_system, expand, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.model.networks import load_weights
from ettcli.cli.app import app

BA = CASES / "binary_asteroid"
runner = CliRunner()
DIST = "1190*sqrt((x-nominal.x)**2 + (y-nominal.y)**2 + (z-nominal.z)**2)"


def _truth():
    spec = importlib.util.spec_from_file_location("ba_truth_t", BA / "truth.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ba_truth_t"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def land():
    system = build_system(load_case(BA / "land.yaml"))
    return system, expand(system)


def test_the_shipped_arcs_are_what_truth_py_generates(tmp_path):
    import subprocess

    out = tmp_path / "arcs.h5"
    subprocess.run([sys.executable, str(BA / "truth.py"), "--out", str(out), "--arcs", "400", "--held-out", "40"],
                   check=True, capture_output=True)
    with h5py.File(out) as a, h5py.File(BA / "data" / "arcs.h5") as b:
        assert sorted(a["arcs"]) == sorted(b["arcs"])
        for name in a["arcs"]:
            for k in a["arcs"][name]:
                # Bit for bit on the machine that generated them; another CPU's JIT code (AVX-512 vs
                # AVX2 vector widths, FMA contraction) rounds differently at the ulp level (5.6e-17
                # measured), which the 20-observation arcs do not amplify beyond ~1e-15. 1e-13 is
                # nine orders below the 1e-4 loss scale the trainer sees, and far below any change
                # of the truth model, seed or sampling (>= 1e-6).
                np.testing.assert_allclose(a["arcs"][name][k][()], b["arcs"][name][k][()], rtol=0, atol=1e-13)
        assert list(a.attrs["held_out"]) == list(b.attrs["held_out"])


def test_the_learned_model_conserves_its_hamiltonian(land):
    system, _ = land
    ta = hy.taylor_adaptive(system.ode, system.x0, compact_mode=True)
    ta.pars[:] = system.par_values[: len(ta.pars)]
    H = hy.cfunc([system.hamiltonian], vars=system.state_vars)
    pars = system.par_values[: H.nparams]
    h0 = H(ta.state, pars=pars)[0]
    ta.propagate_until(2.0)
    # tolerance eps: the Hamiltonian drifts by rounding only (measured ~1e-15 relative)
    assert abs(H(ta.state, pars=pars)[0] - h0) < 1e-13 * abs(h0)


def test_the_learned_model_reproduces_held_out_truth_arcs():
    from ettcli.io.case import training_spec
    from ettcli.training.sensitivities import _Base
    from ettcli.training.data import load_arcs

    case = load_case(BA / "learn.yaml")
    system = build_system(case)
    spec = training_spec(case)
    data = spec.data_model("training")
    arcs = load_arcs(case.resolve(data.file), data, list(case.model.state), "d")
    held = [a for i, a in enumerate(arcs) if i in set(data.held_out)]
    eng = _Base(system, [], np.ones(6), 1e-12, IntegratorCache(enabled=False))
    plain = system.par_values.copy()
    plain[system.par_names.index("s")] = 0.0  # the CR3BP without the network
    errs = {}
    for label, pars in (("learned", system.par_values), ("cr3bp", plain)):
        e = []
        for a in held:
            n = len(a.t) - 1
            xf = eng.predict(pars, np.full(n, a.t[0]), np.repeat(a.x[:1], n, 0), a.t[1:])
            e.append(1190 * np.abs(xf[:, :3] - a.x[1:, :3]).max())  # metres over the 57-minute arc
        errs[label] = np.array(e)
    # stated in learn.yaml: a median of 4 cm and at most 16 cm (the plain CR3BP: 85 cm, 8.8 m)
    assert np.median(errs["learned"]) < 0.06 and errs["learned"].max() < 0.25
    assert np.median(errs["cr3bp"]) > 10 * np.median(errs["learned"])
    # make binary-asteroid's held_out.py (its own heyoka integrator at 1e-14, not the trainer's)
    # gives the same per-arc errors: the two integrations differ by ~1e-9 m over an arc, the
    # errors themselves are >= 1 cm, so 1e-6 m separates a wrong arc or model from rounding
    sys.path.insert(0, str(BA))
    try:
        from held_out import held_out_errors
    finally:
        sys.path.remove(str(BA))
    mine = held_out_errors()
    for label in ("learned", "cr3bp"):
        np.testing.assert_allclose(mine[label], errs[label], rtol=0, atol=1e-6)


def test_ett_quantiles_agree_with_monte_carlo_quantiles_on_independent_samples(tmp_path):
    """The ETT's landing-dispersion quantiles (``propagate``: 200,000 samples of the map, seed 1)
    against a Monte Carlo of the full system on *other* draws (``validate``, seed 2): the two
    agree within the Monte Carlo's sampling error, not by sharing samples."""
    from ettcli.uncertainty.statistics import order_statistic_ranks, quantiles_with_ci

    levels = [0.1, 0.75, 0.9, 0.999]
    ba = tmp_path / "ba.h5"
    r = runner.invoke(app, ["expand", str(BA / "land.yaml"), "-o", str(ba), "-q"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["propagate", str(ba), "--samples", "200000", "--seed", "1", "--json", "-q",
                            "--quantiles", DIST, "--levels", ",".join(map(str, levels))])
    assert r.exit_code == 0, r.output
    ett_q = json.loads(r.stdout)["quantiles"][0]["values"]
    samples = tmp_path / "mc.h5"
    r = runner.invoke(app, ["validate", str(BA / "land.yaml"), str(ba), "-n", "2000", "--seed", "2", "--json", "-q",
                            "--quantiles", DIST, "--levels", ",".join(map(str, levels)), "--save-samples",
                            str(samples)])
    assert r.exit_code == 0, r.output
    q = json.loads(r.stdout)["quantiles"][0]
    with h5py.File(samples) as f:
        outs = [s.decode() if isinstance(s, bytes) else s for s in f["outputs"][()]]
        mc, nom, hit = f["monte_carlo"][()], f["nominal_outputs"][()], f["reached"][()]
    ix = [outs.index(c) for c in "xyz"]
    dist = 1190 * np.linalg.norm(mc[hit][:, ix] - nom[ix], axis=1)
    n = len(dist)
    # validate reports the Monte Carlo's own quantiles and exact 95% intervals of these samples
    vals, cis = quantiles_with_ci(dist, levels)
    np.testing.assert_allclose(q["mc"], vals, rtol=1e-12)
    assert [[None if not np.isfinite(c) else c for c in ci] for ci in cis] == q["mc_ci95"]
    # the independent ETT quantile lies within the Monte Carlo's 99.9% order-statistic interval
    # (four levels at 95% would fail one in five times by chance alone; the map's own error, ~1e-3
    # m here, is far below the Monte Carlo's ~0.05-0.5 m sampling error)
    v = np.sort(dist)
    for lev, e in zip(levels, ett_q):
        lo, hi = order_statistic_ranks(n, lev, alpha=1e-3)
        assert (lo < 1 or v[lo - 1] <= e) and (hi > n or e <= v[hi - 1]), (lev, e, lo, hi, vals)
    # the kind of result the paper reports: metres of dispersion from +-3.5 m
    assert 0.3 < ett_q[0] < 2.0 and 3.0 < ett_q[-1] < 8.0


def test_the_landing_map_converges_with_order_5(land):
    system, m = land
    c = system.case.model
    ev = hy.t_event(system.event, direction=hy.event_direction.negative)
    ta = hy.taylor_adaptive(system.ode, system.x0, t_events=[ev], compact_mode=True)
    rng = np.random.default_rng(4)
    dirs = rng.normal(size=(4, 2))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([0.016, 0.008, 0.004, 0.002])  # 19 m down to 2.4 m (beyond ~30 m descents miss)
    errs = []
    for sc in scales:
        e = 0.0
        for dv in dirs * sc:
            x0 = system.x0.copy()
            x0[:2] += dv
            ta.state[:] = x0
            ta.time = 0.0
            ta.pars[:] = system.par_values[: len(ta.pars)]
            ta.reset_cooldowns()
            assert int(ta.propagate_until(c.event.t_max)[0]) == -1
            e = max(e, np.abs(m.evaluate(dv[None])[0] - np.r_[ta.state, ta.time]).max())
        errs.append(e)
    slope = np.polyfit(np.log(scales), np.log(errs), 1)[0]
    assert 4.6 < slope < 5.7, (slope, errs)


def test_one_adjoint_epoch_on_the_real_data_lowers_the_loss(tmp_path):
    """CI's fast check of the 941-parameter training path (the full run is slow)."""
    r = runner.invoke(app, ["train", str(BA / "learn.yaml"), "-o", str(tmp_path / "n.h5"), "--epochs", "3", "-q",
                            "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["gradient"] == "adjoint" and res["pairs"] == 360 * 19
    log = np.loadtxt(tmp_path / "n.h5.log.csv", delimiter=",", skiprows=1)
    assert log[-1, 1] < log[0, 1]


@pytest.mark.slow
def test_the_full_training_reproduces_the_shipped_weights(tmp_path):
    out = tmp_path / "n_theta.h5"
    r = runner.invoke(app, ["train", str(BA / "learn.yaml"), "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    spec = load_case(BA / "learn.yaml").model.networks["N"]
    # bit for bit on the training machine; on another CPU the JIT's ulp-level rounding differences
    # grow through ~15,000 Adam steps (see the LV training test); 1e-8 still catches any real change
    for (a, b), (c, d) in zip(load_weights(spec, out, "new"), load_weights(spec, BA / "weights" / "n_theta.h5", "old")):
        np.testing.assert_allclose(a, c, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(b, d, rtol=1e-8, atol=1e-10)
