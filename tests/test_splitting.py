"""Automatic domain splitting (issue 15): accuracy against direct integration, exact moments
of piecewise maps against Gauss quadrature, determinism, the file format's piecewise kind."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from ettcli import build_system, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.errors import FileFormatError
from ettcli.io.ettfile import read_ett, write_ett
from ettcli.engine.expansion import expand
from ettcli.uncertainty.moments import moments
from ettcli.algebra.polynomial import basis
from ettcli.splitting.piecewise import Box, PiecewiseMap, default_k_sigma, piecewise_moments, tail_mass
from ettcli.splitting.split import split_expand

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "pendulum_wide" / "case.yaml"
DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def pendulum():
    """The shipped wide-uncertainty case: its single order-4 map and its split map."""
    case = load_case(CASE)
    system = build_system(case)
    cache = IntegratorCache(enabled=False)
    return case, system, expand(system, cache), split_expand(system, cache)


class Oracle:
    """Direct integration of the pendulum with heyoka (not through ett): the first crossing of
    theta = 0 downwards, ``(omega, t)``. One integrator, reset per point."""

    def __init__(self):
        import heyoka as hy

        th, om = hy.make_vars("theta", "omega")
        ev = hy.t_event(th, direction=hy.event_direction.negative)
        self.ta = hy.taylor_adaptive([(th, om), (om, -hy.sin(th))], [1.4, 0.0], t_events=[ev])

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        out = []
        for th0, om0 in inputs:
            self.ta.time = 0.0
            self.ta.state[:] = [th0, om0]
            res = self.ta.propagate_until(20.0)
            assert int(res[0]) == -1, "the oracle's trajectory must reach the event"
            out.append([self.ta.state[1], self.ta.time])
        return np.array(out)


def _points_in(pm: PiecewiseMap, i: int, n: int, rng) -> np.ndarray:
    """``n`` uniform random latent points of box ``i``'s finite part (within +-K for normals)."""
    b = pm.boxes[i]
    return b.lo + (b.hi - b.lo) * rng.uniform(size=(n, len(b.lo)))


def test_single_map_fails_and_split_map_meets_the_tolerance_in_every_box(pendulum):
    case, system, single, pm = pendulum
    oracle = Oracle()
    rng = np.random.default_rng(7)
    nominal = single.nominal_inputs
    # the outputs' spread by direct integration (400 draws of the case's uncertainty): the
    # reference the issue names for "10% of an output's standard deviation"
    z, d = pm.model().sample(rng, 400)
    truth = oracle(nominal + d)
    std_mc = truth.std(axis=0, ddof=1)
    err_single = np.abs(single.evaluate(d) - truth).max(axis=0)
    assert err_single[1] > 0.10 * std_mc[1], (err_single, std_mc)  # the single map fails over this box
    tol_abs = np.array(pm.attrs["splitting"]["tolerance_absolute"])
    assert pm.attrs["splitting"]["tolerance"] == 0.01 and len(pm.boxes) > 4
    # random points of every box (6 each) against direct integration
    worst = np.zeros(2)
    for i, b in enumerate(pm.boxes):
        zb = _points_in(pm, i, 6, rng)
        db = pm.c + zb @ pm.A.T
        assert np.all(pm.route(zb) == i)  # routing sends a box's points to that box
        err = np.abs(pm.sub_map(i).evaluate(db - (b.nominal_inputs - nominal)) - oracle(nominal + db)).max(axis=0)
        assert np.all(err < tol_abs), (b.label, err, tol_abs)
        worst = np.maximum(worst, err)
    # and the routed map over the whole distribution's sample
    err_split = np.abs(pm.evaluate(d) - truth).max(axis=0)
    assert np.all(err_split < tol_abs), (err_split, tol_abs)
    # the tolerance is relative to the std of the single map's exact moments, which is the
    # measured spread to within 5% here (so "TOL x std" means what it says)
    assert np.allclose(tol_abs / 0.01, std_mc, rtol=0.05)


def test_splitting_is_deterministic(pendulum):
    case, system, _, pm = pendulum
    again = split_expand(system, IntegratorCache(enabled=False))
    assert [b.label for b in again.boxes] == [b.label for b in pm.boxes]
    for a, b in zip(again.boxes, pm.boxes):
        assert np.array_equal(a.lo, b.lo) and np.array_equal(a.hi, b.hi)
        assert np.array_equal(a.coefficients, b.coefficients)


