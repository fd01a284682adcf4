"""The jets' time Taylor coefficients from their right-hand side (:mod:`ettcli.engine.time_jets`).

References independent of that module: the closed-form flow of ``x' = x^2`` (its bivariate
Taylor coefficients written out here with numpy series products), and heyoka's Taylor
integrator of the same jets' ODE (``step(0, write_tc=True)``: a different algorithm, heyoka's
own recurrences), on a system with mixed units and an expanded parameter.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CASES
from ettcli import build_system, load_case
from ettcli.engine.cache import IntegratorCache
from ettcli.engine.expansion import expand
from ettcli.engine.jets import DirectionalFlow, directional_integrator
from ettcli.model.problem import problem_from_case
from ettcli.engine.time_jets import line_matrices, time_coefficients


def _series_mul(a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    return np.array([sum(a[j] * b[i - j] for j in range(i + 1)) for i in range(k + 1)])


@pytest.mark.parametrize("offset", [0, 1])
@pytest.mark.parametrize("k", [1, 2, 3, 5, 8])
def test_x_squared_against_its_closed_form(k, offset):
    # x' = x^2: x(t + tau; a) = a / (1 - a (t + tau)), whose tau^i coefficient is x(t; a)^(i + 1);
    # a = x0 + s d, so c_{i,j} = [w(s)^(i+1)]_j with w(s) = x(t; x0 + s d). Three columns.
    t = 0.4
    cols = [(0.7, 0.3), (-0.2, 1.5), (1.1, -0.05)]
    Y = np.zeros((k + 1, len(cols)))
    expect = np.zeros((k + 1, k + 1, len(cols)))
    for c, (x0, d) in enumerate(cols):
        b0 = 1.0 - x0 * t
        geo = np.array([(d * t / b0) ** n for n in range(k + 1)])
        w = _series_mul(np.r_[x0, d, np.zeros(k - 1)], geo, k) / b0
        Y[:, c] = w
        p = np.r_[1.0, np.zeros(k)]
        for i in range(k + 1):
            p = _series_mul(p, w, k)
            expect[:, i, c] = p

    def F(Yc, P):  # the jets' right-hand side of x' = x^2: the series square
        return np.stack([_series_mul(Yc[:, c], Yc[:, c], k) for c in range(Yc.shape[1])], axis=1)

    tc = time_coefficients(F, Y, np.zeros((0, len(cols))), [], 1, k, offset=offset)
    for i in range(k + 1):
        for j in range(k + 1):
            if i + j <= k:
                # rounding of k-term series products, times the lines' conditioning (<= 44 for
                # k <= 8): measured <= 4e-15 relative; 1e-13 leaves room, and a wrong recurrence
                # or solve is off by O(1)
                rel = np.abs(tc[j, i] - expect[j, i]) / np.abs(expect[j, i])
                assert rel.max() < 1e-13, (k, i, j, rel)
            else:
                assert np.all(tc[j, i] == 0.0)  # outside the triangle: never used, zero


def test_the_parameters_are_scaled_in_place_and_restored_bit_for_bit():
    # the lines scale the direction rows of P in place (a network's weights are thousands of rows
    # per column: no copy); P must come back as it was, after a normal return and after an error
    k, N = 5, 4
    rng = np.random.default_rng(3)
    P = rng.standard_normal((3, N))
    before = P.copy()
    seen = []

    def F(Yc, Pc):
        seen.append(Pc[1].copy())
        return Yc * Pc[1][None, :]  # uses the direction row, so a wrong scaling would show

    Y = rng.standard_normal((k + 1, N))
    time_coefficients(F, Y, P, [1], 1, k, time_scale=np.ones(N))
    assert np.array_equal(P, before)
    assert any(not np.array_equal(r, before[1]) for r in seen)  # the row was scaled for the lines

    def failing(Yc, Pc):
        if len(seen) > 3:
            raise RuntimeError("stop")
        return F(Yc, Pc)

    seen.clear()
    with pytest.raises(RuntimeError, match="stop"):
        time_coefficients(failing, Y, P, [1], 1, k, time_scale=np.ones(N))
    assert np.array_equal(P, before)
    read_only = before.copy()
    read_only.flags.writeable = False  # not writeable: a copy is scaled instead
    time_coefficients(F, Y, read_only, [1], 1, k, time_scale=np.ones(N))
    assert np.array_equal(read_only, before)


@pytest.mark.parametrize("offset", [0, 1])
def test_line_matrices_are_well_conditioned(offset):
    for k in range(1, 11):
        rounds = line_matrices(k, offset)
        assert len(rounds) == k - 1
        for i, (theta, inverses) in enumerate(rounds, start=1):
            assert len(theta) == k - i and len(inverses) == k - i  # degrees r = i..k-1
            assert np.all(np.sin(theta) > 0)  # every line moves in time
            assert np.allclose(theta + theta[::-1], np.pi)  # symmetric about pi / 2
            for r, Pinv in enumerate(inverses, start=i):
                q = np.arange(r - i + 1)
                A = np.cos(theta)[:, None] ** (r - i - q) * np.sin(theta)[:, None] ** (i + q)
                assert np.allclose(Pinv @ A, np.eye(r - i + 1), atol=1e-12)
                # measured, largest over i and r: offset 0 8.0 at k = 6, 27 at k = 8, 118 at k = 10
                # (the k lines of every unknown power, before: 51 at k = 8, 181 at k = 10); offset 1
                # 12.6, 44 and 158; a repeated angle or a wrong power makes A singular, cond >= 1e15
                assert np.linalg.cond(A) < (150, 200)[offset], (k, i, r, np.linalg.cond(A))
    a, b = line_matrices(6, 0), line_matrices(6, 1)
    for (ta, _), (tb, _) in zip(a, b):  # other lines, other rounding: only pi / 2 (odd counts) is shared
        shared = np.abs(ta[:, None] - tb[None, :]).min(axis=1) < 1e-12
        assert shared.sum() == len(ta) % 2 and np.all(np.abs(ta[shared] - np.pi / 2) < 1e-12)
    with pytest.raises(ValueError, match="offset must be 0 or 1"):
        line_matrices(4, 2)


# mixed units (x ~ 1e3, v ~ 1e-2, a small dimensionless p), a nonlinear coupling, and an
# expanded parameter p whose direction component the lines must scale with cos(theta)
CASE = {
    "name": "mixed",
    "state": ["x", "v", "q"],
    "parameters": {"p": 0.3, "c": 2.0e-5},
    "dynamics": {"x": "v * 1e3", "v": "-c * x - p * sin(q) * v", "q": "0.1 + p * v * v * 1e2 - 0.05 * q**2"},
    "initial_state": {"x": 1200.0, "v": 0.02, "q": 0.4},
    "event": {"time": 3.0},
    "expansion": {"variables": ["x", "v", "p"], "order": 6},
}


def _flows(write_case, order, data=CASE):
    """The same problem's DirectionalFlow without a Taylor integrator (lines) and with one."""
    system = build_system(load_case(write_case(data)))
    pb = problem_from_case(system)
    names = list(pb.variables)
    cache = IntegratorCache(enabled=False)
    kw = system.options.kwargs()
    ex, _ = directional_integrator(system, names, order, cache, system.options.key(), kw, integrator="extrapolation")
    ty, _ = directional_integrator(system, names, order, cache, system.options.key(), kw, integrator="taylor")
    lines = DirectionalFlow(system, ex, pb, integrator="extrapolation")
    taylor = DirectionalFlow(system, ty, pb, integrator="taylor")
    return system, ex, lines, taylor


