"""Energy-optimal trajectories by Hermite-Simpson collocation (ettcli.generators.collocation) on the
drone-racing case: defects and bounds of the solutions checked with the independent numpy
model (tests/drone_reference.py), a solution's controls replayed by heyoka integration, and
the HDF5 data file with its provenance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import drone_reference as ref

pytest.importorskip("casadi")

from ettcli.generators import collocation as C  # noqa: E402
from ettcli.io.case import load_case  # noqa: E402
from ettcli.errors import NumericalError  # noqa: E402

CASE = Path(__file__).resolve().parents[1] / "cases" / "drone_racing" / "case.yaml"
THETA_MAX = 0.2  # a pitch bound tighter than the case's 60 deg, so that it is active


@pytest.fixture(scope="module")
def case():
    return load_case(CASE)


def _spec(case, **over):
    spec = C.collocation_spec(case)
    for k, v in over.items():
        setattr(spec, k, v)
    return spec


def _x0(case, pos, vel):
    x = np.array([case.model.initial_state[s] for s in case.model.state])
    x[0:3], x[3:6] = pos, vel
    return x


@pytest.fixture(scope="module")
def bounded(case):
    """Three neighbouring problems solved in a continuation chain, with |theta| <= 0.2."""
    spec = _spec(case, state_bounds={"phi": (-1.0471975512, 1.0471975512), "theta": (-THETA_MAX, THETA_MAX)})
    x0s = np.array([_x0(case, [-3.0, 0.4, -0.3], [0.0, 0.5, 0.0]), _x0(case, [-3.1, 0.5, -0.3], [0.2, 0.5, 0.1]),
                    _x0(case, [-2.9, 0.3, -0.2], [-0.2, 0.4, 0.0])])
    return spec, C.solve_many(case, spec, x0s)


def test_solutions_satisfy_defects_and_bounds(bounded):
    """Every kept solution, checked with the numpy model (not the CasADi one that was solved):
    Hermite-Simpson defects below 1e-7 of each state's scale (IPOPT's tolerance is 1e-8 on the
    scaled constraints; the two models agree to ~1e-14), controls in [-1, 1], |theta| <= 0.2
    and |phi| <= 60 deg to 1e-8 (IPOPT's interior point may sit on a bound to its tolerance), the
    initial state exact and the gate reached to 1e-8. The pitch bound is active (the solution
    touches it), so the bound check is not vacuous."""
    spec, res = bounded
    assert len(res.solutions) == 3 and not res.failures
    for s in res.solutions:
        scale = np.maximum(1.0, np.max(np.abs(s.x), axis=0))  # each state's magnitude on the path
        N = spec.intervals
        h = s.tf / N
        F = np.array([ref.rhs(x, u) for x, u in zip(s.x, s.u)])
        k, m, k1 = slice(0, -1, 2), slice(1, None, 2), slice(2, None, 2)
        d_mid = s.x[m] - (s.x[k] + s.x[k1]) / 2 - h / 8 * (F[k] - F[k1])
        d_simpson = s.x[k1] - s.x[k] - h / 6 * (F[k] + 4 * F[m] + F[k1])
        assert np.max(np.abs(d_mid) / scale) < 1e-7
        assert np.max(np.abs(d_simpson) / scale) < 1e-7
        assert np.all(np.abs(s.u) <= 1 + 1e-8)
        assert np.all(np.abs(s.x[:, 7]) <= THETA_MAX + 1e-8)
        assert np.all(np.abs(s.x[:, 6]) <= 1.0471975512 + 1e-8)
        assert spec.final_time.min <= s.tf <= spec.final_time.max
        assert np.all(np.abs(s.x[0] - s.x0) <= 1e-8 * scale)
        np.testing.assert_allclose(s.x[-1, 0:6], [0, 0, 0, 2.0, 0, 0], atol=1e-8)
    # active: interior-point iterates stop ~tol^(1/2) inside an active bound (measured 1.5e-6)
    assert max(np.max(np.abs(s.x[:, 7])) for s in res.solutions) > THETA_MAX - 1e-5
    # continuation: the warm-started neighbours took fewer IPOPT iterations than the cold start
    its = [s.iterations for s in res.solutions]
    assert max(its[1:]) < its[0], its


def test_replayed_controls_reach_the_gate(case):
    """A solution's controls (Hermite-Simpson's quadratic interpolant) integrated by heyoka
    from its initial state reach the gate within the transcription's error. Hermite-Simpson is
    4th order: measured on this problem, the gate error is 1.1 cm (position) with 15 intervals
    and 0.6 mm with 30 (ratio 17, h^4 predicts 16). Stated error for 30 intervals: 2 mm and
    2 cm/s (3x margin); and halving h must shrink the error by at least 8 (the order is > 3)."""
    x0 = _x0(case, [-3.0, 0.5, -0.4], [0.3, -0.5, 0.2])
    errs = {}
    for N in (15, 30):
        s = C.HermiteSimpson(case, _spec(case, intervals=N)).solve(x0)
        assert s.ok, s.reason
        xr = C.replay(case, list(_spec(case).controls), s)
        errs[N] = (np.max(np.abs(xr[-1, 0:3] - [0, 0, 0])), np.max(np.abs(xr[-1, 3:6] - [2.0, 0, 0])))
        # the replay follows the collocated trajectory at every node, not only at the gate
        assert np.max(np.abs(xr[:, 0:3] - s.x[::2, 0:3])) <= 1.01 * max(errs[N][0], 1e-12) * 5
    assert errs[30][0] < 2e-3 and errs[30][1] < 2e-2, errs
    assert errs[15][0] / errs[30][0] > 8, errs


def test_generate_writes_checked_trajectories_with_provenance(case, tmp_path):
    """``generate``: seeded (same seed, same initial states), HDF5 cloning pairs at every node
    and midpoint of every kept trajectory, provenance attributes, counts."""
    out = tmp_path / "opt.h5"
    res = C.generate(case, out, trajectories=3, seed=11)
    import h5py

    n_pts = 2 * C.collocation_spec(case).intervals + 1
    with h5py.File(out, "r") as f:
        assert f["inputs"].shape == (3 * n_pts, 16) and f["outputs"].shape == (3 * n_pts, 4)
        assert f["inputs"].chunks is not None
        assert f.attrs["solved"] == 3 and f.attrs["failed"] == 0 and f.attrs["seed"] == 11
        assert f.attrs["case_sha256"] == case.sha256
        assert json.loads(f.attrs["controls"]) == ["u1", "u2", "u3", "u4"]
        x0s = np.array([f["trajectories"][str(i)]["states"][0] for i in range(3)])
    want = C.sample_initial_states(case, C.collocation_spec(case), 3, 11)
    # the same three initial states (written in continuation order)
    assert sorted(map(tuple, np.round(x0s, 12))) == sorted(map(tuple, np.round(want, 12)))
    assert res.rate > 0


def test_multistart_keeps_the_cheaper_of_the_warm_and_the_cold_solution(case, tmp_path):
    """The NLP is not convex: a warm start from the chain's neighbour can end in a costlier
    local optimum than the straight-line guess (a review found 5 of 20 drone problems 1.2-7.4%
    costlier). With ``multistart`` (the generator's default; the drone case sets it off, for
    cloning: cases/drone_racing/README.md) every kept solution costs at most what a cold solve
    from its own start costs, while the warm-started chain alone keeps costlier ones on these 12
    starts; the file is the same bytes when generated twice (no solve times in it)."""
    import hashlib

    spec = _spec(case, multistart=True)
    x0s = C.sample_initial_states(case, spec, 12, 5)
    both = C.solve_many(case, spec, x0s)
    warm_only = C.solve_many(case, _spec(case, multistart=False), x0s)
    hs = C.HermiteSimpson(case, spec)
    cold = {tuple(x0): hs.solve(x0, None) for x0 in x0s}
    assert len(both.solutions) == 12
    # IPOPT's tol 1e-8 on costs ~1e-2: 1e-9 relative is the rounding between identical solves
    for s in both.solutions:
        c = cold[tuple(s.x0)]
        assert not c.ok or s.cost <= c.cost * (1 + 1e-9), (s.cost, c.cost)
    assert any(c.ok and s.cost > c.cost * (1 + 1e-6) for s in warm_only.solutions for c in [cold[tuple(s.x0)]])
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    for p in (a, b):
        C.generate(case, p, trajectories=3, seed=11)
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()


def test_generate_counts_failures_and_writes_nothing_when_all_fail(case, tmp_path):
    """IPOPT capped at 3 iterations solves nothing: every failure is counted with its reason,
    and no file (nor a temporary one) is left."""
    spec = _spec(case, max_iterations=3)
    res = C.solve_many(case, spec, C.sample_initial_states(case, spec, 2, 1))
    assert not res.solutions and len(res.failures) == 2
    assert all("Maximum_Iterations_Exceeded" in f.reason for f in res.failures)
    import yaml

    data = yaml.safe_load(CASE.read_text())
    data["training"]["data"]["generator"]["max_iterations"] = 3
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(NumericalError, match="none of the 2 problems was solved"):
        C.generate(load_case(tmp_path / "c.yaml"), tmp_path / "o.h5", trajectories=2)
    assert list(tmp_path.iterdir()) == [tmp_path / "c.yaml"]


def test_train_makes_a_missing_collocation_file_and_refuses_another_specs(tmp_path):
    """The collocation generator behind ``ett train`` (training.data.generator, kind:
    collocation): a missing file is generated (the spec's trajectories, seeded); the same spec
    reuses it untouched; a file made by another spec is refused, naming training.data.file."""
    import copy
    import json

    import h5py
    import yaml

    from ettcli.io.config import CloningData, validate_model
    from ettcli.errors import InputError
    from ettcli.generators.dispatch import ensure_generated

    data = yaml.safe_load(CASE.read_text())
    data["training"]["data"]["file"] = "pairs.h5"
    data["training"]["data"]["generator"]["trajectories"] = 2
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(data))
    case = load_case(tmp_path / "c.yaml")
    block = validate_model(CloningData, case.model.training["data"], "training.data")
    ensure_generated(case, block, "training.data")
    with h5py.File(tmp_path / "pairs.h5") as f:
        assert f.attrs["solved"] == 2 and json.loads(f.attrs["spec"])["kind"] == "collocation"
    stamp = (tmp_path / "pairs.h5").stat().st_mtime_ns
    ensure_generated(case, block, "training.data")  # same spec: reused
    assert (tmp_path / "pairs.h5").stat().st_mtime_ns == stamp
    other = copy.deepcopy(data)
    other["training"]["data"]["generator"]["intervals"] = 20
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(other))
    case2 = load_case(tmp_path / "c.yaml")
    with pytest.raises(InputError, match="training.data.file.*not generated by this generator spec"):
        ensure_generated(case2, validate_model(CloningData, case2.model.training["data"], "training.data"),
                         "training.data")
    # a file made with other trajectories or another seed (ett generate -n / --seed) says so in
    # its spec, and is refused too (its spec used to be the case's, whatever was overridden)
    C.generate(case, tmp_path / "pairs.h5", trajectories=1, seed=99, force=True)
    with h5py.File(tmp_path / "pairs.h5") as f:
        made = json.loads(f.attrs["spec"])
        assert (made["trajectories"], made["seed"], f.attrs["seed"], f.attrs["solved"]) == (1, 99, 99, 1)
    with pytest.raises(InputError, match="training.data.file.*not generated by this generator spec"):
        ensure_generated(case, block, "training.data")


def test_the_interrupt_flag_restores_the_handler_and_leaves_an_ignored_sigint_ignored():
    """While the solves run, Ctrl-C sets the flag and raises (Python's handler chained) and the
    handler before is back after; a process started with SIGINT ignored (a shell's background
    job) keeps it ignored inside the block: ett does not make itself stoppable by a signal its
    shell meant it to ignore."""
    import signal

    from ettcli.generators.collocation import _noticing_interrupts

    before = signal.getsignal(signal.SIGINT)
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        with pytest.raises(KeyboardInterrupt):
            with _noticing_interrupts() as flag:
                assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler
                signal.raise_signal(signal.SIGINT)
        assert flag.is_set() and signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with _noticing_interrupts() as flag:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            signal.raise_signal(signal.SIGINT)  # ignored: nothing raised, the flag clear
        assert not flag.is_set() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_an_error_that_escapes_after_a_ctrl_c_is_the_interrupt():
    """CasADi sometimes passes a Ctrl-C inside IPOPT on as a RuntimeError of its own ("Error in
    Function::call for 'hs_warm' [IpoptInterface] ... KeyboardInterrupt"): a CI run got exit 70,
    "internal error", for a key press. After a Ctrl-C such an error is the interrupt; without one
    it is itself."""
    import signal

    from ettcli.generators.collocation import _noticing_interrupts

    before = signal.getsignal(signal.SIGINT)

    def swallowing(signum, frame):  # what CasADi's wrapper sees: the handler ran, no exception here
        pass

    try:
        signal.signal(signal.SIGINT, swallowing)
        with pytest.raises(KeyboardInterrupt) as info:
            with _noticing_interrupts() as flag:
                signal.raise_signal(signal.SIGINT)
                raise RuntimeError("Error in Function::call for 'hs_warm' [IpoptInterface]: KeyboardInterrupt")
        assert flag.is_set() and isinstance(info.value.__cause__, RuntimeError)
        with pytest.raises(RuntimeError, match="not an interrupt"):
            with _noticing_interrupts() as flag:
                raise RuntimeError("not an interrupt")
        assert not flag.is_set() and signal.getsignal(signal.SIGINT) is swallowing
    finally:
        signal.signal(signal.SIGINT, before)


def test_ctrl_c_inside_ipopt_stops_the_generation_and_writes_nothing(tmp_path):
    """CasADi catches Ctrl-C inside IPOPT (a warning, status NonIpopt_Exception_Thrown): the run
    counted the solve as failed, retried it cold, went on, exited 0 and wrote a file that
    depended on when the key was pressed (found by a review). SIGINT 3 s into ~30 s of solves
    (400 trajectories; the NLP's build and the imports take ~1.5 s, then IPOPT holds ~90% of
    the time): exit 130, no file."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o.h5"
    env = dict(os.environ, ETT_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.Popen([sys.executable, "-m", "ettcli", "generate", str(CASE), "-n", "400", "-o", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(3.0)
    assert p.poll() is None, "the generation ended before the interrupt"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "ett: interrupted; no output was written"
    assert not out.exists()