def test_splitting_reports_every_sub_domain_expansion_to_its_progress_bar(pendulum):
    """One bar for the whole split (no other live display inside it), advanced once per box
    expanded: the root, then two per split; its total bounds that count (2 max_boxes - 1)."""
    import contextlib

    case, system, _, pm = pendulum
    calls = []

    class Reporter:
        @contextlib.contextmanager
        def bar(self, text, total):
            calls.append(("bar", text, total))
            yield lambda n=1, info=None: calls.append(("advance", n, info))

        def stage(self, text):  # pragma: no cover - must not be called inside the bar
            raise AssertionError("a stage inside the splitting bar")

    again = split_expand(system, IntegratorCache(enabled=False), progress=Reporter())
    assert [b.label for b in again.boxes] == [b.label for b in pm.boxes]
    assert calls[0] == ("bar", "splitting: sub-domain expansions", 2 * case.settings.splitting.max_boxes - 1)
    bars = [c for c in calls if c[0] == "bar"]
    expanded = sum(c[1] for c in calls if c[0] == "advance")
    assert len(bars) == 1 and expanded == 2 * len(pm.boxes) - 1, calls
    assert calls[-1][2] == f"{len(pm.boxes)} accepted, 0 waiting", calls[-1]


def test_boxes_tile_the_latent_domain(pendulum):
    pm = pendulum[3]
    w = piecewise_moments(pm, 2)["box_weights"]
    assert abs(sum(w) - 1.0) < 1e-13  # probabilities of a partition: 1 up to rounding of ~20 terms
    rng = np.random.default_rng(3)
    z, _ = pm.model().sample(rng, 20000)
    z[:5, 1] = [-40.0, 40.0, 0.0, 6.5, -6.5]  # far tails and box faces route too
    z[5, 0] = 0.8  # the top of the uniform's interval belongs to the top box
    idx = pm.route(z)
    assert np.all(idx >= 0)
    counts = np.bincount(idx, minlength=len(pm.boxes)) / len(z)
    # each box's share against its exact probability: binomial 5-sigma band
    se = np.sqrt(np.array(w) * (1 - np.array(w)) / len(z))
    assert np.all(np.abs(counts - w) < 5 * se + 1e-4)


def test_default_k_sigma_states_a_tail_below_1e_9():
    for q in (1, 2, 6, 20):
        k = default_k_sigma(q)
        assert tail_mass(k, q) <= 1e-10 < tail_mass(k - 0.1, q)
    # one coordinate: P(|z| > K), here by mpmath's quadrature of the density at 30 digits
    import mpmath

    mpmath.mp.dps = 30
    sf = mpmath.quad(lambda x: mpmath.exp(-x * x / 2) / mpmath.sqrt(2 * mpmath.pi), [6.5, mpmath.inf])
    one = float(2 * sf)
    assert abs(tail_mass(6.5, 1) - one) < 1e-12 * one  # erfc is accurate to ~1e-15 relative
    three = float(1 - (1 - 2 * sf) ** 3)
    assert abs(tail_mass(6.5, 3) - three) < 1e-12 * three  # log1p/expm1 keep the small difference exact


# ---------------------------------------------------------------- exact moments vs quadrature
def _synthetic(kinds, A, c, rng, k_sigma=4.0, order=3):
    """A piecewise map with random sub-maps on a fixed box tree over two latent coordinates."""
    nv = A.shape[0]
    lo0 = np.array([-1.0 if k == "uniform" else -k_sigma for k in kinds])
    hi0 = np.array([2.0 if k == "uniform" else k_sigma for k in kinds])
    normal = np.array([k == "normal" for k in kinds])
    # halve coordinate 0, then its low half along coordinate 1: boxes 00, 01 and 1
    mid0 = 0.5 * (lo0[0] + hi0[0])
    mid1 = 0.5 * (lo0[1] + hi0[1])
    spec = [((lo0[0], mid0), (lo0[1], mid1), (True, False), (normal[1], False), "00"),
            ((lo0[0], mid0), (mid1, hi0[1]), (True, False), (False, normal[1]), "01"),
            ((mid0, hi0[0]), (lo0[1], hi0[1]), (False, normal[0]), (normal[1], normal[1]), "1")]
    boxes = []
    nb = basis(nv, order)
    nominal = np.array([0.3, -0.2][:nv])
    for (a0, b0), (a1, b1), (ol0, oh0), (ol1, oh1), lab in spec:
        lo, hi = np.array([a0, a1]), np.array([b0, b1])
        olo = np.array([ol0 and normal[0], ol1 and normal[1]])
        ohi = np.array([oh0 and normal[0], oh1 and normal[1]])
        centre = 0.5 * (lo + hi)
        coeffs = rng.normal(size=(2, nb.n_terms)) / (1.0 + nb.degrees)[None, :]
        boxes.append(Box(lo, hi, len(lab), lab, olo, ohi, nominal + c + A @ centre, coeffs, np.zeros(2)))
    return PiecewiseMap("event", order, ["a", "b"][:nv], ["y1", "y2"], nominal, boxes[0].coefficients[:, 0],
                        ["a", "b"], list(kinds), A, c, k_sigma, boxes)