@pytest.mark.parametrize("order", [2, 4, 6, 8])
def test_against_heyokas_taylor_coefficients_with_an_expanded_parameter(write_case, order):
    system, ex, lines, taylor = _flows(write_case, order)
    assert ex.ta is None and ex.rhs is not None  # autonomous, order <= 8: one compiled build
    lines.propagate_to(3.0)
    n, k = system.n_states, order
    for cols in (lines._pilot, lines._lattice):  # the jets at t = 3, on the pilot's and the lattice's columns
        tc = lines._time_coefficients(cols)
        assert tc is not None  # the two sets of lines agreed
        ref = taylor._batched(cols, None)  # heyoka's Taylor coefficients of the same jets
        for i in range(1, k + 1):
            for j in range(k + 1 - i):
                blk = slice(j * n, (j + 1) * n)
                size = np.abs(ref[blk, i]).max(axis=1, keepdims=True)  # per state, over the columns
                err = np.abs(tc[blk, i] - ref[blk, i])
                # each (time power, jet order) block of each state to 1e-11 of its largest value:
                # what the two-set check (bound 1e-11) lets through; measured 4e-16, 1.2e-14,
                # 1.8e-13 and 5.4e-12 at orders 2, 4, 6, 8; a dropped parameter scaling or a wrong
                # line solve is O(1)
                assert np.all(err <= 1e-11 * size), (order, i, j, (err / np.where(size > 0, size, 1)).max())


