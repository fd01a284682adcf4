"""ett's automatic domain splitting against daceypy's ADS integrator (issue 15, item 5).

The same problem for both: the pendulum ``theta'' = -sin(theta)`` from the box
``theta0 in 1.4 +- 0.8, omega0 in +-0.3`` (uniform) to the fixed time ``T``, order-4 maps, the
same absolute tolerance on the truncation error of ``(theta, omega)`` at ``T``. daceypy's ADS
splits during a Runge-Kutta 7(8) integration in differential algebra (Wittig et al. 2015); ett
expands each box at its centre with its directional jets. Reported: sub-domains, wall time
(ett cold: the first ``split_expand`` in a process with nothing built, heyoka's disk cache off;
warm: again, the integrators built, as for the second ``ett expand`` of a case), and the max
error against direct integration (heyoka at machine precision) at random points of every box.
Also the cost of a sub-domain after the first against a warm single ``expand`` of the same
case (the issue's goal: at most 1.2x). ett runs twice, with the default jet integrator
(``settings.engine.jet_integrator: extrapolation``) and with ``taylor``: on this 2-state system
the extrapolation integrator's per-call overhead dominates (a review measured the splitting
2-5x slower since it became the default).

Run: ``.venv/bin/python bench/splitting.py [--output FILE]`` (needs ``pip install daceypy``;
~2 min). The numbers in README.md ("Domain splitting") come from this script's last run,
``bench/results/splitting.md``.
"""

from __future__ import annotations

import copy
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

T = 3.0
TOL = 1e-5
ORDER = 4
BOX = {"theta": (1.4, 0.8), "omega": (0.0, 0.3)}
POINTS_PER_BOX = 8


def case_dict(jet_integrator=None):
    c = yaml.safe_load((ROOT / "cases" / "pendulum_wide" / "case.yaml").read_text())
    c = copy.deepcopy(c)
    c["name"] = "pendulum_wide_fixed_time"
    c["event"] = {"time": T}
    c["outputs"] = ["theta", "omega"]
    c["expansion"]["order"] = ORDER
    c["uncertainty"] = {k: {"distribution": "uniform", "half_width": h} for k, (_, h) in BOX.items()}
    c["settings"] = {"splitting": {"tolerance": TOL, "mode": "absolute", "max_depth": 16, "max_boxes": 1024}}
    if jet_integrator is not None:
        c["settings"]["engine"] = {"jet_integrator": jet_integrator}
    return c


class Oracle:
    """Direct integration to T with heyoka (tolerance eps), one integrator reset per point."""

    def __init__(self):
        import heyoka as hy

        th, om = hy.make_vars("theta", "omega")
        self.ta = hy.taylor_adaptive([(th, om), (om, -hy.sin(th))], [1.4, 0.0])

    def __call__(self, x0):
        out = []
        for p in x0:
            self.ta.time = 0.0
            self.ta.state[:] = p
            self.ta.propagate_until(T)
            out.append(self.ta.state.copy())
        return np.array(out)


