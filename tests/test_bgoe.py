"""BGOE (ettcli.generators.bgoe) on a small rotating two-mascon problem: Pontryagin's conditions along
the generated arcs, the pointwise minimum of H, forward replay to the target, and the HDF5
file (chunked, seeded, with provenance)."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from ettcli.generators.bgoe import BgoeSpec, build_problem, final_conditions, generate, integrate_arcs
from ettcli.io.case import load_case

CASE = """name: bgoe_toy
state: [x, y, z, vx, vy, vz, m]
parameters: {w: 0.5, Tmax: 1.0, c: 2.0, u: 0.0, ix: 0.0, iy: 0.0, iz: 1.0}
gravity: {kind: mascons, file: m.csv, position: [x, y, z], acceleration: [gx, gy, gz]}
dynamics:
  x: vx
  y: vy
  z: vz
  vx: gx + 2*w*vy + w**2*x + Tmax*u*ix/m
  vy: gy - 2*w*vx + w**2*y + Tmax*u*iy/m
  vz: gz + Tmax*u*iz/m
  m: -Tmax*u/c
initial_state: {x: 0.0, y: 0.0, z: 1.2, vx: 0.0, vy: 0.0, vz: 0.0, m: 1.0}
event: {time: 1.0}
expansion: {variables: [x], order: 1}
"""
TARGET = dict(x=0.1, y=-0.2, z=1.2, vx=0.0, vy=0.0, vz=-0.05)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    d = tmp_path_factory.mktemp("bgoe")
    (d / "case.yaml").write_text(CASE)
    (d / "m.csv").write_text("x,y,z,GM\n0.3,0,0,0.5\n-0.3,0.1,0,0.4\n")
    case = load_case(d / "case.yaml")
    spec = BgoeSpec(throttle="u", direction=["ix", "iy", "iz"], mass="m", mass_flow="Tmax/c", target=TARGET,
                    final_mass=(0.5, 1.0), duration=1.5, epsilon=0.1, points_per_arc=25, arcs=10,
                    region="x**2 + y**2 + z**2 - 0.6**2", seed=3)
    return case, spec, build_problem(case, spec)


def _arcs(toy, n=8):
    """n arcs, each cut (NaN) after its first point outside the region of interest, as the
    generator cuts them (an arc may pass near a mascon, where nothing is claimed)."""
    case, spec, prob = toy
    Yf = final_conditions(prob, np.random.default_rng(11), n)
    assert np.all(np.isfinite(Yf))
    t, Y = integrate_arcs(prob, Yf)
    region = prob.evaluate(Y.reshape(-1, 2 * prob.n))[:, 1].reshape(Y.shape[:2])
    outside = np.cumsum(~(region > 0), axis=1) > 0
    Y[outside] = np.nan
    assert (~outside).sum() > 0.8 * outside.size
    return prob, t, Y


def _one_arc_at_a_time(prob, Yf):
    """The reference: each arc alone in heyoka's scalar integrator (no batch lanes), its grid by
    heyoka's ``propagate_grid``, the region as a terminal event - independent of the batch
    integrator and of the generator's stepping loop."""
    import heyoka as hy

    spec = prob.spec
    kw = {}
    if prob.region is not None:
        kw["t_events"] = [hy.t_event(prob.region, direction=hy.event_direction.positive)]
    ta = hy.taylor_adaptive(prob.ode, np.zeros(2 * prob.n), compact_mode=True, **kw)
    ta.pars[:] = prob.par_values[:len(ta.pars)]
    grid = np.linspace(0.0, -spec.duration, spec.points_per_arc)
    out = np.full((len(Yf), len(grid), 2 * prob.n), np.nan)
    for a, y in enumerate(Yf):
        ta.time = 0.0
        ta.state[:] = y
        if ta.with_events:
            ta.reset_cooldowns()
        res = ta.propagate_grid(grid)
        vals = res[-1] if isinstance(res, tuple) else res
        out[a, :len(vals)] = vals
    return grid, out


