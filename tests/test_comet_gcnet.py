"""The comet case's cloned G&CNET (issue 13, item 4) flown in the 2,973-mascon field.

The closed loop starts from the first points of BGOE arcs that training held out
(cases/comet_67p/held_out_starts.csv; the 23 that start >= 40 deg above the site's horizon)
and must reach the landing gate 5 m above the site within the stated error. The bounds are
the measured ones with a margin (README, results): all 23 reach the gate, with lateral miss
<= 29.9 m and speed <= 0.147 m/s (the committed network, trained with the pinned kernels).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "comet_67p"

MISS_M = 40.0  # lateral miss at the gate: measured <= 29.9 m (31 m for the networks before the kernel pin)
SPEED_M_S = 0.2  # speed at the gate: measured <= 0.147 m/s (0.162 m/s for the networks before the pin)


def _check():
    spec = importlib.util.spec_from_file_location("comet_gcnet_check", CASE / "gcnet_check.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["comet_gcnet_check"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_cloned_closed_loop_lands_from_held_out_starts_fast():
    """The first six held-out starts (about 10 s, most of it compiling the field and the network),
    arcs 271 and 565 among them (from these two the network cloned from the data with 15 cut arcs
    hovered above the gate past t_max): the flights are deterministic, so all six must reach it."""
    g = _check()
    ids, starts = g.read_starts()
    r = g.fly(starts[:6])
    assert r["reached_gate"] == 6, r
    assert r["miss_max_m"] < MISS_M and r["speed_max_m_s"] < SPEED_M_S, r


@pytest.mark.slow
def test_cloned_closed_loop_lands_from_all_held_out_starts():
    g = _check()
    ids, starts = g.read_starts()
    r = g.fly(starts)
    assert r["starts"] == 23 and r["reached_gate"] == 23, r
    assert r["miss_max_m"] < MISS_M and r["speed_max_m_s"] < SPEED_M_S, r


def test_network_maps_outputs_to_a_unit_direction_and_a_throttle():
    """landing.yaml's control is sigmoid(gc[0]) and gc[1:4] normalised (regularised by 1e-3
    under the root): checked against numpy on the committed weights at the held-out starts."""
    import heyoka as hy

    from ettcli import build_system, load_case
    from ettcli.model.networks import load_weights, numpy_forward

    case = load_case(CASE / "landing.yaml")
    system = build_system(case)
    spec = case.model.networks["gc"]
    layers = load_weights(spec, case.resolve(spec.weights), "gc")
    _, starts = _check().read_starts()
    out = numpy_forward(spec, layers, starts)
    u = 1.0 / (1.0 + np.exp(-out[:, 0]))
    a = 0.05 * u / (starts[:, 6] * np.sqrt(np.sum(out[:, 1:4] ** 2, axis=1) + 1e-3))
    mdot = -0.05 * u / (300.0 * 9.80665)
    cf = hy.cfunc(system.rhs, vars=system.state_vars, compact_mode=True)
    pars = system.par_values[:cf.nparams]  # the event's altitude network's weights come after the rhs's
    rhs = cf(np.ascontiguousarray(starts.T), pars=np.repeat(pars[:, None], len(starts), 1)).T
    np.testing.assert_allclose(rhs[:, 6], mdot, rtol=1e-12)  # the mass flow is the throttle's
    # the thrust acceleration: v' minus the mascon sum (numpy) and the frame's terms
    M = np.loadtxt(CASE / "shape" / "mascons.csv", delimiter=",", skiprows=1)
    r, v = starts[:, :3], starts[:, 3:6]
    dr = r[:, None, :] - M[None, :, :3]
    g = -np.sum(M[None, :, 3:4] * dr / np.linalg.norm(dr, axis=2, keepdims=True) ** 3, axis=1)
    w = np.array([0.0, 0.0, 1.4070739290181356e-4])
    frame = -2 * np.cross(w, v) - np.cross(w, np.cross(w, r))
    thrust = rhs[:, 3:6] - g - frame
    # |g| ~ 1e-4 m/s^2 summed in a different order than heyoka: ~1e-16 absolute; the thrust ~1e-4
    np.testing.assert_allclose(thrust, a[:, None] * out[:, 1:4], rtol=1e-9, atol=1e-17)
    assert np.all((u > 0) & (u < 1))


@pytest.mark.slow
def test_certificate_probability_agrees_with_monte_carlo_on_independent_samples(tmp_path):
    """The requirement |v_rel| <= 0.5 m/s at the neural 250 m manifold: ``propagate``'s
    probability (the order-4 map, 200,000 samples, seed 1) lies within the 99.9% Clopper-Pearson interval
    of a Monte Carlo of the full closed loop on other draws (``validate``, 1,000 samples, seed 2),
    and so does the map's 99% quantile of |v_rel| within the Monte Carlo's 99.9% order-statistic
    interval. Every draw meets the requirement (both P are 1), so that comparison alone could not
    fail; P(|v_rel| <= 0.43 m/s), near the median (measured: map 0.684, MC 0.669), is the sharp
    one."""
    import json

    from typer.testing import CliRunner

    from ettcli.uncertainty.statistics import binomial_interval, order_statistic_ranks
    from ettcli.cli.app import app

    runner = CliRunner()
    v_rel = "sqrt(vx**2 + vy**2 + vz**2)"
    ett = tmp_path / "ett.h5"
    r = runner.invoke(app, ["expand", str(CASE / "landing.yaml"), "-o", str(ett), "-q"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["propagate", str(ett), "--samples", "200000", "--seed", "1", "--json", "-q",
                            "--prob", f"{v_rel} <= 0.5", "--prob", f"{v_rel} <= 0.43", "--quantiles", v_rel,
                            "--levels", "0.99"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    p_ett, p_mid = (p["p"] for p in res["probabilities"])
    q_ett = res["quantiles"][0]["values"][0]
    samples = tmp_path / "mc.h5"
    r = runner.invoke(app, ["validate", str(CASE / "landing.yaml"), str(ett), "-n", "1000", "--seed", "2", "-q",
                            "--json", "--prob", f"{v_rel} <= 0.5", "--save-samples", str(samples)])
    assert r.exit_code == 0, r.output
    import h5py

    with h5py.File(samples) as f:
        outs = [s.decode() if isinstance(s, bytes) else s for s in f["outputs"][()]]
        mc, hit = f["monte_carlo"][()], f["reached"][()]
    assert hit.all()
    v = np.linalg.norm(mc[:, [outs.index(c) for c in ("vx", "vy", "vz")]], axis=1)
    n, k = len(v), int(np.sum(v <= 0.5))
    lo, hi = binomial_interval(k, n, alpha=1e-3)  # 99.9%: two checks at 95% would fail one in ten by chance
    assert lo <= p_ett <= hi, (p_ett, k, n, lo, hi)
    k_mid = int(np.sum(v <= 0.43))
    lo, hi = binomial_interval(k_mid, n, alpha=1e-3)
    assert 0.2 < k_mid / n < 0.8 and lo <= p_mid <= hi, (p_mid, k_mid, n, lo, hi)
    vs = np.sort(v)
    a, b = order_statistic_ranks(n, 0.99, alpha=1e-3)
    assert (a < 1 or vs[a - 1] <= q_ett) and (b > n or q_ett <= vs[b - 1]), (q_ett, a, b, vs[-15:])


#: the libraries' CPU-dependent choices forced the other way, as another x86-64 CPU would make them:
#: numpy without its AVX2 kernels, OpenBLAS's Sandy Bridge kernels (MKL's path is COMPATIBLE's
#: whatever the CPU, and torch's capability is pinned; heyoka's JIT targets the host and cannot
#: be steered: a run on another machine covers it)
OTHER_CPU = {"NPY_DISABLE_CPU_FEATURES": "X86_V3", "OPENBLAS_CORETYPE": "Sandybridge"}


@pytest.mark.slow
@pytest.mark.parametrize("cpu", ["native", "other-cpu"])
@pytest.mark.parametrize("case_file, weights", [("manifold.yaml", "altitude.h5"), ("gcnet.yaml", "gc.h5")])
def test_retraining_reproduces_the_committed_networks_bit_for_bit(tmp_path, case_file, weights, cpu):
    """What `make comet` on a fresh clone relies on to reproduce the README's table: the training
    data regenerated from the seed are the committed networks' (their SHA-256, recorded in the
    weights' summary), and `ett train` on them gives the committed weights, every bit. Torch's CPU
    kernels are pinned (ettcli/torch_kernels.py), so this should hold on any x86-64 machine with
    AVX2 and the pinned torch; before the pin, the G&CNET retrained on another machine differed
    by up to 0.25 in its weights. ``other-cpu`` runs both commands with the libraries' CPU
    choices forced elsewhere (OTHER_CPU); a run on another machine is the full check (the
    networks were trained on a 2-core AMD EPYC, AVX2)."""
    import hashlib
    import json
    import shutil
    import subprocess

    import h5py

    summary = json.loads((CASE / "weights" / f"{weights}.train.json").read_text())
    copy = tmp_path / "comet_67p"
    shutil.copytree(CASE, copy, ignore=shutil.ignore_patterns("data", "weights", "__pycache__"))
    (copy / "data").mkdir()
    data = copy / "data" / Path(summary["data_file"]).name
    ett = [sys.executable, "-m", "ettcli"]
    env = {**os.environ, **(OTHER_CPU if cpu == "other-cpu" else {})}
    subprocess.run(ett + ["generate", str(copy / case_file), "-o", str(data), "-q"], check=True, timeout=900, env=env)
    assert hashlib.sha256(data.read_bytes()).hexdigest() == summary["data_sha256"], "the regenerated data differ"
    out = tmp_path / weights
    subprocess.run(ett + ["train", str(copy / case_file), "-o", str(out), "-q"], check=True, timeout=900, env=env)

    def arrays(path):
        with h5py.File(path) as f:
            return {k: f[k][()] for k in f.keys()}

    new, old = arrays(out), arrays(CASE / "weights" / weights)
    assert new.keys() == old.keys()
    for k in old:
        np.testing.assert_array_equal(new[k], old[k], err_msg=k)
