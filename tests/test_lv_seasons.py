"""The two-season Lotka-Volterra problem (cases/lotka_volterra/seasons_{1,2}.yaml): the
nominal's optimality conditions, the ETTs of each season's start against re-solved
boundary-value problems, and the README's LV numbers against the pipeline."""

import re

import heyoka as hy
import numpy as np
import pytest

from conftest import CASES
from ettcli import build_system, expand, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.uncertainty.moments import moments
from ettcli.uncertainty.distributions import input_model
from ettcli.engine.segments import Resolver, TF, solve_tpbvp
from ettcli.uncertainty.trust import trust_estimate

LV = CASES / "lotka_volterra"
README = CASES.parent / "README.md"
D = np.array([0.05, 0.08])  # +50 hares, +80 lynx (thousands)
DAYS = 365.25


@pytest.fixture(scope="module")
def seasons():
    """``{1: (system, ett), 2: (system, ett)}``: the ETTs of the start of seasons 1 and 2."""
    cache = IntegratorCache(enabled=False)
    out = {}
    for k in (1, 2):
        system = build_system(load_case(LV / f"seasons_{k}.yaml"))
        out[k] = (system, expand(system, cache))
    return out


def reference_trajectory(system, unknowns, n_grid=4000):
    """The nominal by one heyoka integrator whose non-terminal switching event flips u in a
    callback (the heyoka tutorial's way; independent of ett's segments), sampled on a grid.
    Returns (grid, states, u on the grid, switch times)."""
    lx0, ly0, tf = unknowns
    pars = system.par_values.copy()
    iu, umax = system.par_names.index("u"), pars[system.par_names.index("umax")]
    x0 = np.array([system.x0[0], system.x0[1], lx0, ly0])
    switches = []

    def cb(ta, d_sgn):
        ta.pars[iu] = 0.0 if ta.pars[iu] == umax else umax
        switches.append(ta.time)
        return True

    ta = hy.taylor_adaptive(system.ode, x0, pars=pars,
                            t_events=[hy.t_event(system.controls["u"].switching, callback=cb)])
    ta.pars[iu] = umax if -lx0 * x0[0] > 0 else 0.0
    grid = np.linspace(0.0, tf, n_grid)
    states = ta.propagate_grid(grid)[-1]
    sw = np.array(switches)
    u = np.where(np.searchsorted(sw, grid) % 2 == (0 if -lx0 * x0[0] > 0 else 1), umax, 0.0)
    return grid, states, u, sw


def test_two_season_nominal_satisfies_pontryagin_and_lands(seasons):
    system, m = seasons[1]
    assert seasons[2][1].attrs["unknowns_nominal"] == m.attrs["unknowns_nominal"]  # one problem, two events
    grid, X, u, sw = reference_trajectory(system, m.attrs["unknowns_nominal"])
    umax = system.par_values[system.par_names.index("umax")]
    # the switches: the same three as ett's segments (both integrate to eps; 1e-9 years allows
    # the event-location and chained-segment round-off over 17 years)
    np.testing.assert_allclose(sw, m.attrs["switch_times"], atol=1e-9)
    assert len(sw) == 3  # natural, hunting, natural, hunting: two seasons
    # the control is bang-bang on the switching function S = -lx x: u = umax exactly where S > 0
    S = -X[:, 2] * X[:, 0]
    away = np.min(np.abs(grid[:, None] - sw[None]), axis=1) > 1e-6  # grid points not at a switch
    assert np.all((S[away] > 0) == (u[away] == umax))
    assert u[0] == 0.0 and u[-1] == umax  # it starts with natural evolution and ends hunting
    # H = lx (x N1 - u x) + ly y N2 - 1: zero at the free final time and (autonomous, continuous
    # at the switches since S = 0 there) all along; 1e-9 is ~1e4 eps of the terms' size (~10)
    iu = system.par_names.index("u")
    cf = hy.cfunc(system.rhs[:2], vars=system.state_vars)
    H = []
    for xi, ui in zip(X[::40], u[::40]):
        p = system.par_values.copy()
        p[iu] = ui
        f = cf(xi, pars=p[: cf.nparams])
        H.append(xi[2] * f[0] + xi[3] * f[1] - 1.0)
    assert np.max(np.abs(H)) < 1e-9, np.max(np.abs(H))
    # lands on the target (47.3, 27.8): the shooting tolerance is 1e-12
    xt, yt = (system.par_values[system.par_names.index(n)] for n in ("xt", "yt"))
    assert abs(X[-1, 0] - xt) < 1e-9 and abs(X[-1, 1] - yt) < 1e-9


@pytest.mark.parametrize("k", [1, 2])
def test_delay_for_50_hares_80_lynx_matches_the_resolved_bvp(seasons, k):
    system, m = seasons[k]
    res = Resolver(system)
    y = res.solve(D)
    it = m.outputs.index("t")
    ett_delay = m.evaluate(D[None])[0, it] - m.nominal_outputs[it]
    ref_delay = res.outputs(D, y)[it] - m.nominal_outputs[it]
    # the order-5 remainder at |d| = 0.094 is ~5e-9 years (the slope test below measures the
    # law); 5e-8 years (1.6 s) is 10x that, and 2e-6 of the delays (0.026 and 0.043 years)
    assert abs(ett_delay - ref_delay) < 5e-8, (ett_delay, ref_delay)
    assert abs(ett_delay) > 0.02  # days, not seconds: the check above is not vacuous