@pytest.mark.parametrize("region", ["z - 0.7", None], ids=["region", "no-region"])
def test_refilled_lanes_match_fixed_batches_and_do_not_depend_on_their_partners(toy, region):
    """integrate_arcs refills a lane as soon as its arc ends. Against each arc integrated alone
    (heyoka's scalar integrator and grid loop): the same arcs end after the same grid point
    (the region's terminal event: z > 0.7 ends 4 of the 11 arcs early), and every value agrees
    to 1e-12 of its state's scale (the same Taylor method at machine epsilon: measured 1.3e-16,
    SIMD lanes against scalar code). In reverse order - other arcs in each batch and on each
    lane, other refill times - every arc is the same bit for bit: a lane's arithmetic is its
    own. 11 arcs over batches of 4. Without a region (no event) the dense output must still be
    there. (heyoka's batch propagate_grid is no reference here: with a terminal event it cut
    arcs 0 and 1 of this draw at grid points 7 and 4, well inside the region.)"""
    case, spec, _ = toy
    spec = spec.model_copy(update={"region": region})
    prob = build_problem(case, spec)
    Yf = final_conditions(prob, np.random.default_rng(5), 11)
    assert np.all(np.isfinite(Yf))
    t, Y = integrate_arcs(prob, Yf)
    t0, Y0 = _one_arc_at_a_time(prob, Yf)
    np.testing.assert_array_equal(t, t0)
    ended = np.isnan(Y0[:, -1, 0])
    if region is None:
        assert not ended.any() and np.all(np.isfinite(Y))
    else:
        assert 0 < ended.sum() < len(Yf), "the check needs arcs that leave the region and arcs that do not"
        # each ended arc stops where it leaves the region: integrated on without the region, its
        # last kept grid point is inside and the next one outside (the event's direction checked
        # without heyoka's event machinery)
        _, Yfree = _one_arc_at_a_time(build_problem(case, spec.model_copy(update={"region": None})), Yf)
        z = Yfree[:, :, prob.state_names.index("z")] - 0.7
        kept = (~np.isnan(Y[:, :, 0])).sum(axis=1)
        for a in np.flatnonzero(kept < len(t)):
            assert np.all(z[a, :kept[a]] > 0) and z[a, kept[a]] <= 0, (a, kept[a], z[a])
    np.testing.assert_array_equal(np.isnan(Y), np.isnan(Y0))
    scale = np.nanmax(np.abs(Y0), axis=(0, 1))
    err = np.nanmax(np.abs(Y - Y0), axis=(0, 1)) / scale
    assert err.max() <= 1e-12, err
    _, Yr = integrate_arcs(prob, Yf[::-1])
    np.testing.assert_array_equal(Yr[::-1], Y)


def test_scalar_and_batch_generation_write_the_same_pairs(toy, tmp_path):
    """``batch: 1`` (one arc at a time in heyoka's scalar integrator) and ``batch: 4`` (SIMD
    lanes, refilled) write the same arcs and pairs: equal counts and arc ids, values to 1e-12 of
    each column's scale (measured 1e-16: the same Taylor steps, SIMD against scalar code)."""
    case, spec, _ = toy
    spec = spec.model_copy(update={"arcs": 9, "region": "z - 0.7"})
    generate(case, spec.model_copy(update={"batch": 1}), tmp_path / "one.h5", chunk_arcs=4)
    generate(case, spec.model_copy(update={"batch": 4}), tmp_path / "four.h5", chunk_arcs=4)
    with h5py.File(tmp_path / "one.h5") as f1, h5py.File(tmp_path / "four.h5") as f4:
        np.testing.assert_array_equal(f1["arc"][:], f4["arc"][:])
        assert len(np.unique(f1["arc"][:])) == 9 and len(f1["arc"]) < 9 * spec.points_per_arc  # some arcs cut
        for name in ("inputs", "outputs", "costates", "t"):
            a, b = f1[name][:], f4[name][:]
            scale = np.abs(a).max(axis=0)
            assert np.all(np.abs(a - b).max(axis=0) <= 1e-12 * scale), name


