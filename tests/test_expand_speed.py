"""The speed paths give the maps of the plain ones: threaded direction batches, the warm cache.

* Direction batches integrated on several threads (``settings.engine.threads``, each thread
  its own copy of the integrator) give bit-identical coefficients to one thread, agree with
  the multivariate engine (no directions, no recovery) to 1e-10 of the largest coefficient,
  and converge to the closed-form flow of the harmonic oscillator with slope k + 1.
* A warm ``ett expand`` (integrators loaded from the disk cache) writes the file a cold one
  writes: same coefficients, bit for bit, and the same metadata but for timings and dates.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from cli_harness import run
from conftest import harmonic
from ettcli import build_system, load_case
from ettcli.engine.cache import IntegratorCache, clear_memory
from ettcli.io.ettfile import read_ett
from ettcli.engine.expansion import expand
from ettcli.algebra.polynomial import basis

#: harmonic oscillator, variables (x, v, k), order 6: C(8, 6) = 28 lattice directions, 7
#: batches of 4 (SIMD width on AVX2) or 4 of 8: enough to give every thread several batches
ORDER = 6


def _case(threads, write_case, name, jet_integrator="extrapolation"):
    data = harmonic(expansion={"variables": ["x", "v", "k"], "order": ORDER}, outputs=["x", "t"],
                    settings={"engine": {"threads": threads, "jet_integrator": jet_integrator}})
    return load_case(write_case(data, name))


def _expand(case, method="directional"):
    clear_memory()
    return expand(build_system(case), IntegratorCache(enabled=False), method=method)


@pytest.mark.parametrize("threads", [2, 3])
@pytest.mark.parametrize("jet_integrator", ["extrapolation", "taylor"])
def test_threaded_batches_equal_one_thread_bit_for_bit_and_the_multivariate_engine(write_case, threads,
                                                                                  jet_integrator):
    one = _expand(_case(1, write_case, "one.yaml", jet_integrator))
    many = _expand(_case(threads, write_case, f"t{threads}.yaml", jet_integrator))
    # each batch is integrated alone from its own state by identical compiled code: the
    # thread that ran it cannot change a bit
    assert np.array_equal(one.coefficients, many.coefficients)
    ref = _expand(_case(1, write_case, "mv.yaml"), "multivariate")
    err = np.abs(many.coefficients - ref.coefficients).max() / np.abs(ref.coefficients).max()
    assert err < 1e-10, err  # the engine's promise; measured ~1e-14 here


def _closed_form(d: np.ndarray) -> np.ndarray:
    """(x, t) at the maximum amplitude of x'' = -k x from (x0 + dx, v0 + dv), k + dk."""
    x0, v0, k = 0.3 + d[:, 0], 1.1 + d[:, 1], 2.5 + d[:, 2]
    w = np.sqrt(k)
    return np.stack([np.hypot(x0, v0 / w), np.arctan2(v0 / w, x0) / w], axis=1)


def test_threaded_map_error_shrinks_like_h_to_the_k_plus_1(write_case):
    """Against the closed form (independent of every engine), along random directions the
    truncation error of the order-6 map falls like h^7."""
    m = _expand(_case(3, write_case, "t.yaml"))
    b = basis(3, ORDER)
    rng = np.random.default_rng(7)
    dirs = rng.normal(size=(16, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    hs = np.array([0.08, 0.04, 0.02])  # big enough that h^7 (>= 1e-12) stays above rounding (1e-15)
    errors = []
    for h in hs:
        d = h * dirs
        approx = (m.coefficients @ np.prod(d[:, None, :] ** b.exponents[None], axis=2).T).T
        errors.append(np.abs(approx - _closed_form(d)).max())
    slope = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    # the leading error term is the order-7 one, h^7; the next ones (h^8 ...) bend the fit
    # upwards slightly at the largest h; rounding (1e-15) is 3 orders below the smallest error
    assert ORDER + 1 - 0.35 <= slope <= ORDER + 1 + 0.6, (slope, errors)


def test_warm_expand_writes_the_cold_file(write_case, tmp_path):
    """``ett expand`` from an empty cache, then again from the disk cache it filled."""
    case = write_case(harmonic(expansion={"variables": ["x", "v", "k"], "order": 5}))
    cache = tmp_path / "cache"
    files = {}
    for run_name in ("cold", "warm"):
        clear_memory()  # a new process: nothing in memory
        out = tmp_path / f"{run_name}.h5"
        r = run("expand", case, "-o", out, "--cache-dir", cache)
        assert r.exit_code == 0, r.output
        files[run_name] = read_ett(out)
    cold, warm = files["cold"], files["warm"]
    assert cold.attrs["integrator_source"] == "built" and warm.attrs["integrator_source"] == "disk"
    assert_same_file_but_the_run(cold, warm)


def assert_same_file_but_the_run(cold, warm) -> None:
    """Two ETT files of one expansion, read back: the same coefficients and nominal outputs bit
    for bit, and every attribute but those of the run (its date, timings, the cache's source)."""
    assert np.array_equal(cold.coefficients, warm.coefficients)
    assert np.array_equal(cold.nominal_outputs, warm.nominal_outputs)
    vary = {"created", "timings", "integrator_source", "formulate_seconds", "compile_seconds", "recover_seconds",
            "time_coefficients_seconds"}
    a = {k: v for k, v in cold.attrs.items() if k not in vary}
    b = {k: v for k, v in warm.attrs.items() if k not in vary}
    assert a.keys() == b.keys()
    for k in a:
        assert str(a[k]) == str(b[k]), k


def test_an_error_in_a_worker_thread_reaches_the_caller(write_case, monkeypatch):
    """A batch that fails on another thread (here: every batch not on the calling thread; with
    2 threads the pilot's second batch is one) is re-raised by expand, in the caller. Batches
    are heyoka's Taylor integrators: ``jet_integrator: taylor`` (the extrapolation integrator
    has none for this autonomous system, see ettcli/engine/time_jets.py)."""
    from ettcli import NumericalError
    from ettcli.engine import jets as _jets

    real = _jets.DirectionalFlow._run_one
    on_worker = []

    def failing(self, ta, cols, b, t):
        if threading.current_thread() is not threading.main_thread():
            on_worker.append(True)
            raise NumericalError("batch failed on a worker")
        return real(self, ta, cols, b, t)

    monkeypatch.setattr(_jets.DirectionalFlow, "_run_one", failing)
    with pytest.raises(NumericalError, match="batch failed on a worker"):
        _expand(_case(2, write_case, "e.yaml", "taylor"))
    assert on_worker  # it really ran on a worker thread
