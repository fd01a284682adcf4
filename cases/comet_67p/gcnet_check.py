"""The cloned G&CNET against its optimal examples: ``python cases/comet_67p/gcnet_check.py OUT.json``.

1. Validation error on the arcs held out of training (``weights/gc.h5.train.json``'s
   ``validation_groups``): the throttle ``u = sigmoid(gc[0])`` against BGOE's ``u*`` and the
   angle between ``gc[1:4]`` and BGOE's unit direction ``i*``.
2. Closed loop: from the first point (3000 s before touchdown) of each held-out arc that ran
   its full duration, the network flies the lander in the case's 2,973-mascon field
   (``landing.yaml``'s dynamics) until it descends through a landing gate 5 m above the site's
   tangent plane (``height = 5``); the landing error is the lateral distance there from the
   site's normal line, with the speed. (Not the plane itself: the cloned law slows to mm/s in
   the last metres - BGOE's arcs end at rest - and can take hours for them.)

The closed loop is ``ettcli.simulate`` on a touchdown variant of ``landing.yaml`` (the same
dynamics, the event ``height = 0``, all 7 states as inputs), written to a temporary folder
with absolute paths to the case's field and weights.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
TARGET = np.array([-573.194, -1823.624, 1086.907])
STATES = ["x", "y", "z", "vx", "vy", "vz", "m"]
GATE = 5.0  # m above the site's tangent plane: the closed loop's landing gate


def held_out_arcs(data=HERE / "data" / "bgoe.h5", summary=HERE / "weights" / "gc.h5.train.json"):
    """{arc id: (inputs (k, 7), outputs (k, 4))} of the arcs the training held out (row 0 is tf)."""
    import h5py

    groups = json.loads(Path(summary).read_text())["validation_groups"]
    with h5py.File(data, "r") as f:
        a = f["arc"][()]
        X, Y = f["inputs"][()], f["outputs"][()]
    return {g: (X[a == g], Y[a == g]) for g in groups}


def network(case_file=HERE / "landing.yaml"):
    """(spec, layers) of the case's G&CNET."""
    from ettcli.io.case import load_case
    from ettcli.model.networks import load_weights

    case = load_case(case_file)
    spec = case.model.networks["gc"]
    return spec, load_weights(spec, case.resolve(spec.weights), "networks.gc.weights")


def validation_errors(arcs: dict) -> dict:
    """Throttle and direction errors of the network on the held-out arcs' pairs."""
    from ettcli.model.networks import numpy_forward

    spec, layers = network()
    X = np.concatenate([v[0] for v in arcs.values()])
    Y = np.concatenate([v[1] for v in arcs.values()])
    out = numpy_forward(spec, layers, X)
    u = 1.0 / (1.0 + np.exp(-out[:, 0]))
    d = out[:, 1:4] / np.linalg.norm(out[:, 1:4], axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(d * Y[:, 1:4], axis=1), -1, 1)))
    du = u - Y[:, 0]
    # near the target the optimal direction is no function of the state: every arc ends there
    # at rest with its own final costates (random), so pairs within 100 m are reported apart
    far = np.linalg.norm(X[:, :3] - TARGET, axis=1) > 100.0
    res = {"arcs": len(arcs)}
    for key, sel in (("all", np.ones(len(X), bool)), ("beyond_100m", far)):
        res[key] = {"pairs": int(sel.sum()), "throttle_rms": float(np.sqrt(np.mean(du[sel] ** 2))),
                    "throttle_max": float(np.abs(du[sel]).max()),
                    "direction_rms_deg": float(np.sqrt(np.mean(ang[sel] ** 2))),
                    "direction_max_deg": float(ang[sel].max())}
    return res


def touchdown_problem(tmp: Path, nominal: np.ndarray):
    """landing.yaml with the event at the site's tangent plane and all 7 states as inputs."""
    import ettcli

    data = yaml.safe_load((HERE / "landing.yaml").read_text())
    data["name"] = "comet_67p_touchdown"
    data["gravity"]["file"] = str(HERE / data["gravity"]["file"])
    data["networks"]["gc"]["weights"] = str(HERE / data["networks"]["gc"]["weights"])
    data["networks"].pop("h", None)  # the 250 m manifold: the touchdown gate does not use it
    data["event"] = {"expression": f"height - {GATE}", "direction": "decreasing", "t_max": 6000.0}
    data["expansion"] = {"variables": STATES, "order": 1}
    data["initial_state"] = dict(zip(STATES, map(float, nominal)))
    data.pop("uncertainty", None)
    path = tmp / "touchdown.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return ettcli.load_problem(path)