def test_an_arc_that_fails_keeps_the_points_it_passed(toy, tmp_path):
    """A target 0.02 from a mascon, no region: most arcs, integrated backwards, fall into the
    mascon and heyoka stops them (err_nf_state). Such an arc was written with no pair at all (a
    file of 0 pairs from 40 arcs, exit 0); it now keeps the grid points before its failure, the
    same in the scalar and the batch integrator, every one finite."""
    case, spec, _ = toy
    target = dict(x=0.3, y=0.0, z=0.02, vx=0.0, vy=0.0, vz=0.0)
    spec = spec.model_copy(update={"arcs": 12, "region": None, "target": target, "duration": 5.0,
                                   "points_per_arc": 50})
    files = {}
    for batch in (1, 4):
        files[batch] = tmp_path / f"b{batch}.h5"
        summary = generate(case, spec.model_copy(update={"batch": batch}), files[batch], chunk_arcs=4)
        assert summary["arcs"] == 12 and summary["pairs"] >= 12
    with h5py.File(files[1]) as f1, h5py.File(files[4]) as f4:
        arc = f1["arc"][:]
        np.testing.assert_array_equal(arc, f4["arc"][:])
        assert sorted(np.unique(arc)) == list(range(12))  # every arc has its pairs
        per_arc = np.bincount(arc)
        assert (per_arc < spec.points_per_arc).sum() >= 6  # most arcs ended early, in the mascon
        for name in ("inputs", "outputs", "costates", "t"):
            a, b = f1[name][:], f4[name][:]
            assert np.all(np.isfinite(a)) and np.all(np.isfinite(b)), name
            scale = np.abs(a).max(axis=0)
            # the same Taylor steps up to the failure (SIMD against scalar code); near the mascon
            # the state is large and the rounding with it, hence 1e-9 of each column's scale
            assert np.all(np.abs(a - b).max(axis=0) <= 1e-9 * scale), name


def test_hamiltonian_zero_at_tf_and_constant(toy):
    """H(tf) = 0 (solved by bisection to the last bit: 1e-14 of the largest term q) and H
    constant along each backward arc (an autonomous Hamiltonian system: a wrong costate
    equation would make it drift; 1e-12 allows the integrator's eps-tolerance error over the
    arc). lambda_m(tf) = 0 and the final state is the target exactly."""
    prob, t, Y = _arcs(toy)
    H = prob.evaluate(np.nan_to_num(Y.reshape(-1, 2 * prob.n)))[:, 0].reshape(Y.shape[:2])
    H[np.isnan(Y[:, :, 0])] = np.nan
    q = 0.5  # Tmax / c, the scale of H's running-cost term
    assert np.all(np.abs(H[:, 0]) < 1e-14 * q * 10)
    assert np.nanmax(np.abs(H - H[:, :1])) < 1e-12  # measured: ~4e-15
    n = prob.n
    assert np.all(Y[:, 0, n + prob.state_names.index("m")] == 0.0)
    for k, s in enumerate(prob.state_names):
        if s != "m":
            assert np.all(Y[:, 0, k] == TARGET[s])
    # the arcs are not trivial: the throttle varies and the state moves
    u = prob.evaluate(np.nan_to_num(Y.reshape(-1, 2 * n)))[:, 2][~np.isnan(Y.reshape(-1, 2 * n)[:, 0])]
    assert np.ptp(u) > 0.1 and np.nanmax(Y[:, :, 2]) - np.nanmin(Y[:, :, 2]) > 0.05


def test_control_minimises_the_hamiltonian(toy):
    """At 200 points of the arcs H(x, lambda; u*, i*) <= H(x, lambda; u, i) for 200 random
    throttles in (0, 1) and unit directions each (up to rounding, 1e-13), and u* zeroes
    dH/du (the barrier's minimiser is unique: H is strictly convex in u)."""
    import heyoka as hy

    prob, t, Y = _arcs(toy)
    case, spec, _ = toy
    pn = list(case.model.parameters)
    cf = hy.cfunc([prob.h_free], vars=[v for v, _ in prob.ode], compact_mode=True)
    Z = Y.reshape(-1, 2 * prob.n)
    Z = Z[~np.isnan(Z[:, 0])][:200]
    ctrl = prob.evaluate(Z)[:, 2:]
    rng = np.random.default_rng(4)

    def H(u, i):
        P = np.repeat(prob.par_values[:, None], len(Z), 1)
        P[pn.index("u")] = u
        P[[pn.index(d) for d in ("ix", "iy", "iz")]] = i.T
        return cf(np.ascontiguousarray(Z.T), pars=P[:cf.nparams])[0]

    h_star = H(ctrl[:, 0], ctrl[:, 1:])
    for _ in range(200):
        i = rng.normal(size=(len(Z), 3))
        i /= np.linalg.norm(i, axis=1, keepdims=True)
        assert np.all(h_star <= H(rng.uniform(1e-6, 1 - 1e-6, len(Z)), i) + 1e-13)
    du = 1e-6
    dH = (H(ctrl[:, 0] + du, ctrl[:, 1:]) - H(ctrl[:, 0] - du, ctrl[:, 1:])) / (2 * du)
    assert np.all(np.abs(dH) < 1e-7)  # FD truncation ~ du^2 |H'''| ~ 1e-10 here, rounding eps/du ~ 1e-10