def _gauss_reference(pm: PiecewiseMap, max_moment: int):
    """Mean and central moments by tensor Gauss-Legendre over each box in latent space: 60 nodes
    per unit-width piece (an open normal end cut 14 sigma out, mass lost < 1e-40), the
    piecewise polynomial evaluated through its sub-maps in the expansion variables."""
    x, w = np.polynomial.legendre.leggauss(60)

    def rule(a, b):
        n = max(1, math.ceil(b - a))
        e = np.linspace(a, b, n + 1)
        h, m = 0.5 * np.diff(e), 0.5 * (e[1:] + e[:-1])
        return (m[:, None] + h[:, None] * x).ravel(), (h[:, None] * w).ravel()

    pts, wts = [], []
    for i, b in enumerate(pm.boxes):
        axes = []
        for v, kind in enumerate(pm.latent_kinds):
            a = b.lo[v] - 14.0 if b.open_lo[v] else b.lo[v]
            c = b.hi[v] + 14.0 if b.open_hi[v] else b.hi[v]
            zz, ww = rule(a, c)
            dens = np.exp(-0.5 * zz * zz) / math.sqrt(2 * math.pi) if kind == "normal" else np.full_like(zz, 1 / 3.0)
            axes.append((zz, ww * dens))
        Z = np.stack(np.meshgrid(axes[0][0], axes[1][0], indexing="ij"), -1).reshape(-1, 2)
        W = np.outer(axes[0][1], axes[1][1]).ravel()
        d = pm.c + Z @ pm.A.T
        pts.append(pm.sub_map(i).evaluate(d - (b.nominal_inputs - pm.nominal_inputs)))
        wts.append(W)
    vals, W = np.vstack(pts), np.concatenate(wts)
    mean = W @ vals / W.sum()
    central = np.array([W @ (vals - mean) ** r / W.sum() for r in range(max_moment + 1)]).T
    return mean, central, W.sum()


@pytest.mark.parametrize("kinds,A", [
    (("uniform", "uniform"), np.diag([0.2, 0.05])),
    (("normal", "normal"), np.diag([0.1, 0.3])),
    (("uniform", "normal"), np.diag([0.5, 0.2])),
    (("normal", "normal"), np.array([[0.2, 0.0], [0.12, 0.05]])),  # correlated: a Cholesky factor
], ids=["uniform", "truncated-normal", "mixed", "correlated-normal"])
def test_exact_moments_equal_gauss_quadrature(kinds, A):
    pm = _synthetic(kinds, A, np.array([0.01, -0.02]), np.random.default_rng(11))
    got = piecewise_moments(pm, max_moment=4)
    mean, central, mass = _gauss_reference(pm, 4)
    assert abs(mass - 1.0) < 1e-13 and abs(sum(got["box_weights"]) - 1.0) < 1e-13
    # 1e-12 relative (the bar); central moments of order r relative to std^r, their
    # natural scale (an odd central moment may be near 0); both sides are sums of <= 1e5
    # terms in double precision, so agreement to ~1e-14 is expected and 1e-12 is tight
    np.testing.assert_allclose(got["mean"], mean, rtol=1e-12, atol=0)
    std = np.sqrt(central[:, 2])
    np.testing.assert_allclose(got["std"], std, rtol=1e-12, atol=0)
    for r in (3, 4):
        assert np.all(np.abs(got["central"][:, r] - central[:, r]) <= 1e-12 * std ** r), r


def test_one_box_equals_the_single_map_moments(pendulum):
    """A piecewise map of one (root) box has the single map's moments (uniform x full normal):
    the box sums reduce to :func:`ettcli.uncertainty.moments.moments`, an independent code path."""
    case, system, single, pm = pendulum
    root = Box(np.array([-0.8, -pm.k_sigma]), np.array([0.8, pm.k_sigma]), 0, "r", np.array([False, True]),
               np.array([False, True]), single.nominal_inputs.copy(), single.coefficients, np.zeros(2))
    one = dataclasses.replace(pm, boxes=[root])
    got = piecewise_moments(one, 4)
    ref = moments(single.coefficients, single.basis, one.model(), max_moment=4)
    np.testing.assert_allclose(got["mean"], ref["mean"], rtol=1e-13)
    np.testing.assert_allclose(got["std"], ref["std"], rtol=1e-12)
    np.testing.assert_allclose(got["central"][:, 3:], ref["central"][:, 3:], rtol=1e-10,
                               atol=1e-12 * ref["std"].max() ** 3)


