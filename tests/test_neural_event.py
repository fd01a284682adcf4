"""Networks in an event function (issue 13): a neural event manifold.

The reference case is `cases/kepler_sphere`: a point mass in a Kepler field, impact on the
sphere r = R. `case.yaml` has the analytic event `x^2 + y^2 - R^2`; `neural.yaml` the zero of a
tanh network h fitted to the signed distance `r - R` (committed weights, made by `ett train
cases/kepler_sphere/neural.yaml`). The network is used only by the event, not by the dynamics.

* The neural ETTs equal the analytic ones up to what the fit error implies: where the analytic
  trajectory meets the sphere at x*, the network is off by e = h(x*) (the analytic surface has
  g = r - R = 0 there), so the neural event comes dt = -e / (dh/dt) later, and every state
  output moves by its rate times dt. That first-order prediction is checked per sample, with
  a tolerance from the measured gradient error of the fit (the first neglected term).
* The neural map's error against direct integration of the same neural-event system shrinks
  like s^(k+1) (orders 2 and 4), in both engines.
* validate's Monte Carlo (`ettcli.simulate`) stops on the network's zero: h = 0 at the
  sampled event states, checked with an independent numpy forward pass of the weights file.
"""

from __future__ import annotations

import heyoka as hy
import numpy as np
import pytest

from conftest import CASES
from ettcli import build_system, expand, load_case, simulate
from ettcli.model.networks import load_weights, numpy_forward

NEURAL = CASES / "kepler_sphere" / "neural.yaml"
ANALYTIC = CASES / "kepler_sphere" / "case.yaml"


def _network(case):
    spec = case.model.networks["h"]
    return spec, load_weights(spec, case.resolve(spec.weights), "h")


def h_numpy(case, xy):
    """The network h at points (N, 2), numpy (ettcli.model.networks.numpy_forward), not heyoka."""
    spec, layers = _network(case)
    return numpy_forward(spec, layers, xy)[:, 0]


def grad_h(case, xy, step=1e-6):
    """Central differences of h (error ~ step^2 |h'''| ~ 1e-12, far below the fit errors)."""
    g = np.empty_like(xy)
    for i in range(2):
        d = np.zeros(2)
        d[i] = step
        g[:, i] = (h_numpy(case, xy + d) - h_numpy(case, xy - d)) / (2 * step)
    return g


def deviations(n, seed):
    """Draws of the cases' uncertainty: x, y ~ N(0, 0.01^2); vx, vy ~ U(-0.01, 0.01)."""
    rng = np.random.default_rng(seed)
    return np.c_[rng.normal(0, 0.01, (n, 2)), rng.uniform(-0.01, 0.01, (n, 2))]


@pytest.fixture(scope="module")
def maps():
    neural, analytic = load_case(NEURAL), load_case(ANALYTIC)
    sn, sa = build_system(neural), build_system(analytic)
    return neural, sn, expand(sn), expand(sa)


def test_the_network_is_only_in_the_event(maps):
    """The dynamics hold no network weight: the event alone reads them (par_names h.*)."""
    _, sn, mn, _ = maps
    used = {str(p) for r in sn.rhs for p in hy.get_params(r)}
    weights = {f"p{i}" for i, n in enumerate(sn.par_names) if n.startswith("h.")}
    assert weights and not used & weights
    assert mn.attrs["event_expression"] == "h[0]"


def test_the_fit_is_what_the_bound_below_uses():
    """The committed network is a fit of r - R on its training box; on the arc of the sphere
    the samples reach its error is below 1.5e-2 and its gradient's below 0.08 (measured 1.2e-2
    and 0.075, for a training rms of 7e-3 over the whole box). The comparison below needs the
    shift it causes to stay first-order small (dt^2 << dt) and far above the maps' truncation."""
    case = load_case(NEURAL)
    a = np.linspace(-0.3, 0.4, 200)  # the arc of the sphere the samples reach (x ~ 1, y ~ 0.06)
    xy = np.c_[np.cos(a), np.sin(a)]
    assert np.abs(h_numpy(case, xy)).max() < 1.5e-2
    assert np.abs(grad_h(case, xy) - xy).max() < 0.08  # grad(r - R) = the unit normal