@pytest.mark.parametrize("k", [1, 2])
def test_map_error_against_resolved_bvps_shrinks_like_order_5(seasons, k):
    system, m = seasons[k]
    res = Resolver(system)
    rng = np.random.default_rng(k)
    dirs = rng.normal(size=(3, 2))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scales = np.array([0.4, 0.2, 0.1, 0.05])  # 400 to 50 hares; at 800 the chord re-solve can fail
    errs = []
    for sc in scales:
        e = 0.0
        for dv in dirs * sc:
            e = max(e, np.abs(m.evaluate(dv[None])[0] - res.outputs(dv, res.solve(dv))).max())
        errs.append(e)
    slope = np.polyfit(np.log(scales), np.log(errs), 1)[0]
    assert 4.5 < slope < 5.8, (slope, errs)  # order 4: error ~ |d|^5


def _paragraph(title: str) -> str:
    text = README.read_text()
    start = text.index(title)
    return text[start : text.index("\n#", start + 1)]


def season_numbers(system, m):
    """The README's numbers of one season start, recomputed: nominal date, delay for
    +50/+80 (ETT; re-solved), exact std and skewness of the date."""
    it = m.outputs.index("t")
    model = input_model(m.uncertainty, list(m.variables), "/uncertainty")
    mom = moments(m.coefficients[it : it + 1], m.basis, model, max_moment=3)
    delay = m.evaluate(D[None])[0, it] - m.nominal_outputs[it]
    return {"start": m.nominal_outputs[it], "delay": delay, "std": float(mom["std"][0]),
            "skewness": float(mom["skewness"][0])}


def test_readme_two_season_numbers_are_the_pipelines(seasons):
    par = " ".join(_paragraph("### Lotka-Volterra results").split())
    lx0, ly0, tf = seasons[1][1].attrs["unknowns_nominal"]
    sw = seasons[1][1].attrs["switch_times"]
    for s in [f"{tf:.2f} years", f"{sw[0]:.2f} years", f"{sw[1]:.2f}", f"{sw[2]:.2f}"]:
        assert s in par, s
    assert f"{np.sqrt(6 / 1000):.2f}, sqrt(6/1000)" in par  # the standard error of a sample skewness
    # the problem as the README states it: the target is within 0.1 thousand of the learned model's equilibrium
    system = seasons[1][0]
    val = dict(zip(system.par_names, system.par_values))
    assert f"({val['xt'] * 1000:,.0f} hares, {val['yt'] * 1000:,.0f} lynx), hunting at up to {val['umax']:g} per" in par
    cf = hy.cfunc(system.rhs[:2], vars=system.state_vars)
    p = system.par_values.copy()
    p[system.par_names.index("u")] = 0.0
    rates = cf(np.array([val["xt"], val["yt"], 0.0, 0.0]), pars=p[: cf.nparams]) / np.array([val["xt"], val["yt"]])
    # per-capita rates there: 0 at the equilibrium, up to ~0.003/year from rounding it to
    # 100 animals (the rates reach ~0.5/year on the cycle)
    assert np.all(np.abs(rates) < 0.01), rates
    for k in (1, 2):
        n = season_numbers(*seasons[k])
        system, m = seasons[k]
        it = m.outputs.index("t")
        model = input_model(m.uncertainty, list(m.variables), "/uncertainty")
        trust = trust_estimate(m.coefficients, m.basis, model, np.asarray(moments(m.coefficients, m.basis, model,
                                                                                   max_moment=2)["std"]))
        assert trust["relative_to_std"][it] < 1e-8  # the README: "below 1e-8 of their standard deviations"
        for s in [f"{n['delay']:+.4f} years ({n['delay'] * DAYS:+.1f} days)",
                  f"{n['std']:.4f} years ({n['std'] * DAYS:.1f} days)", f"skewness {n['skewness']:+.3f}"]:
            assert s in par, (k, s)


def test_readme_single_season_numbers_are_the_pipelines():
    par = " ".join(_paragraph("### Lotka-Volterra results").split())
    system = build_system(load_case(LV / "hunt.yaml"))
    m = expand(system)
    tf = m.attrs["unknowns_nominal"][2]
    n = season_numbers(system, m)
    res = Resolver(system)
    it = m.outputs.index("t")
    assert abs(res.outputs(D, res.solve(D))[it] - m.nominal_outputs[it] - n["delay"]) < 5e-8  # "confirms to 5e-8"
    for s in [f"{tf:.3f} years", f"{n['start']:.3f} years", f"{n['delay']:.5f} years ({n['delay'] * DAYS:.1f} days)",
              f"{n['std']:.5f} years ({n['std'] * DAYS:.1f} days)", f"skewness of {n['skewness']:.3f}"]:
        assert s in par, s