# ---------------------------------------------------------------- the file format
def test_piecewise_file_round_trip_and_single_map_readers_refuse_it(pendulum, tmp_path):
    case, _, _, pm = pendulum
    p = tmp_path / "split.ett"
    write_ett(pm, p, extra={"case/yaml": case.text})
    import h5py

    with h5py.File(p) as f:
        assert f.attrs["format_version"] == 2 and f.attrs["kind"] == "piecewise"
        assert f["boxes/coefficients"].shape == (len(pm.boxes), 2, 15)
        lo, hi = f["boxes/inputs_low"][()], f["boxes/inputs_high"][()]
    # boxes in the expansion variables: theta's intervals are the latent ones shifted by the
    # nominal 1.4; omega's are 0.1 x the standard-normal ones (inf along an open tail)
    np.testing.assert_allclose(lo[:, 0], 1.4 + np.array([b.lo[0] for b in pm.boxes]), rtol=1e-15)
    assert np.all(np.isinf(hi[:, 1]) == np.array([b.open_hi[1] for b in pm.boxes]))
    back = read_ett(p, piecewise=True)
    d = np.random.default_rng(0).uniform(-0.8, 0.8, (500, 2)) * [1, 0.3]
    assert np.array_equal(back.evaluate(d), pm.evaluate(d))
    assert back.attrs["splitting"]["boxes"] == len(pm.boxes)
    with pytest.raises(FileFormatError, match="piecewise map .* use 'ett propagate'"):
        read_ett(p)
    # a point beyond theta's range is evaluated by the nearest box (extrapolated), never NaN
    far = np.array([[0.9, 0.0], [-0.85, 0.05]])
    idx = pm.route(pm.latent_of(np.clip(far, -0.8, 0.8)))
    expect = pm.evaluate_routed(far, idx)
    assert np.all(np.isfinite(pm.evaluate(far))) and np.array_equal(pm.evaluate(far), expect)


def test_version_1_file_reads_unchanged_with_the_piecewise_reader():
    """The archived v1 file (tests/data/README.md) reads as the same single map either way."""
    a = read_ett(DATA / "ett_format_v1.h5")
    b = read_ett(DATA / "ett_format_v1.h5", piecewise=True)
    assert not getattr(b, "piecewise", False)
    assert np.array_equal(a.coefficients, b.coefficients) and a.variables == b.variables == ["x", "v", "k"]


def test_a_piecewise_file_with_uncentred_uniform_latents_reads_as_it_was_written(tmp_path):
    """tests/data/piecewise_v2_uncentred.h5 was split by ca71b3d, when a uniform latent was the
    deviation itself (theta in [0.001, 1.0], c = 0). Read now, with the uniforms centred, it must
    give the figures that code gave (mean, std: exact sums of the same boxes; the probability:
    the same draws routed to the same boxes) - and not be refused: a review found files whose
    low was under 1% of high refused as 'another uncertainty' (the centring's rounding, 1e-13
    relative to a low of 1e-3, was held to 1e-15)."""
    import json

    from cli_harness import run

    r = run("propagate", DATA / "piecewise_v2_uncentred.h5", "--prob", "t < 2.0", "--samples", 200000, "--json", "-q")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    # ca71b3d's own propagate of this file; 1e-12: the same box integrals summed in the same order
    np.testing.assert_allclose(out["mean"], [-1.6133896345087517, 2.057823328847987], rtol=1e-12)
    np.testing.assert_allclose(out["std"], [0.16705110229862016, 0.22058497625418683], rtol=1e-12)
    assert out["probabilities"][0]["p"] == 0.449605
    # and split again now from the same case: the same boxes, in centred coordinates, the same moments
    r = run("expand", DATA / "pendulum_uniform_0.001_1.yaml", "-o", tmp_path / "new.h5", "-q")
    assert r.exit_code == 0, r.output
    r = run("propagate", tmp_path / "new.h5", "--json", "-q", "--samples", 1000)
    new = json.loads(r.stdout)
    np.testing.assert_allclose(new["mean"], out["mean"], rtol=1e-12)
    np.testing.assert_allclose(new["std"], out["std"], rtol=1e-12)


def test_propagate_on_the_split_map_through_the_cli(pendulum, tmp_path):
    import json

    from cli_harness import run

    case, _, single, pm = pendulum
    p = tmp_path / "split.ett"
    write_ett(pm, p, extra={"case/yaml": case.text})
    r = run("propagate", p, "--json", "--prob", "t > 1.9", "--samples", "200000", "-q")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["piecewise"]["boxes"] == len(pm.boxes) and len(res["trust"]["boxes"]) == len(pm.boxes)
    # the sampled probability of the routed map against the exact box probabilities: P[t > 1.9]
    # from 4e5 oracle-free draws of the routed map agree with the 2e5 in the command (binomial)
    rng = np.random.default_rng(5)
    z, d = pm.model().sample(rng, 400000)
    p_ref = np.mean(pm.evaluate_routed(d, pm.route(z))[:, 1] > 1.9)
    pr = res["probabilities"][0]
    se = math.sqrt(p_ref * (1 - p_ref) * (1 / 200000 + 1 / 400000))
    assert abs(pr["p"] - p_ref) < 5 * se
    # the exact mean of the routed map against the sample mean of those draws (5 standard errors)
    vals = pm.evaluate_routed(d, pm.route(z))
    se_mean = vals.std(axis=0) / math.sqrt(len(vals))
    assert np.all(np.abs(np.array(res["mean"]) - vals.mean(axis=0)) < 5 * se_mean)