def test_neural_etts_match_the_analytic_surface_etts_to_the_fit_error(maps):
    """Per sample: neural map - analytic map = (the outputs' rates) x (-e / (dh/dt)), the
    first-order shift of the event by the fit error e, to within the next order's terms."""
    neural, _, mn, ma = maps
    D = deviations(400, 1)
    A, B = ma.evaluate(D), mn.evaluate(D)  # outputs x, y, vx, vy, t
    xy, v = A[:, :2], A[:, 2:4]
    r = np.linalg.norm(xy, axis=1)
    np.testing.assert_allclose(r, 1.0, atol=1e-5)  # the analytic map lands on the sphere (its truncation: ~2e-6 at 3 sigma)
    e = h_numpy(neural, xy)  # the fit error on the sphere (g = r - R = 0 there)
    hdot = np.sum(grad_h(neural, xy) * v, axis=1)
    dt = -e / hdot
    acc = -xy / r[:, None] ** 3  # the rates of vx, vy (mu = 1)
    pred = np.c_[v * dt[:, None], acc * dt[:, None], dt]
    diff = B - A
    # the shift is far above the maps' truncation (~2e-6 at 3 sigma), so the comparison is meaningful
    assert np.abs(dt).max() > 1e-4
    # dt = -e / (dh/dt) uses the network's own rate, so the fit's gradient error is in it; what
    # is neglected is second order in dt: the outputs' curvature |x''| dt^2 / 2 (|x''| <= ~2.4
    # here: accelerations ~1, jerks ~2.4) and h's, |h''| dt^2 / (2 |h'|) (<= ~1.1) times the
    # rates (<= 1.2), so 3 dt^2; plus the two maps' truncation (measured up to 2.2e-6 at 3
    # sigma: 1e-5)
    tol = 3.0 * dt**2 + 1e-5
    assert np.all(np.abs(diff - pred) <= tol[:, None]), np.abs(diff - pred).max(axis=0)
    # and the coarse bound a user can state from the fit error alone: |dt| <= max|e| / min|dh/dt|
    assert np.abs(diff[:, 4]).max() <= np.abs(e).max() / np.abs(hdot).min() * 1.05


def direct(system, D, outputs):
    """The neural-event system integrated from each displaced state to h = 0 (heyoka, its
    own terminal event on the same event expression), independent of the ETT machinery."""
    ta = hy.taylor_adaptive(system.ode, system.x0, pars=system.par_values,
                            t_events=[hy.t_event(system.event, direction=hy.event_direction.negative)])
    out = []
    for d in D:
        ta.state[:] = system.x0 + d
        ta.time = system.t0
        ta.reset_cooldowns()
        assert int(ta.propagate_until(10.0)[0]) == -1
        out.append([ta.time if o == "t" else ta.state[system.state_names.index(o)] for o in outputs])
    return np.array(out)


@pytest.mark.parametrize("order,method", [(2, "directional"), (4, "directional"), (2, "multivariate")])
def test_neural_event_map_error_shrinks_like_s_to_the_k_plus_1(order, method):
    case = load_case(NEURAL)
    case.model.expansion.order = order
    system = build_system(case)
    m = expand(system, method=method)
    rng = np.random.default_rng(11)
    dirs = rng.normal(size=(6, 4))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    # the smallest error stays well above the ~1e-15 integration noise floor
    scales = {2: [1e-2, 5e-3, 2.5e-3, 1.25e-3], 4: [4e-2, 2e-2, 1e-2, 5e-3]}[order]
    errors = [np.abs(m.evaluate(dirs * s) - direct(system, dirs * s, m.outputs)).max() for s in scales]
    p = np.polyfit(np.log(scales), np.log(errors), 1)[0]
    # the leading neglected term is O(s^(k+1)); the next one bends the fit by a few tenths
    assert order + 1 - 0.35 <= p <= order + 1 + 0.6, (p, errors)


def test_both_engines_give_the_same_neural_etts(maps):
    """directional and multivariate expansions of the neural event: the same coefficients
    (1e-10 of each output's largest coefficient: the engines' measured agreement is ~1e-12)."""
    _, sn, mn, _ = maps
    mm = expand(sn, method="multivariate")
    scale = np.abs(mn.coefficients).max(axis=1, keepdims=True)
    assert np.all(np.abs(mm.coefficients - mn.coefficients) <= 1e-10 * scale)