def test_forward_replay_reaches_the_target(toy):
    """An arc's earliest state and costate integrated forward under the optimal control over
    the same duration land on the target: measured error ~1e-14; the stated bound is 1e-10
    (position and velocity, units of the problem), the integrator's eps tolerance amplified
    by the arc's sensitivity."""
    import heyoka as hy

    prob, t, Y = _arcs(toy, 4)
    ta = hy.taylor_adaptive(prob.ode, Y[0, 0], compact_mode=True)
    ta.pars[:] = prob.par_values[:len(ta.pars)]
    for a in range(len(Y)):
        last = int(np.sum(~np.isnan(Y[a, :, 0]))) - 1  # the earliest point kept
        assert last >= 5
        ta.time = t[last]
        ta.state[:] = Y[a, last]
        ta.propagate_until(0.0)
        x = ta.state[:prob.n]
        for k, s in enumerate(prob.state_names):
            want = Y[a, 0, k]
            assert abs(x[k] - want) < 1e-10, (s, x[k], want)


def test_generated_file_chunked_seeded_with_provenance(toy, tmp_path):
    """generate() writes every pair of the kept arcs; the data do not depend on the chunk size
    (chunks of 3 arcs = one chunk of 10, to 1e-13: heyoka's batch lanes carry different
    companion arcs, which moves the last bits), the seed reproduces them, every input lies in
    the region of interest, and the attributes record the spec, the seed and the homotopy."""
    case, spec, _ = toy
    a = generate(case, spec, tmp_path / "a.h5", chunk_arcs=3)
    b = generate(case, spec, tmp_path / "b.h5", chunk_arcs=10)
    assert a["arcs"] == 10 and a["pairs"] == b["pairs"] > 0
    with h5py.File(tmp_path / "a.h5") as fa, h5py.File(tmp_path / "b.h5") as fb:
        np.testing.assert_allclose(fa["inputs"][:], fb["inputs"][:], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fa["outputs"][:], fb["outputs"][:], rtol=1e-13, atol=1e-13)
        X = fa["inputs"][:]
        assert X.shape == (a["pairs"], 7) and fa["outputs"].shape == (a["pairs"], 4)
        assert fa["inputs"].chunks is not None
        assert np.all(np.sum(X[:, :3] ** 2, axis=1) > 0.36)
        assert np.all((fa["outputs"][:, 0] > 0) & (fa["outputs"][:, 0] < 1))
        np.testing.assert_allclose(np.linalg.norm(fa["outputs"][:, 1:], axis=1), 1.0, rtol=1e-15)
        assert json.loads(fa.attrs["spec"])["seed"] == 3 and fa.attrs["case_sha256"] == case.sha256
        assert "log-barrier" in fa.attrs["homotopy"]


def test_generated_file_is_the_same_for_any_thread_count_and_window(toy, tmp_path):
    """The executor runs chunks of draws on threads, a window of them at a time: one thread with
    a window of one chunk, and two threads with one window of every chunk, write the same datasets bit for bit
    (a chunk's result depends on its index alone), and the arcs are the first ``arcs`` draws
    with a root of H(tf) = 0, numbered 0..arcs-1 in draw order."""
    from ettcli.montecarlo.executor import LocalExecutor

    case, spec, _ = toy
    spec = spec.model_copy(update={"arcs": 9})
    with LocalExecutor(threads=1) as one, LocalExecutor(threads=2) as two:
        a = generate(case, spec, tmp_path / "a.h5", chunk_arcs=2, executor=one, window_chunks=1)
        b = generate(case, spec, tmp_path / "b.h5", chunk_arcs=2, executor=two, window_chunks=8)
    assert a["arcs"] == b["arcs"] == 9 and a["pairs"] == b["pairs"] and a["rejected"] == b["rejected"]
    assert b["executor"] == "2 local thread(s)"
    with h5py.File(tmp_path / "a.h5") as fa, h5py.File(tmp_path / "b.h5") as fb:
        for name in ("inputs", "outputs", "costates", "arc", "t"):
            assert np.array_equal(fa[name][:], fb[name][:]), name
        assert list(np.unique(fa["arc"][:])) == list(range(9)) and np.all(np.diff(fa["arc"][:]) >= 0)
        # every arc's first pair is its final time's state: the target
        first = np.r_[0, np.flatnonzero(np.diff(fa["arc"][:])) + 1]
        np.testing.assert_allclose(fa["inputs"][first, :6], [[TARGET[k] for k in ("x", "y", "z", "vx", "vy", "vz")]]
                                   * len(first), rtol=0, atol=0)