def test_validate_on_the_split_and_the_single_map(pendulum, tmp_path):
    """The README's demonstration: against a Monte Carlo of the full system, the single map's
    max error is above the tolerance the split map meets (inside +-K sigma)."""
    import json

    from cli_harness import run

    case, _, single, pm = pendulum
    ps, p1 = tmp_path / "split.ett", tmp_path / "single.ett"
    write_ett(pm, ps, extra={"case/yaml": case.text})
    write_ett(single, p1, extra={"case/yaml": case.text})
    r = run("validate", CASE, ps, "-n", "2000", "--json", "--plots", tmp_path / "plots", "-q",
            "--prob", "omega < nominal.omega", "--save-samples", tmp_path / "s.h5")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    # the Monte Carlo's draws are the single map's (chunk-seeded), not propagate's stream on the
    # same seed: those would be the very samples of the figures validate is compared with
    import h5py

    from ettcli.montecarlo.validate import check_chunking, draw_samples

    with h5py.File(tmp_path / "s.h5") as f:
        dev = f["deviations"][()]
    seed, model = case.settings.seed, pm.model()
    chunk = check_chunking(build_system(case), case.settings.validate_.batch_size, None)
    assert np.array_equal(dev, draw_samples(model, seed, 2000, chunk)[1])
    assert not np.array_equal(dev, model.sample(np.random.default_rng(seed), 2000)[1])
    # the piecewise map's probability from its own draw (independent of the Monte Carlo's): the
    # two agree within 3 combined standard errors
    p = res["probabilities"][0]
    assert p["samples"] == 2000 and p["ett_samples"] == res["ett"]["samples"] >= 200_000
    se = np.hypot(*[np.sqrt(x["p"] * (1 - x["p"]) / n) for x, n in ((p["mc"], p["samples"]),
                                                                      (p["ett"], p["ett_samples"]))])
    assert 0.05 < p["mc"]["p"] < 0.95 and abs(p["mc"]["p"] - p["ett"]["p"]) < 3 * se, (p, se)
    pw = res["piecewise"]
    assert pw["meets_tolerance"] and sum(b["samples"] for b in pw["per_box"]) == res["triggered"] == 2000
    assert (tmp_path / "plots" / "boxes.png").stat().st_size > 10_000
    # the exact moments of the split map against the Monte Carlo: 4 standard errors
    assert all(abs(z) < 4 for z in res["mean_z"])
    r1 = run("validate", CASE, p1, "-n", "2000", "--json", "-q")
    assert r1.exit_code == 0, r1.output
    single_err = json.loads(r1.stdout)["max_abs_error"]
    tol = pw["tolerance_absolute"]
    assert single_err[1] > 10 * tol[1] and max(pw["max_abs_error_within_k_sigma"][1], 0) < tol[1]


def test_absolute_mode_and_k_sigma_settings(tmp_path):
    """``mode: absolute`` takes TOL in the outputs' units; ``k_sigma`` sets the normal domain
    and the stated tail mass (P(|z| > 5) = erfc(5 / sqrt 2) for the one normal input)."""
    import yaml

    c = yaml.safe_load(CASE.read_text())
    c["settings"]["splitting"] = {"tolerance": 5e-3, "mode": "absolute", "k_sigma": 5.0, "max_depth": 10}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(c))
    pm = split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    sp = pm.attrs["splitting"]
    assert sp["tolerance_absolute"] == [5e-3, 5e-3] and sp["mode"] == "absolute"
    assert pm.k_sigma == 5.0 and abs(pm.tail_mass - math.erfc(5 / math.sqrt(2))) < 1e-15
    j = pm.latent_labels.index("omega")  # the latent order follows the uncertainty mapping's
    assert min(b.lo[j] for b in pm.boxes) == -5.0 and max(b.hi[j] for b in pm.boxes) == 5.0
    assert all(np.all(b.estimate <= 5e-3) for b in pm.boxes)


def test_splitting_outputs_setting_refines_for_the_named_outputs_only(tmp_path):
    """``settings.splitting.outputs`` applies the tolerance to those outputs only: every box
    meets it there, the others are carried unchecked (tolerance inf), the split needs fewer
    boxes than for all outputs, and a name that is not an output is refused, by its YAML path."""
    import yaml

    from ettcli.errors import InputError

    c = yaml.safe_load(CASE.read_text())
    outs = c["outputs"]
    c["settings"]["splitting"] = {"tolerance": 5e-3, "mode": "absolute", "k_sigma": 5.0, "max_depth": 10}
    p = tmp_path / "all.yaml"
    p.write_text(yaml.safe_dump(c))
    every = split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    c["settings"]["splitting"]["outputs"] = [outs[0]]
    p = tmp_path / "one.yaml"
    p.write_text(yaml.safe_dump(c))
    one = split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    sp = one.attrs["splitting"]
    assert sp["tolerance_absolute"] == [5e-3, math.inf] and sp["outputs_checked"] == [outs[0]]
    # omega alone needs 4 boxes, omega and t 10 (measured): t's tolerance drove the rest
    assert len(one.boxes) < len(every.boxes)
    assert all(b.estimate[0] <= 5e-3 for b in one.boxes)
    c["settings"]["splitting"]["outputs"] = [outs[0], "nope"]
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(c))
    with pytest.raises(InputError) as e:
        split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    assert "settings.splitting.outputs[1]" in str(e.value.where) + str(e.value) and "nope" in str(e.value)