def test_monte_carlo_stops_on_the_network_zero(maps):
    """`simulate` (validate's Monte Carlo): every sample reaches the event, h = 0 there by an
    independent numpy forward pass (1e-12: heyoka's event root is exact to a few ulp of t,
    times |dh/dt| ~ 1), and the order-4 map agrees with the samples to its truncation."""
    neural, sn, mn, _ = maps
    D = deviations(64, 2)
    out, hit = simulate(sn.problem, D)
    assert hit.all()
    assert np.abs(h_numpy(neural, out[:, :2])).max() < 1e-12
    # the truncation of the order-4 map at these draws (up to ~3 sigma of 0.01): measured 1.8e-5
    assert np.abs(mn.evaluate(D) - out).max() < 5e-5


def test_validate_and_propagate_run_on_the_neural_event(tmp_path):
    """The CLI end to end: expand, propagate (moments) and validate (Monte Carlo) exit 0."""
    from cli_harness import run

    ett = tmp_path / "n.ett.h5"
    r = run("expand", NEURAL, "-o", ett, "-q")
    assert r.exit_code == 0, r.output
    r = run("propagate", ett, "-q")
    assert r.exit_code == 0, r.output
    r = run("validate", NEURAL, ett, "-n", "400", "-q")
    assert r.exit_code == 0, r.output
    assert "400 reached the event" in r.output



def test_a_network_in_a_switching_function_the_event_of_a_switched_problem(tmp_path):
    """Switched problems take their event from a control's switching function: a network there
    works the same way (expand composes the segments; validate's Monte Carlo switches on the
    network's zero). The Monte Carlo agrees with the order-3 map to its truncation."""
    import json

    import yaml

    from cli_harness import run
    from ettcli.model.networks import save_weights

    rng = np.random.default_rng(3)
    save_weights(tmp_path / "h.h5", [(rng.normal(size=(8, 2)), rng.normal(size=8)), (rng.normal(size=(1, 8)), [0.0])])
    case = {"name": "switched", "state": ["x", "v"], "parameters": {"a": 1.0},
            "networks": {"h": {"inputs": ["x", "v"], "hidden": [8], "outputs": 1, "activation": "tanh",
                               "weights": "h.h5"}},
            "controls": {"u": {"switching_function": "0.5 - x + 0.05*h[0]", "when_positive": "a",
                               "when_negative": 0.0}},
            "dynamics": {"x": "v", "v": "u - 0.2*v"}, "initial_state": {"x": 0.0, "v": 0.1},
            "event": {"switch": "u", "occurrence": 1, "t_max": 10.0},
            "expansion": {"variables": ["x", "v"], "order": 3},
            "uncertainty": {"x": {"distribution": "normal", "std": 0.01}, "v": {"distribution": "normal", "std": 0.01}}}
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(case))
    r = run("expand", p, "-o", tmp_path / "s.ett.h5", "-q")
    assert r.exit_code == 0, r.output
    r = run("validate", p, tmp_path / "s.ett.h5", "-n", "200", "--json-file", tmp_path / "v.json", "-q")
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "v.json").read_text())
    assert res["missed"] == 0
    # measured ~7e-7 at these 2-3 sigma draws of 0.01 (order 3: the truncation ~ s^4 x the jets)
    assert max(res["max_abs_error"]) < 1e-5


@pytest.mark.parametrize("edit,words", [
    (lambda c: c["event"].update(expression="h[1]"), ["networks.h", "h[1] is out of range", "h[0]..h[0]"]),
    (lambda c: c["event"].update(expression="h"), ["networks", "without an index", "h[0]"]),
    (lambda c: c["networks"]["h"].update(weights="nope.h5"), ["networks.h.weights", "nope.h5", "not found"]),
    (lambda c: c["networks"]["h"].pop("weights"), ["networks.h.weights", "missing", "ett train"]),
])
def test_bad_networks_in_the_event_are_one_line_errors(tmp_path, edit, words):
    """A network the event uses is checked like one in the dynamics (exit 2, the YAML path)."""
    import shutil

    import yaml

    from cli_harness import assert_bad_input

    c = yaml.safe_load(NEURAL.read_text())
    (tmp_path / "weights").mkdir()
    shutil.copy(NEURAL.parent / "weights" / "sphere.h5", tmp_path / "weights" / "sphere.h5")
    c.pop("training")
    edit(c)
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(c))
    assert_bad_input(["expand", p, "-o", tmp_path / "o.ett.h5"], 2, words, outputs=[tmp_path / "o.ett.h5"])