NORMAL = np.array([-0.2791, -0.4385, 0.8543])


def steep_starts(arcs: dict, full: int = 150, elevation: float = 40.0) -> np.ndarray:
    """The first points of the full-length arcs that start at least ``elevation`` degrees above
    the site's horizon: shallower arcs can cross the body itself where the surface rises above
    the site's tangent plane (BGOE's region is that plane), and neither BGOE nor this check
    knows the real surface yet (the neural altitude manifold, item 5)."""
    out = []
    for v in arcs.values():
        if len(v[0]) >= full:
            d = v[0][-1, :3] - TARGET
            if d @ NORMAL >= np.sin(np.radians(elevation)) * np.linalg.norm(d):
                out.append(v[0][-1])
    return np.array(out)


def closed_loop(arcs: dict, limit: int | None = None) -> dict:
    """Fly the network from the first point of each steep full-length held-out arc to the gate."""
    starts = steep_starts(arcs)[:limit]
    return fly(starts)


def fly(starts: np.ndarray) -> dict:
    """Closed-loop flights from ``starts`` (k, 7) to the landing gate."""
    import ettcli

    with tempfile.TemporaryDirectory() as tmp:
        pb = touchdown_problem(Path(tmp), starts[0])
        out, hit = ettcli.simulate(pb, starts - starts[0], batch=1)
    names = pb.outputs
    r = out[:, [names.index(s) for s in ("x", "y", "z")]]
    v = out[:, [names.index(s) for s in ("vx", "vy", "vz")]]
    d = r - TARGET
    miss = np.linalg.norm(d - np.outer(d @ NORMAL, NORMAL), axis=1)  # lateral: from the site's normal line
    speed = np.linalg.norm(v, axis=1)
    ok = hit & np.isfinite(miss)
    res = {"starts": int(len(starts)), "gate_m": GATE, "reached_gate": int(ok.sum()),
           "start_distance_median_m": float(np.median(np.linalg.norm(starts[:, :3] - TARGET, axis=1)))}
    if ok.any():  # none reaching the gate is a result too (0 of N), not a crash
        res.update({"miss_median_m": float(np.median(miss[ok])), "miss_max_m": float(miss[ok].max()),
                    "speed_median_m_s": float(np.median(speed[ok])), "speed_max_m_s": float(speed[ok].max()),
                    "time_median_s": float(np.median(out[ok, names.index("t")]))})
    return res


STARTS = HERE / "held_out_starts.csv"


def write_starts(arcs: dict, path: Path = STARTS) -> None:
    """The steep held-out starts with their arc ids, for tests that have no BGOE file."""
    from ettcli.atomic import atomic_path

    S = steep_starts(arcs)
    ids = [k for k, v in arcs.items() if len(v[0]) >= 150 and any(np.array_equal(v[0][-1], s) for s in S)]
    hdr = ("# first points (3000 s before touchdown) of the held-out BGOE arcs that start >= 40 deg above the site's "
           "horizon\n# (cases/comet_67p/gcnet_check.py --write-starts; data/bgoe.h5 from gcnet.yaml's generator, "
           "seed 1; weights/gc.h5.train.json's validation_groups)\narc,x,y,z,vx,vy,vz,m")
    with atomic_path(path, force=True) as tmp:
        np.savetxt(tmp, np.c_[ids, S], delimiter=",", fmt=["%d"] + ["%.17g"] * 7, header=hdr, comments="")


def read_starts(path: Path = STARTS) -> tuple[np.ndarray, np.ndarray]:
    """(arc ids, starts (k, 7)) from held_out_starts.csv."""
    t = np.loadtxt(path, delimiter=",", comments="#", skiprows=3, ndmin=2)
    return t[:, 0].astype(int), t[:, 1:]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--limit", type=int, default=None, help="at most this many closed-loop starts")
    ap.add_argument("--write-starts", action="store_true", help="also write held_out_starts.csv (the test's starts)")
    a = ap.parse_args(argv)
    arcs = held_out_arcs()
    if a.write_starts:
        write_starts(arcs)
    res = {"validation": validation_errors(arcs), "closed_loop": closed_loop(arcs, a.limit)}
    from ettcli.atomic import atomic_path

    with atomic_path(a.out, force=True) as tmp:
        Path(tmp).write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