def test_an_at_point_beyond_a_uniform_inputs_range_is_marked_and_warned(caplog):
    """propagate --at theta=5 on a map split over theta in [-0.8, 0.8] printed the extrapolated
    nearest box's value without a word (found by a review): the point is marked outside the
    domain, with a warning; a point inside is not."""
    import logging

    from ettcli.splitting.commands import _at_results

    pm = _synthetic(["uniform", "normal"], np.eye(2), np.zeros(2), np.random.default_rng(2))
    with caplog.at_level(logging.WARNING, logger="ett"):
        inside, outside = _at_results(pm, [np.array([0.5, 0.0]), np.array([5.0, 0.0])])
    assert not inside["outside_domain"] and outside["outside_domain"]
    assert "outside the range of a" in caplog.text and "a=5" in caplog.text


def test_above_six_latents_every_corner_of_every_box_meets_the_tolerance(tmp_path):
    """Above six latents not every corner is integrated: the face centres and the two extreme
    corners missed this case's worst corners (the five weak parameters enter with alternating
    signs, so the worst corners alternate too): 5 of 62 boxes were 1.03-1.08x over the
    tolerance there, and the stored estimate was below the measured error in 51 (a review).
    The corners where each box map's top-degree part is largest are checked now. Every one of
    the 2^7 corners of every box, by direct integration, within the tolerance and the box's
    stored estimate."""
    import itertools

    import yaml

    from ettcli.montecarlo.simulate import simulate
    from ettcli.model.problem import problem_from_case

    case = {
        "name": "pw7", "state": ["theta", "omega"],
        "parameters": {"w2": 1.0, "a1": 0.0, "a2": 0.0, "a3": 0.0, "a4": 0.0, "a5": 0.0},
        "dynamics": {"theta": "omega", "omega": "-(w2 + a1 - a2 + a3 - a4 + a5)*sin(theta)"},
        "initial_state": {"theta": 1.4, "omega": 0.0},
        "event": {"expression": "theta", "direction": "decreasing", "t_max": 20.0},
        "expansion": {"variables": ["theta", "omega", "a1", "a2", "a3", "a4", "a5"], "order": 4},
        "outputs": ["omega", "t"],
        "uncertainty": {"theta": {"distribution": "uniform", "half_width": 0.7},
                        "omega": {"distribution": "normal", "std": 0.1},
                        **{f"a{i}": {"distribution": "uniform", "half_width": 0.04} for i in range(1, 6)}},
        "settings": {"splitting": {"tolerance": 0.01, "mode": "relative", "max_depth": 16, "max_boxes": 300}},
    }
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(case, sort_keys=False))
    system = build_system(load_case(tmp_path / "c.yaml"))
    pm = split_expand(system, IntegratorCache(enabled=False))
    tol = np.asarray(pm.attrs["splitting"]["tolerance_absolute"], dtype=float)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=7)))
    problem = problem_from_case(system)
    worst = 0.0
    for box in pm.boxes:
        z = box.centre[None, :] + signs * box.half[None, :] * (1 - 1e-12)  # inside the box (finite part)
        d = pm.c[None, :] + z @ pm.A.T
        ref, hit = simulate(system, problem, d, batch=4, threads=1)
        assert hit.all()
        local = d - (box.nominal_inputs - pm.nominal_inputs)[None, :]
        err = np.abs(pm.basis.evaluate(box.coefficients, local) - ref).max(axis=0)
        # the integrations' own error (tolerance eps) and the ulps of the polynomial: 1e-12 of the output
        assert np.all(err <= tol * (1 + 1e-9)), (box.label, err / tol)
        assert np.all(err <= np.asarray(box.estimate) + 1e-12 * np.abs(ref).max(axis=0)), (box.label, err, box.estimate)
        worst = max(worst, float((err / tol).max()))
    assert worst > 0.5  # the check is not vacuous: some corner comes near the tolerance