@pytest.mark.parametrize("order", [4, 6, 8])
def test_the_second_set_of_lines_measures_the_first_sets_error(write_case, order):
    """The engine's check takes the difference of the two sets of lines (offset 0 and 1, the same
    time scale) as the error of the first: it must be of that error's size, neither blind to it
    nor inflated (a second computation at time scale 2.5 T once overstated it 45-60x at order 8 on
    siren_lander3d, refusing lines that were right to 1e-15). The error itself: against heyoka's
    Taylor coefficients of the same jets, per (time power, jet order) block of each state
    relative to its largest value, the largest over the blocks."""
    from ettcli.engine.jets import _evaluator
    from ettcli.engine.time_jets import balancing_time_scale

    system, ex, lines, taylor = _flows(write_case, order)
    lines.propagate_to(3.0)
    n, k = system.n_states, order
    rows = sorted(w for w in ex.w_index.values() if w < ex.rhs.nparams)
    for cols in (lines._pilot, lines._lattice):
        ref = taylor._batched(cols, None)
        ev, P = _evaluator(ex.rhs, cols)
        # the engine's time scale: order-1 jets, the velocity (rows 0..n-1 of the jets' right-hand side)
        T = balancing_time_scale(cols["Y"][n:2 * n], np.asarray(ev(cols["Y"], P))[:n],
                                 np.abs(cols["Y"][:n]).max(axis=1))
        first = time_coefficients(ev, cols["Y"], P, rows, n, k, time_scale=T)
        second = time_coefficients(ev, cols["Y"], P, rows, n, k, time_scale=T, offset=1)
        error = estimate = 0.0
        for i in range(1, k + 1):
            for j in range(k + 1 - i):
                blk = slice(j * n, (j + 1) * n)
                size = np.abs(ref[blk, i]).max(axis=1)
                live = size > 0
                error = max(error, (np.abs(first[blk, i] - ref[blk, i]).max(axis=1)[live] / size[live]).max())
                estimate = max(estimate, (np.abs(second[blk, i] - first[blk, i]).max(axis=1)[live] / size[live]).max())
        # measured estimate / error: 0.7-1.2 at orders 4, 6, 8 on both column sets (errors 5e-15 to
        # 5e-12); a factor 4 either way leaves rounding room, an identical second set gives 0
        assert error / 4 <= estimate <= 4 * error, (order, error, estimate)


@pytest.mark.parametrize("order", [7, 8])
def test_above_order_6_the_flow_from_lines_is_the_taylor_integrators(monkeypatch, order):
    """Orders 7 and 8 take their time coefficients from lines since LINES_MAX_ORDER is 8. A shipped
    case's whole flow at the event, the polynomial in (d, dt) that the event map inverts, against
    the same expansion with heyoka's Taylor integrator giving those coefficients (its own
    recurrences). The event maps themselves differ more, 3.4e-9 (k = 7) and 2.9e-8 (k = 8) of
    each output's largest coefficient: kepler_sphere's inversion amplifies, and at k = 7 the
    Taylor integrator's map is as far (3.3e-9) from the multivariate engine's."""
    from ettcli.engine import jets
    from ettcli.engine.cache import clear_memory

    flows = []
    plain = jets.DirectionalFlow.state_time_polys

    def recorded(self):
        X = plain(self)
        flows.append((self.time_coefficients_source, X.copy()))
        return X

    monkeypatch.setattr(jets.DirectionalFlow, "state_time_polys", recorded)
    case = load_case(str(CASES / "kepler_sphere" / "case.yaml"))
    case.model.expansion.order = order
    expand(build_system(case), IntegratorCache(enabled=False))
    source, X_lines = flows[-1]
    assert source == "lines"
    monkeypatch.setattr(jets, "LINES_MAX_ORDER", 6)  # the Taylor integrator gives them, as before
    clear_memory()
    expand(build_system(case), IntegratorCache(enabled=False))
    source, X_taylor = flows[-1]
    assert source == "taylor"
    rel = np.abs(X_lines - X_taylor).max(axis=1) / np.abs(X_taylor).max(axis=1)
    # the engine's promise for the flow, 1e-10; measured 2.6e-14 (k = 7) and 2.1e-13 (k = 8)
    assert rel.max() < 1e-10, rel