# --------------------------------------------------------------------------- the comet's altitude network
COMET = CASES / "comet_67p"
#: the committed altitude network's errors against the mesh (m), as README.md states them: the
#: output of `python cases/comet_67p/manifold_fit.py` (4000 points, seed 7), rounded up
COMET_FIT = {"max": 52.0, "rms": 12.0, "level_max": 46.0, "level_rms": 21.5}


def _comet_fit(points, seed=7):
    import runpy

    return runpy.run_path(str(COMET / "manifold_fit.py"))["fit_errors"](points, seed)


def test_comet_altitude_network_against_the_mesh_quick():
    """The committed altitude network against the mesh's exact signed distance, on 400 points
    of the region and the 250 m level set (the README's full numbers: the slow test below)."""
    r = _comet_fit(400)
    assert r["rms"] < COMET_FIT["rms"] * 1.5 and r["max"] < COMET_FIT["max"]
    assert r["level_rms"] < COMET_FIT["level_rms"] * 1.5 and r["level_max"] < COMET_FIT["level_max"]


@pytest.mark.slow
def test_comet_altitude_network_against_the_mesh():
    """`python cases/comet_67p/manifold_fit.py` (4000 points, seed 7): the README's numbers."""
    r = _comet_fit(4000)
    assert r["points"] == 4000
    for k, v in COMET_FIT.items():
        assert r[k] <= v, (k, r[k], v)


@pytest.mark.slow
def test_comet_neural_event_expands_and_meets_its_monte_carlo(tmp_path):
    """`ett expand` on cases/comet_67p/manifold.yaml (mascon gravity, event: the altitude
    network's zero, descending), then `ett propagate` and `ett validate -n 800` (the Monte
    Carlo of the full system, each sample stopped on the network's zero): the nominal event
    point is on the network's zero (numpy forward pass) and within the fit's level-set error of
    250 m above the mesh; the order-2 map matches the samples to the README's numbers."""
    import json

    from cli_harness import run
    from ettcli import read_ett
    from ettcli.model.polyhedron import load_mesh
    from ettcli.generators.sampled import signed_distance

    ett, js = tmp_path / "c.ett.h5", tmp_path / "v.json"
    r = run("expand", COMET / "manifold.yaml", "-o", ett, "-q")
    assert r.exit_code == 0, r.output
    m = read_ett(ett)
    case = load_case(COMET / "manifold.yaml")
    spec = case.model.networks["h"]
    layers = load_weights(spec, case.resolve(spec.weights), "h")
    x = m.nominal_outputs[:3]
    assert abs(numpy_forward(spec, layers, x[None])[0, 0]) < 1e-12
    mesh = load_mesh(COMET / "shape" / "vertices.csv", COMET / "shape" / "triangles.csv")
    alt = signed_distance(mesh, x[None])[0]
    assert abs(alt - 250.0) < COMET_FIT["level_max"], alt
    assert abs(m.nominal_outputs[-1] - 1841.7) < 0.1  # the README's event time and place
    np.testing.assert_allclose(x, [-559.0, -2086.1, 1280.8], atol=0.1)
    r = run("propagate", ett, "-q")
    assert r.exit_code == 0, r.output
    r = run("validate", COMET / "manifold.yaml", ett, "-n", "800", "--json-file", js, "-q")
    assert r.exit_code == 0, r.output
    res = json.loads(js.read_text())
    err = dict(zip(m.outputs, res["max_abs_error"]))
    # README: 12.3 mm in position, 7.2e-6 m/s in velocity, 7.8 ms in time (order 2 over +-25 m)
    assert max(err["x"], err["y"], err["z"]) < 0.02 and max(err["vx"], err["vy"], err["vz"]) < 1e-5
    assert err["t"] < 0.02