def test_error_ratio_ignores_unchecked_outputs_whatever_their_estimate():
    """An output outside ``settings.splitting.outputs`` has tolerance inf; its estimate over it
    was inf / inf = NaN when its series diverged on a box, which failed every such box (NaN <= 1
    is false) and split it for that output (argmax picks the NaN): on the drone's gate map the
    crossing time t diverges over the full box while y, z (the only outputs named) converge."""
    from ettcli.splitting.split import error_ratio

    tol = np.array([1e-3, np.inf, 2e-3])
    r = error_ratio(np.array([5e-4, np.inf, 4e-3]), tol)
    assert r.tolist() == [0.5, 0.0, 2.0]
    assert error_ratio(np.array([5e-4, np.nan, 1e-3]), tol).tolist() == [0.5, 0.0, 0.5]
    r = error_ratio(np.array([np.nan, 1.0, 0.0]), tol)  # a checked NaN is never accepted
    assert np.isnan(r[0]) and not np.all(r <= 1.0) and int(np.argmax(r)) == 0


def test_a_diverging_unchecked_output_does_not_drive_the_split(tmp_path, monkeypatch):
    """End to end: with ``outputs: [omega]``, every box's estimate for t set to inf (as a
    diverging series gives) leaves the split as it was (omega alone: 4 boxes, measured);
    before the fix it split every box to max_depth and failed."""
    import yaml

    import ettcli.splitting.split as split_module

    c = yaml.safe_load(CASE.read_text())
    c["settings"]["splitting"] = {"tolerance": 5e-3, "mode": "absolute", "k_sigma": 5.0, "max_depth": 10,
                                  "outputs": [c["outputs"][0]]}
    p = tmp_path / "one.yaml"
    p.write_text(yaml.safe_dump(c))
    system = build_system(load_case(p))
    plain = split_expand(system, IntegratorCache(enabled=False))
    real = split_module.box_error

    def diverging_t(coeffs, b, A, half):
        est, rho, contrib = real(coeffs, b, A, half)
        est = np.array(est, dtype=float)
        est[1] = np.inf
        return est, rho, contrib

    monkeypatch.setattr(split_module, "box_error", diverging_t)
    pm = split_expand(system, IntegratorCache(enabled=False))
    assert [b.label for b in pm.boxes] == [b.label for b in plain.boxes] and len(pm.boxes) == 4
    assert all(math.isinf(b.estimate[1]) for b in pm.boxes)


def test_near_tangency_is_warned_once_for_all_the_boxes(tmp_path, caplog):
    """A state changing at 1e4 per unit time beside the pendulum puts every box's all-state
    cosine near 1e-4 (the near-tangency warning, tests/test_expand_closed_form.py): the whole
    box's expansion warns as a single one does, the other sub-domains' warnings are held and
    stated once, with their count; the split map is the plain pendulum's (w changes nothing)."""
    import yaml

    c = yaml.safe_load(CASE.read_text())
    c["state"] = c["state"] + ["w"]
    c["dynamics"]["w"] = "1e4"
    c["initial_state"]["w"] = 0.0
    p = tmp_path / "fast.yaml"
    p.write_text(yaml.safe_dump(c))
    plain = split_expand(build_system(load_case(CASE)), IntegratorCache(enabled=False))
    with caplog.at_level("WARNING", logger="ett"):
        pm = split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    warned = [m for m in caplog.messages if "nearly tangent" in m]
    children = 2 * (len(pm.boxes) - 1)  # each split expands two boxes
    assert len(pm.boxes) == len(plain.boxes) > 2
    assert len(warned) == 2, warned  # the whole box's, then the summary
    assert f"of the {children} sub-domain expansions" in warned[1] and "once, not per box" in warned[1]


# ---------------------------------------------------------------- a review of the splitting layer
def _split_case(tmp_path, name, **settings):
    import yaml

    c = yaml.safe_load(CASE.read_text())
    for key, value in settings.items():
        if key == "uniform_only":
            c["uncertainty"] = {"theta": c["uncertainty"]["theta"]}
        elif key == "case_outputs":
            c["outputs"] = value
        else:
            c["settings"]["splitting"][key] = value
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def test_a_diverging_box_is_warned_and_named_the_worst(pendulum, caplog):
    """A box whose orders do not decrease made the overall trust of that output inf, which the
    warning (finite values only) skipped, and the table's 'largest trust of a box' named a
    harmless box (a review). Box 0's degree-4 part of t times 1e4: warned, named, 'diverging'."""
    import copy

    from ettcli.cli.report import propagate_table
    from ettcli.splitting.commands import propagate_piecewise

    pm = copy.deepcopy(pendulum[3])
    b = pm.basis
    pm.boxes[0].coefficients[1, b.degree_slices[4]] *= 1e4
    with caplog.at_level("WARNING", logger="ett"):
        r = propagate_piecewise(pm, pm.uncertainty, "u")
    warned = [m for m in caplog.messages if "do not decrease" in m]
    assert len(warned) == 1 and warned[0].startswith("output t:") and f"box {pm.boxes[0].label}" in warned[0], warned
    assert r["trust"]["converging"] == [True, False]
    assert f"largest trust of a box diverging (box {pm.boxes[0].label})" in propagate_table(r, "f.h5")