def test_a_failed_check_of_the_lines_falls_back_to_the_taylor_integrator(write_case, monkeypatch):
    from ettcli.engine import jets

    data = {**CASE, "event": {"expression": "q - 0.5", "direction": "increasing", "t_max": 20.0},
            "expansion": {"variables": ["x", "v", "p"], "order": 4}}
    path = write_case(data)
    ref = expand(build_system(load_case(path)), IntegratorCache(enabled=False), method="multivariate")
    normal = expand(build_system(load_case(path)), IntegratorCache(enabled=False))
    assert normal.attrs["time_coefficients"] == "lines" and normal.attrs["lines_check"] < jets.LINES_TOLERANCE
    monkeypatch.setattr(jets, "LINES_TOLERANCE", 1e-30)  # no two computations agree to that
    fell = expand(build_system(load_case(path)), IntegratorCache(enabled=False))
    assert fell.attrs["time_coefficients"] == "lines, then taylor"
    for m in (normal, fell):
        rel = np.abs(m.coefficients - ref.coefficients).max(axis=1) / np.abs(ref.coefficients).max(axis=1)
        assert rel.max() < 1e-10, rel  # the engine's promise for every coefficient
        # the time spent on them (the lines; then the Taylor integrator's steps, not its build)
        # is recorded, and is part of the event's expansion, after the propagation
        assert 0.0 < m.attrs["time_coefficients_seconds"] <= m.attrs["timings"]["expand_event"]


def test_above_the_lines_order_the_taylor_integrator_is_built(write_case):
    from ettcli.engine import jets

    system = build_system(load_case(write_case(CASE)))
    di, _ = directional_integrator(system, ["x", "v"], jets.LINES_MAX_ORDER + 1, IntegratorCache(enabled=False),
                                   system.options.key(), system.options.kwargs(), integrator="extrapolation")
    assert di.ta is not None and di.rhs is not None


def test_a_time_dependent_right_hand_side_keeps_the_taylor_integrator(write_case):
    data = {**CASE, "dynamics": {**CASE["dynamics"], "q": "0.1 + 0.01 * sin(t) - 0.05 * q**2"}}
    system = build_system(load_case(write_case(data)))
    di, _ = directional_integrator(system, ["x", "v", "p"], 3, IntegratorCache(enabled=False),
                                   system.options.key(), system.options.kwargs(), integrator="extrapolation")
    assert di.formulation == "series" and di.rhs.is_time_dependent and di.ta is not None


def test_the_lattices_lines_are_checked_by_the_recovery_against_the_pilots(write_case, monkeypatch):
    # the lattice's time coefficients are computed once, through one set of lines: an error in
    # them must be caught by the recovery's self-check against the pilot's checked ones (two
    # sets of lines), and the Taylor integrator must replace them
    from ettcli.engine import jets

    data = {**CASE, "event": {"expression": "q - 0.5", "direction": "increasing", "t_max": 20.0},
            "expansion": {"variables": ["x", "v", "p"], "order": 4}}
    path = write_case(data)
    ref = expand(build_system(load_case(path)), IntegratorCache(enabled=False), method="multivariate")
    plain = jets.time_coefficients

    calls = []

    def wrong_on_the_lattice(*args, **kw):
        out = plain(*args, **kw)
        calls.append(out.shape[2])
        if len(calls) == 3:  # the pilot's two sets come first, then the lattice's one call
            out[:, 2] *= 1.0 + 1e-7  # its dt^2 part off by 1e-7 of itself
        return out

    monkeypatch.setattr(jets, "time_coefficients", wrong_on_the_lattice)
    fell = expand(build_system(load_case(path)), IntegratorCache(enabled=False))
    assert fell.attrs["time_coefficients"] == "lines, then taylor"
    assert calls[2] > calls[0]  # the third call was the lattice's (more columns than the pilot's)
    rel = np.abs(fell.coefficients - ref.coefficients).max(axis=1) / np.abs(ref.coefficients).max(axis=1)
    assert rel.max() < 1e-10, rel  # the engine's promise for every coefficient
    monkeypatch.setattr(jets, "time_coefficients", plain)
    normal = expand(build_system(load_case(path)), IntegratorCache(enabled=False))
    assert normal.attrs["time_coefficients"] == "lines"  # unperturbed, the lattice's pass
    rel = np.abs(normal.coefficients - ref.coefficients).max(axis=1) / np.abs(ref.coefficients).max(axis=1)
    assert rel.max() < 1e-10, rel
