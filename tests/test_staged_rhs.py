"""The jets' right-hand side compiled in two stages (``ettcli.engine.staged_rhs``).

A large lattice gets the series right-hand side as two compiled functions, cut where the plain
decomposition is narrowest, compiled at once. The stages perform the single function's
operations on the same operands, so:

* on a system that uses every supported operation, time and an expanded parameter, the two
  stages' outputs equal the single function's to rounding, at any cut;
* the cut on the SIREN closed loop (``cases/siren_lander3d``) falls where few values cross it
  (between two hidden layers);
* an expansion through the stages agrees with the multivariate engine (no directions, no
  stages) to the engine's 1e-10, is bit-identical whether the stages compiled at once or in
  turn (one thread), and a warm run that loads the staged build from the disk cache writes
  the cold run's coefficients bit for bit;
* columns padded to a whole SIMD batch (``jets._Columns``) give the unpadded values, and columns
  threaded over heyoka's threads the one-thread bits.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import ettcli
import ettcli.engine.jets as jets
import ettcli.engine.series_jets as series_jets
from ettcli.engine.cache import IntegratorCache, clear_memory
from ettcli.engine.integrators import integrator_kwargs
from ettcli.engine.staged_rhs import StagedRhs, compile_staged, concurrently

from test_taylor_jets import DYNAMICS, PARS, X0

ORDER = 4


def _problem(threads=None, order=ORDER):
    pb = ettcli.make_problem(state=list(X0), dynamics=DYNAMICS, parameters=PARS, initial_state=X0,
                             event={"time": 1.2}, variables=["x", "z", "a"], order=order)
    pb.threads = threads
    return pb


def _system():
    return _problem().system


def _compile(fns, variables):
    import heyoka as hy

    return hy.cfunc(fns, variables, compact_mode=True, batch_size=jets.RHS_BATCH)


def _inputs(n_vars: int, n_pars: int, columns: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    Y = rng.uniform(0.2, 0.9, size=(n_vars, columns))  # log(2 + z^2), sqrt(1.5 + x^2): any values
    P = rng.uniform(0.5, 1.5, size=(n_pars, columns))
    return Y, P, rng.uniform(0.0, 2.0, size=columns)


def _jet_ode(system, cut=None):
    dec = series_jets.decomposition(system, integrator_kwargs(system))
    a = system.par_names.index("a")
    par_series = {a: len(system.par_values) + 1}  # the direction component of a, as the engine numbers it
    whole = series_jets.taylor_jet_ode(system, dec, ORDER, par_series)
    staged = series_jets.staged_jet_ode(system, dec, ORDER, par_series, cut=cut) if cut is not None else None
    return dec, whole, staged


def test_stages_equal_the_single_function_to_rounding_at_every_cut():
    system = _system()
    dec, whole, _ = _jet_ode(system)
    single = _compile([f for _, f in whole], [x for x, _ in whole])
    n = system.n_states
    Y, P, t = _inputs(single.nvars, single.nparams, 11)
    ref = single(Y, pars=P, time=t)
    cuts = range(n, len(dec) - n)
    assert len(cuts) > 10
    widths = []
    for cut in cuts:
        _, _, staged = _jet_ode(system, cut)
        if staged is None:  # nothing crosses this cut (the first entries)
            assert cut == n
            continue
        rhs, _ = compile_staged(staged, _compile)
        assert rhs.is_time_dependent  # 0.1*t in x': time reaches the stage that uses it
        assert rhs.nparams == single.nparams
        got = rhs(Y, pars=P, time=t)
        # the same operations on the same operands; two compilations may order a sum's terms
        # differently: a few ulps of each output's largest term (measured <= 3e-16 over the 41 cuts)
        scale = np.abs(ref).max(axis=1, keepdims=True)
        assert np.abs(got - ref).max() <= 1e-14 * scale.max(), cut
        assert np.all(np.abs(got - ref) <= 1e-14 * np.maximum(scale, 1e-300)), cut
        widths.append(len(staged.interface))
    assert min(widths) >= 1 and max(widths) > 10  # cuts of every width, 1 to 63 values here


def test_staged_rhs_pickles_and_checks_its_arguments():
    system = _system()
    dec, whole, _ = _jet_ode(system)
    _, _, staged = _jet_ode(system, cut=len(dec) // 2)
    rhs, _ = compile_staged(staged, _compile, parallel=False)
    again = pickle.loads(pickle.dumps(rhs))
    Y, P, t = _inputs(rhs.nvars, rhs.nparams, 5, seed=1)
    assert np.array_equal(rhs(Y, pars=P, time=t), again(Y, pars=P, time=t))
    with pytest.raises(ValueError, match="inputs must have shape"):
        rhs(Y[:-1], pars=P, time=t)
    with pytest.raises(ValueError, match="pars must have shape"):
        rhs(Y, pars=P[:, :3], time=t)
    with pytest.raises(ValueError, match="time values are needed"):
        rhs(Y, pars=P)
    with pytest.raises(ValueError, match="second stage's inputs"):
        StagedRhs(rhs.second, rhs.first, rhs.nvars)


def test_concurrently_returns_in_order_and_reraises_after_every_job():
    done = []

    def fail():
        raise RuntimeError("boom")

    def slow():
        import time

        time.sleep(0.05)
        done.append("slow")
        return 2

    assert concurrently(lambda: 1, slow, lambda: 3) == [1, 2, 3]
    assert concurrently(lambda: 1, slow, parallel=False) == [1, 2]
    done.clear()
    with pytest.raises(RuntimeError, match="boom"):
        concurrently(fail, slow)
    assert done == ["slow"]  # the other job finished before the error was raised


@pytest.fixture(scope="module")
def siren_decomposition():
    from pathlib import Path

    case = ettcli.load_case(Path(__file__).resolve().parents[1] / "cases" / "siren_lander3d" / "case.yaml")
    system = ettcli.build_system(case)
    return system, [str(e) for e, _ in series_jets.decomposition(system, integrator_kwargs(system))]


def test_the_cut_on_the_siren_falls_between_layers(siren_decomposition):
    system, dec = siren_decomposition
    n = system.n_states
    cut = series_jets.choose_cut(dec, n)
    assert cut is not None
    refs, need = series_jets._refs(dec, n)
    used = [i for i in range(n, len(dec) - n) if need[i]]
    frac = used.index(cut) / len(used)
    assert series_jets.STAGE_WINDOW[0] <= frac <= series_jets.STAGE_WINDOW[1]
    live = series_jets._live(refs, need, n, cut)
    # the narrowest point of the window: one hidden layer's activations (32 here) and a few
    # more, against hundreds of partial sums in the middle of a layer (measured 36 of 2,900)
    assert len(live) <= 40
    mid = used[len(used) // 2]
    assert len(series_jets._live(refs, need, n, mid)) > 2 * len(live)
    assert all(series_jets._live(refs, need, n, c).__len__() >= len(live)
               for c in used if series_jets.STAGE_WINDOW[0] * len(used) <= used.index(c)
               <= series_jets.STAGE_WINDOW[1] * len(used))


def test_small_decompositions_are_not_cut():
    system = _system()
    dec = [str(e) for e, _ in series_jets.decomposition(system, integrator_kwargs(system))]
    assert len(dec) < series_jets.STAGE_MIN_ENTRIES
    assert series_jets.choose_cut(dec, system.n_states) is None


def _forced(monkeypatch):
    """Stage every lattice, however small the decomposition (the test system has ~60 entries)."""
    monkeypatch.setattr(series_jets, "STAGE_MIN_ENTRIES", 0)
    monkeypatch.setattr(series_jets, "STAGE_MAX_WIDTH", 1.0)


def _expand(pb, cache=None, method=None):
    clear_memory()
    return ettcli.expand(pb, cache=cache or IntegratorCache(enabled=False), method=method)


def _rel(a, ref) -> float:
    return float(np.abs(a - ref).max() / np.abs(ref).max())


@pytest.mark.parametrize("order, taylor", [(ORDER, False), (7, True)])
def test_a_staged_expansion_agrees_with_the_multivariate_engine_whatever_the_threads(monkeypatch, order, taylor):
    if taylor:  # order 7 above LINES_MAX_ORDER: the Taylor integrator compiled alongside the stages, not
        monkeypatch.setattr(jets, "LINES_MAX_ORDER", 6)  # after them (order 9, above the real one, takes 2 min)
    mv = _expand(_problem(order=order), method="multivariate")
    single = _expand(_problem(order=order))
    assert single.attrs["jet_stages"] == 1
    _forced(monkeypatch)
    staged = _expand(_problem(order=order))
    assert staged.attrs["jet_stages"] == 2
    # the engine's promise; measured ~1e-15 (the single function's map to rounding)
    assert _rel(staged.coefficients, mv.coefficients) < 1e-10
    assert _rel(staged.coefficients, single.coefficients) < 1e-13
    in_turn = _expand(_problem(threads=1, order=order))  # the stages compiled one after the other: the same functions
    assert in_turn.attrs["jet_stages"] == 2
    assert np.array_equal(in_turn.coefficients, staged.coefficients)


def test_a_warm_run_loads_the_staged_build_and_writes_the_cold_coefficients(monkeypatch, tmp_path):
    _forced(monkeypatch)
    cache = IntegratorCache(tmp_path / "cache")
    cold = _expand(_problem(), cache)
    assert cold.attrs["jet_stages"] == 2
    clear_memory()  # only the disk cache remains
    warm = ettcli.expand(_problem(), cache=IntegratorCache(tmp_path / "cache"))
    assert warm.attrs["jet_stages"] == 2
    assert np.array_equal(warm.coefficients, cold.coefficients)


@pytest.mark.parametrize("columns", [1, 2, 3, 5, 8, 11, 19])
def test_padded_columns_give_the_unpadded_values(columns):
    """jets._Columns pads a remainder of PAD_FROM or more columns to a whole SIMD batch: the real
    columns' values are the plain evaluation's (to rounding: SIMD and scalar code may differ in
    the last bits), the padding is dropped."""
    system = _system()
    _, whole, _ = _jet_ode(system)
    rhs = _compile([f for _, f in whole], [x for x, _ in whole])
    Y, P, t = _inputs(rhs.nvars, rhs.nparams, columns, seed=columns)
    f = jets._Columns(rhs, columns)
    rest = columns % jets.RHS_BATCH
    assert f.pad == (jets.RHS_BATCH - rest if rest >= jets.PAD_FROM else 0)
    Pp = f.padded(P)
    assert Pp.shape == (P.shape[0], columns + f.pad) and np.array_equal(Pp[:, :columns], P)
    got = f(Y, Pp, 0.7)
    ref = rhs(Y, pars=P, time=np.full(columns, 0.7))
    assert got.shape == ref.shape
    scale = np.abs(ref).max(axis=1, keepdims=True)
    assert np.all(np.abs(got - ref) <= 1e-14 * scale)
    assert np.array_equal(f(Y, Pp, 0.7), got)  # the same columns, the same bits


@pytest.mark.parametrize("staged", [False, True])
def test_columns_threaded_from_parallel_from_give_the_one_thread_bits(staged):
    """From jets.PARALLEL_FROM columns an evaluation is spread over heyoka's threads
    (batch_parallel=True, for the single function and for both stages); below, heyoka decides.
    A column's value does not depend on the thread that computes it: the same bits as one
    thread's evaluation."""
    import heyoka as hy

    system = _system()
    dec, whole, _ = _jet_ode(system)
    if staged:
        rhs, _ = compile_staged(_jet_ode(system, cut=len(dec) // 2)[2], _compile)
    else:
        rhs = _compile([f for _, f in whole], [x for x, _ in whole])
    calls = []

    class Spy:  # rhs, recording each call's batch_parallel
        nvars, nparams, is_time_dependent = rhs.nvars, rhs.nparams, rhs.is_time_dependent

        def __call__(self, *a, **kw):
            calls.append(kw.get("batch_parallel"))
            return rhs(*a, **kw)

    before = hy.get_nthreads()
    hy.set_nthreads(2)
    try:
        for columns in (jets.RHS_BATCH + 1, jets.PARALLEL_FROM, 5 * jets.PARALLEL_FROM + 3):  # unthreaded, threaded
            Y, P, _ = _inputs(rhs.nvars, rhs.nparams, columns, seed=columns)
            f = jets._Columns(Spy(), columns)
            Pp = f.padded(P)
            calls.clear()
            got = f(Y, Pp, 0.3)
            assert calls == [True if columns + f.pad >= jets.PARALLEL_FROM else None]
            assert calls[0] is (None if columns == jets.RHS_BATCH + 1 else True)
            one = rhs(f.padded(Y), pars=Pp, time=np.full(columns + f.pad, 0.3), batch_parallel=False)
            assert np.array_equal(got, one[:, :columns])
    finally:
        hy.set_nthreads(before)


def test_concurrently_reraises_a_ctrl_c_after_the_other_jobs_returned():
    done = []

    def interrupted():
        raise KeyboardInterrupt

    def slow():
        import time

        time.sleep(0.05)
        done.append("slow")

    def failing():
        raise RuntimeError("later")

    with pytest.raises(KeyboardInterrupt):
        concurrently(interrupted, slow, failing)
    assert done == ["slow"]