def test_the_same_uncertainty_in_another_order_is_accepted(pendulum):
    """Latents were compared position by position: the map's uncertainty with its keys swapped
    was refused (a review). Same moments either way; another distribution is still refused."""
    from ettcli.errors import InputError
    from ettcli.splitting.commands import propagate_piecewise
    from ettcli.splitting.piecewise import same_uncertainty

    pm = pendulum[3]
    swapped = dict(reversed(list(pm.uncertainty.items())))
    assert list(swapped) != list(pm.uncertainty)
    same_uncertainty(pm, swapped, "u")
    a, b = propagate_piecewise(pm, pm.uncertainty, "u"), propagate_piecewise(pm, swapped, "u")
    assert a["mean"] == b["mean"] and a["std"] == b["std"]
    other = {k: v.model_copy(update={"std": 0.2}) if k == "omega" else v for k, v in swapped.items()}
    with pytest.raises(InputError):
        same_uncertainty(pm, other, "u")


def test_split_metadata_is_valid_json_and_reads_back_inf(tmp_path):
    """An output the split does not check has tolerance inf, which json.dumps wrote as
    Infinity (not JSON; jq turned it into 1.8e308). Written as null now, read back as inf."""
    import h5py
    import json as _json

    p = _split_case(tmp_path, "one", tolerance=5e-3, mode="absolute", k_sigma=5.0, max_depth=10, outputs=["omega"])
    pm = split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    write_ett(pm, tmp_path / "m.h5")
    with h5py.File(tmp_path / "m.h5") as f:
        raw = f["metadata"].attrs["splitting"]

    def refuse(name):
        raise ValueError(name)

    sp = _json.loads(raw, parse_constant=refuse)
    assert sp["tolerance_absolute"] == [5e-3, None]
    back = read_ett(tmp_path / "m.h5", piecewise=True)
    assert back.attrs["splitting"]["tolerance_absolute"] == [5e-3, math.inf]
    assert back.attrs["splitting"]["seconds_per_box"] == [b.attrs["seconds"] for b in pm.boxes]  # the boxes' order


@pytest.mark.parametrize("value", ["[1, 2]", '{"tolerance_absolute": [1, 2, 3]}', '{"tolerance_absolute": ["a", 1]}',
                                   '{"tolerance_absolute": [0.1]}', '{"tolerance_absolute": [-1, 1]}'])
def test_malformed_split_metadata_is_a_file_format_error(pendulum, tmp_path, value):
    """A list for the object, or tolerances of the wrong count or kind, were internal errors in
    propagate and validate (or broadcast silently): a FileFormatError naming the attribute."""
    import h5py

    write_ett(pendulum[3], tmp_path / "m.h5")
    with h5py.File(tmp_path / "m.h5", "r+") as f:
        f["metadata"].attrs["splitting"] = value
    with pytest.raises(FileFormatError) as e:
        read_ett(tmp_path / "m.h5", piecewise=True)
    assert "splitting" in str(e.value), str(e.value)


def test_a_split_with_no_output_left_to_check_is_refused(tmp_path):
    """settings.splitting.outputs naming only the event's pinned coordinate accepted the root
    box, 'meeting' a tolerance it checked nowhere (a review): an InputError naming the setting."""
    from ettcli.errors import InputError

    p = _split_case(tmp_path, "pinned", case_outputs=["theta", "omega", "t"])
    import yaml

    c = yaml.safe_load(p.read_text())
    c["settings"]["splitting"]["outputs"] = ["theta"]
    p.write_text(yaml.safe_dump(c))
    with pytest.raises(InputError) as e:
        split_expand(build_system(load_case(p)), IntegratorCache(enabled=False))
    assert "settings.splitting.outputs" in str(e.value) and "theta (pinned by the event)" in str(e.value), str(e.value)


def test_uniform_only_split_reports_no_sigma_and_validate_marks_points_outside(tmp_path):
    """With no normal input the reports spoke of '+-1 sigma' and a tail mass (a review); and
    validate's `at` did not mark a point beyond the uniform range as propagate does."""
    from cli_harness import run

    p = _split_case(tmp_path, "uni", uniform_only=True)
    r = run("expand", str(p), "-o", str(tmp_path / "u.h5"), "-q", "--no-cache")
    assert r.exit_code == 0, r.output
    r = run("propagate", str(tmp_path / "u.h5"))
    assert r.exit_code == 0 and "piecewise:" in r.stdout and "sigma" not in r.stdout, r.stdout
    r = run("validate", str(p), str(tmp_path / "u.h5"), "-n", "64", "--at", "theta=0.9", "--json", "--no-cache")
    assert r.exit_code == 0, r.output
    import json as _json

    res = _json.loads(r.stdout)
    assert res["at"][0]["outside_domain"] is True and "outside the range of" in r.stderr
    r = run("validate", str(p), str(tmp_path / "u.h5"), "-n", "64", "--no-cache")
    assert "piecewise map" in r.stdout and "sigma" not in r.stdout, r.stdout