def test_report_ks_distance_matches_a_direct_computation():
    """seasons_report's two-sample KS distance against the definition on a grid, and its
    p-value's behaviour (same law: not small; shifted law: tiny)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("seasons_report", LV / "seasons_report.py")
    rep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rep)
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=300), rng.normal(size=400)
    grid = np.sort(np.r_[a, b])
    direct = max(abs((a <= g).mean() - (b <= g).mean()) for g in grid)
    d, p = rep.ks_two_sample(a, b)
    assert d == pytest.approx(direct, abs=1e-15)
    # p-values of equal laws are uniform: over 200 replicate pairs about 5% fall below 0.05
    ps = np.array([rep.ks_two_sample(rng.normal(size=300), rng.normal(size=300))[1] for _ in range(200)])
    assert 0.01 <= np.mean(ps < 0.05) <= 0.11  # binomial(200, 0.05): mean 10, sd 3.1; the
    # asymptotic p-value is slightly conservative at n = 300
    assert rep.ks_two_sample(a, b + 0.5)[1] < 1e-6  # a shift of half a sigma is seen


@pytest.mark.slow
@pytest.mark.parametrize("k", [1, 2])
def test_readme_monte_carlo_numbers_are_the_demos(seasons, k, tmp_path):
    """The Monte Carlo of make demo (1000 re-solved BVPs, the default seed) recomputed: the
    README's z-scores and KS p-values, and the ETT within 3 standard errors of the Monte Carlo."""
    import json

    from ettcli.montecarlo.validate import validate

    system, m = seasons[k]
    c = system.case
    v = validate(system, m, m.uncertainty, "/uncertainty", samples=1000, seed=c.settings.seed, at=[D],
                 samples_out=tmp_path / "s.h5")
    (tmp_path / "v.json").write_text(json.dumps(v))
    from ettcli.io.ettfile import write_ett

    write_ett(m, tmp_path / "e.h5")
    import importlib.util

    spec = importlib.util.spec_from_file_location("seasons_report", LV / "seasons_report.py")
    rep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rep)
    r = rep.season(str(k), str(tmp_path / "e.h5"), str(tmp_path / "v.json"), str(tmp_path / "s.h5"), tmp_path)
    assert abs(r["mean_z"]) < 3 and r["ks_p_value"] > 1e-3
    assert abs(r["delay_ett"] - r["delay_resolved"]) < 5e-8
    par = " ".join(_paragraph("### Lotka-Volterra results").split())
    assert f"z = {r['mean_z']:+.2f}" in par and f"KS p = {r['ks_p_value']:.2f}" in par, (r["mean_z"], r["ks_p_value"])


@pytest.mark.slow
def test_multistart_shooting_finds_no_faster_extremal(seasons):
    """The README's "a multistart of the shooting finds no faster extremal": single shooting
    from 12 costate directions (scaled so that H = 0 at the start) x 3 final-time guesses;
    every converged extremal takes at least the nominal's final time."""
    import logging

    from ettcli.errors import EttError
    from ettcli.engine.segments import switched_system

    system, m = seasons[1]
    tf0 = m.attrs["unknowns_nominal"][2]
    sw = switched_system(system)
    pars = sw.aug.par_values.copy()
    iu = system.par_names.index("u")
    umax = pars[system.par_names.index("umax")]
    cf = hy.cfunc(system.rhs[:2], vars=system.state_vars)
    cache = IntegratorCache(enabled=False)
    found = []
    logging.getLogger("ett").setLevel(logging.ERROR)
    for th in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        for tf in (5.0, 10.0, 15.0):
            x0 = np.array([system.x0[0], system.x0[1], np.cos(th), np.sin(th), 0.0])
            p = system.par_values.copy()
            p[iu] = umax if -x0[2] * x0[0] > 0 else 0.0
            f = cf(x0[:4], pars=p[: cf.nparams])
            h = x0[2] * f[0] + x0[3] * f[1]
            if h <= 0:
                continue  # no positive scaling makes H = 0
            x0[2:4] /= h
            try:
                shot = solve_tpbvp(sw, x0, pars, 0.0, ["lx", "ly", TF], np.array([x0[2], x0[3], tf]), cache,
                                   "directional", 1e-10, 25)
            except EttError:
                continue
            found.append(shot.values[2])
    assert len(found) >= 3  # the check is not vacuous
    assert min(found) > tf0 - 1e-6, sorted(found)


def test_the_two_season_files_are_one_problem():
    """seasons_2.yaml is seasons_1.yaml at the start of season 2 (the 3rd switch): nothing
    else may drift between them."""
    import yaml

    a, b = (yaml.safe_load((LV / f"seasons_{k}.yaml").read_text()) for k in (1, 2))
    assert (a["event"], b["event"]) == ({"switch": "u", "occurrence": 1}, {"switch": "u", "occurrence": 3})
    for d in (a, b):
        for key in ("name", "description", "event"):
            d.pop(key)
    assert a == b