def test_generate_reports_every_kept_arc_to_its_progress_bar(toy, tmp_path):
    """The progress bar's advances add up to the arcs written, one chunk at a time (chunks of 2
    arcs: 5 advances for 9 arcs), under the label "BGOE arcs" and its total."""
    import contextlib

    from ettcli.montecarlo.executor import LocalExecutor

    calls = []

    class Reporter:
        @contextlib.contextmanager
        def bar(self, text, total):
            calls.append(("bar", text, total))
            yield lambda n=1, info=None: calls.append(("advance", n))

    case, spec, _ = toy
    spec = spec.model_copy(update={"arcs": 9})
    with LocalExecutor(threads=1) as one:
        r = generate(case, spec, tmp_path / "p.h5", chunk_arcs=2, executor=one, window_chunks=1, progress=Reporter())
    assert calls[0] == ("bar", "BGOE arcs", 9)
    steps = [c[1] for c in calls[1:]]
    assert sum(steps) == r["arcs"] == 9 and steps == [2, 2, 2, 2, 1], steps


def _train_case(tmp_path, generator_edit=None):
    """The toy problem as a cloning case whose training data come from the BGOE generator."""
    import yaml

    c = yaml.safe_load(CASE)
    (tmp_path / "m.csv").write_text("x,y,z,GM\n0.3,0,0,0.5\n-0.3,0.1,0,0.4\n")
    gen = {"kind": "bgoe", "throttle": "u", "direction": ["ix", "iy", "iz"], "mass": "m", "mass_flow": "Tmax/c",
           "target": TARGET, "final_mass": [0.5, 1.0], "duration": 1.5, "points_per_arc": 25, "arcs": 8,
           "region": "x**2 + y**2 + z**2 - 0.6**2", "seed": 3}
    if generator_edit:
        generator_edit(gen)
    c["networks"] = {"K": {"inputs": list(c["state"]), "hidden": [8], "outputs": 4, "activation": "sin",
                           "omega0": 1.0, "input_bounds": [[-2, 2]] * 6 + [[0.4, 2.0]], "weights": "K.h5"}}
    c["training"] = {"mode": "cloning", "data": {"file": "pairs.h5", "generator": gen}, "epochs": 2,
                     "batch_size": 32}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def test_ett_train_generates_the_pairs_from_the_case(tmp_path):
    """`ett train` on a case whose training.data names the BGOE generator writes the pairs file
    first (8 arcs), trains on it, and reuses the file on a second run with the same spec."""
    from cli_harness import run

    p = _train_case(tmp_path)
    r = run("train", p, "-q")
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "pairs.h5") as f:
        assert f.attrs["generator"] == "bgoe" and f["inputs"].shape[1] == 7 and len(set(f["arc"][:])) == 8
        stamp = f.attrs["case_sha256"]
    assert (tmp_path / "K.h5").exists()
    r = run("train", p, "-q", "--force")
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "pairs.h5") as f:
        assert f.attrs["case_sha256"] == stamp


def test_ett_generate_runs_the_bgoe_generator_too(tmp_path):
    """`ett generate` makes the cloning file of either generator kind: here BGOE, with -n
    overriding the arcs and --seed the seed; the file equals the one the Python API writes
    with the same overrides (the CLI adds nothing), and the summary counts the pairs."""
    from cli_harness import run

    p = _train_case(tmp_path)
    r = run("generate", p, "-o", tmp_path / "cli.h5", "-n", 3, "--seed", 5, "--json", "-q", "--threads", 2)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["kind"] == "bgoe" and summary["arcs"] == 3 and summary["executor"] == "2 local thread(s)"
    from ettcli.generators.bgoe import BgoeSpec, generate
    from ettcli.io.config import validate_model

    case = load_case(p)
    spec = validate_model(BgoeSpec, case.model.training["data"]["generator"], "g").model_copy(
        update={"arcs": 3, "seed": 5})
    generate(case, spec, tmp_path / "api.h5")
    with h5py.File(tmp_path / "cli.h5") as a, h5py.File(tmp_path / "api.h5") as b:
        assert summary["pairs"] == len(a["inputs"]) > 0
        np.testing.assert_array_equal(a["inputs"][:], b["inputs"][:])
        np.testing.assert_array_equal(a["outputs"][:], b["outputs"][:])
        assert a.attrs["spec"] == b.attrs["spec"] and json.loads(a.attrs["spec"])["seed"] == 5