def run_ett(oracle, rng, jet_integrator=None):
    import tempfile

    from ettcli import build_system, load_case
    from ettcli.engine.cache import IntegratorCache
    from ettcli.engine.expansion import expand_problem
    from ettcli.model.problem import problem_from_case
    from ettcli.splitting.split import split_expand

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "case.yaml"
        p.write_text(yaml.safe_dump(case_dict(jet_integrator)))
        case = load_case(p)
    system = build_system(case)
    cache = IntegratorCache(enabled=False)  # in-memory: built once per process
    t = time.perf_counter()
    split_expand(system, cache)  # cold: every integrator built here, the corner checks' too
    cold = time.perf_counter() - t
    t = time.perf_counter()
    expand_problem(system, problem_from_case(system), cache, None, "directional")
    first = time.perf_counter() - t
    warm = []
    for _ in range(5):
        t = time.perf_counter()
        expand_problem(system, problem_from_case(system), cache, None, "directional")
        warm.append(time.perf_counter() - t)
    t = time.perf_counter()
    pm = split_expand(system, cache)
    wall = time.perf_counter() - t
    nominal = pm.nominal_inputs
    worst = 0.0
    for i, b in enumerate(pm.boxes):
        z = b.lo + (b.hi - b.lo) * rng.uniform(size=(POINTS_PER_BOX, len(b.lo)))
        dev = pm.c + z @ pm.A.T
        pred = pm.sub_map(i).evaluate(dev - (b.nominal_inputs - nominal))
        worst = max(worst, float(np.abs(pred - oracle(nominal + dev)).max()))
    per_box = float(np.median(pm.attrs["splitting"]["seconds_per_box"][1:]))
    # what a sub-domain adds to its expansion: the error estimate and the corner checks
    from ettcli.montecarlo.simulate import simulate
    from ettcli.splitting.piecewise import box_error
    from ettcli.splitting.split import corner_points

    b = pm.boxes[len(pm.boxes) // 2]
    dc = pm.c[None, :] + corner_points(b) @ pm.A.T
    t = time.perf_counter()
    for _ in range(20):
        box_error(b.coefficients, pm.basis, pm.A, b.half)
        simulate(system, problem_from_case(system), dc, cache=cache, batch=4, threads=1)
    extra = (time.perf_counter() - t) / 20
    expansions = 2 * len(pm.boxes) - 1  # every split expands both halves
    return {"boxes": len(pm.boxes), "wall_s": wall, "cold_s": cold, "expansions": expansions,
            "max_error": worst, "first_build_s": first,
            "warm_expand_s": float(np.median(warm)), "per_box_s": per_box, "extra_s": extra}


def _daceypy_info_messages_are_not_errors():
    """daceypy raises on every DACE message, informational ones included; DACE C++ only throws
    from severity 6 up. Its ADS stops on "inaccurate estimate" (DACE code 163, severity 1, which
    daceypy's table labels "Truncation order too high") as soon as a patch's map has too few
    nonzero orders to fit, e.g. a linear box right after a split. Here severity-1 messages are
    cleared, as in DACE C++; everything else still raises."""
    from daceypy import _DACEException, core

    raw = core.DAlib.daceEstimate

    def estimate(*args):
        res = raw(*args)
        if core.GetError():
            if core.GetErrorX() <= 1:
                core.ClearError()
            else:
                raise _DACEException.DACEException
        return res

    core.Estimate = estimate


def run_daceypy(oracle, rng):
    import daceypy
    from daceypy import ADS, ADSintegrator, DA, array

    _daceypy_info_messages_are_not_errors()

    DA.init(ORDER, 2)
    DA.setEps(1e-16)

    class Pendulum(ADSintegrator):
        def f(self, x, t):
            return array([x[1], -x[0].sin()])

    prop = Pendulum()
    prop.loadTime(0.0, T)
    prop.loadTol(20e-13, 1e-13)  # as daceypy's ADS examples: RK78 at ~1e-13
    prop.loadStepSize()
    prop.loadADSopt(TOL, 100)
    x0 = array([BOX["theta"][0] + BOX["theta"][1] * DA(1), BOX["omega"][0] + BOX["omega"][1] * DA(2)])
    import contextlib
    import io

    t = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # daceypy prints a line per split
        out = prop.propagate([ADS(x0, [])], 0.0, T)
    wall = time.perf_counter() - t
    worst = 0.0
    half = np.array([BOX["theta"][1], BOX["omega"][1]])
    mid = np.array([BOX["theta"][0], BOX["omega"][0]])
    for st in out:
        patch = st.ADSPatch
        for _ in range(POINTS_PER_BOX):
            u = rng.uniform(-1.0, 1.0, 2)
            x_init = np.array(patch.box.eval(u.tolist()), dtype=float)  # the initial state
            pred = np.array(patch.manifold.eval(u.tolist()), dtype=float)
            worst = max(worst, float(np.abs(pred - oracle(x_init[None, :])[0]).max()))
        assert np.all(np.abs(x_init - mid) <= half * (1 + 1e-12))
    breached = sum(1 for st in out if st._breachTime >= 0)
    return {"boxes": len(out), "wall_s": wall, "max_error": worst, "breached": breached,
            "version": getattr(daceypy, "__version__", "?")}


def main():
    import argparse
    import os
    import subprocess

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", type=Path, default=ROOT / "bench" / "results" / "splitting.md")
    a = ap.parse_args()
    from ettcli.engine.cache import disable_heyoka_disk_cache

    disable_heyoka_disk_cache()  # cold means compiled here, not fetched from ~/.cache/heyoka
    load = os.getloadavg()
    oracle = Oracle()
    runs = {v: run_ett(oracle, np.random.default_rng(1), v) for v in ("extrapolation", "taylor")}
    d = run_daceypy(oracle, np.random.default_rng(2))
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "?"
    lines = [f"pendulum to t = {T}, box theta0 1.4 +- 0.8, omega0 +- 0.3, order {ORDER}, tolerance {TOL:g} (absolute); "
             f"commit {commit}, load average at the start {load[0]:.1f}"]
    for v, e in runs.items():
        lines.append(f"  ett ({v:13s}): {e['boxes']:4d} boxes ({e['expansions']} expansions), {e['wall_s']:.3f} s warm, "
                     f"{e['cold_s']:.2f} s cold; max error {e['max_error']:.2e}; daceypy / ett "
                     f"{d['wall_s'] / e['wall_s']:.1f}x warm, {d['wall_s'] / e['cold_s']:.1f}x cold; per sub-domain "
                     f"{1e3 * e['per_box_s']:.2f} ms vs a warm expand {1e3 * e['warm_expand_s']:.2f} ms "
                     f"({e['per_box_s'] / e['warm_expand_s']:.2f}x; error estimate + 4 corner checks "
                     f"{1e3 * e['extra_s']:.2f} ms)")
    lines.append(f"  daceypy {d['version']}: {d['boxes']:4d} boxes, {d['wall_s']:.3f} s, max error {d['max_error']:.2e} "
                 f"({d['breached']} boxes at its split limit)")
    text = "\n".join(lines)
    print(text)
    a.output.parent.mkdir(parents=True, exist_ok=True)
    a.output.write_text("```\n" + text + "\n```\n")


if __name__ == "__main__":
    main()