def test_ett_train_refuses_pairs_made_from_another_version_of_the_case(tmp_path):
    """The pairs depend on the dynamics, parameters and gravity file as much as on the generator
    spec: after a parameter or a mascon's GM changes, `ett train` refuses the old file (exit 2,
    naming training.data.file and 'stale'); an edit the pairs do not depend on (the epochs)
    reuses it, untouched. The file records what it was made from: the case fingerprint, the
    gravity file's SHA-256, ett's and heyoka's versions."""
    import hashlib

    import yaml
    from cli_harness import run

    p = _train_case(tmp_path)
    assert run("train", p, "-q").exit_code == 0
    pairs = tmp_path / "pairs.h5"
    with h5py.File(pairs) as f:
        made = json.loads(f.attrs["data_sha256"])
        assert made["gravity.file"] == hashlib.sha256((tmp_path / "m.csv").read_bytes()).hexdigest()
        assert f.attrs["ettcli_version"] and f.attrs["heyoka_version"] and f.attrs["numpy_version"] and len(f.attrs["case_fingerprint"]) == 64
    # and the trained network records the data it was trained on (the summary and the weights)
    data_sha = hashlib.sha256(pairs.read_bytes()).hexdigest()
    summary = json.loads((tmp_path / "K.h5.train.json").read_text())
    assert summary["data_sha256"] == data_sha and summary["case_sha256"] and summary["ettcli_version"]
    with h5py.File(tmp_path / "K.h5") as f:
        assert f.attrs["data_sha256"] == data_sha and f.attrs["data_file"].endswith("pairs.h5")
    stamp = pairs.stat().st_mtime_ns
    c = yaml.safe_load(p.read_text())
    c["training"]["epochs"] = 3
    p.write_text(yaml.safe_dump(c))
    assert run("train", p, "-q", "--force").exit_code == 0 and pairs.stat().st_mtime_ns == stamp
    c["parameters"]["Tmax"] = 5.0
    p.write_text(yaml.safe_dump(c))
    r = run("train", p, "-q", "--force")
    assert r.exit_code == 2 and "training.data.file" in r.output and "stale" in r.output, r.output
    c["parameters"]["Tmax"] = 1.0
    p.write_text(yaml.safe_dump(c))
    (tmp_path / "m.csv").write_text("x,y,z,GM\n0.3,0,0,5.0\n-0.3,0.1,0,0.4\n")
    r = run("train", p, "-q", "--force")
    assert r.exit_code == 2 and "stale" in r.output, r.output
    assert pairs.stat().st_mtime_ns == stamp


def test_the_final_conditions_grid_is_the_c_librarys_on_every_cpu():
    """final_conditions brackets H(tf) = 0 on a log grid made by log_grid (the C library's log10
    and pow), not np.geomspace, whose kernels numpy picks by CPU: each grid point is within one
    ulp of the exact value (long double), and where numpy's float64 power and log10 kernels are the
    C library's (its baseline, as on AVX2 machines) it is np.geomspace bit for bit, so the data made before did
    not change."""
    from numpy.lib.introspect import opt_func_info

    from ettcli.generators.bgoe import log_grid

    # the kernels numpy runs here for float64 power and log10: "baseline" is the C library's
    kernels = opt_func_info(func_name="^(power|log10)$", signature="float64")
    c_library = all(str(info.get("current", "")).startswith("baseline")
                    for sigs in kernels.values() for info in sigs.values())

    rng = np.random.default_rng(0)
    cases = [(1e-6, 1e6, 121)] + [(10 ** rng.uniform(-20, 0), 10 ** rng.uniform(0, 20), int(rng.integers(2, 300)))
                                  for _ in range(300)]
    for lo, hi, n in cases:
        g = log_grid(lo, hi, n)
        assert g[0] == lo and g[-1] == hi and np.all(np.diff(g) > 0)
        # the same float64 exponents (math.log10: the C library's, on every CPU), raised in long
        # double: the C library's pow is within an ulp of that
        y = np.linspace(math.log10(lo), math.log10(hi), n)
        exact = (np.longdouble(10) ** y.astype(np.longdouble)).astype(float)
        assert np.all(np.abs(g[1:-1] - exact[1:-1]) <= np.spacing(g[1:-1])), (lo, hi, n)
        if c_library:
            np.testing.assert_array_equal(g, np.geomspace(lo, hi, n))
