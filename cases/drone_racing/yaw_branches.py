"""The yaw branches of the energy-optimal data, and the one the closed loop flies.

case.yaml's optimal-control problem leaves the yaw free at the gate, and its optima cross the
gate turned side-on, by about +90 or -90 deg, the sign depending on the start. This prints

1. the final yaw of every trajectory of an ``ett generate`` file (``data/optimal.h5``): how
   many end below -60 deg, between, and above +60 deg, and the mean start of each side;
2. along a line of starts (``sub_box_errors.py --scan``'s: from a sub-box's centre through
   one of its corners, ``s`` = 0..2, in fractions of the ETT box), the optimal problem's final
   yaw (case.yaml's collocation, solved cold from each start) against the yaw at the gate
   crossing of the closed loop (gate.yaml, closed_loop.py's heyoka flights).

Usage: ``python cases/drone_racing/yaw_branches.py [--data cases/drone_racing/data/optimal.h5]
[--centre -0.875 --half 0.02 --signs 1,-1,-1,1,-1,-1 --points 9]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BOX = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])  # the ETT box's half-widths: x, y, z (m), vx, vy, vz (m/s)


def final_yaw_branches(path: Path | str, side_deg: float = 60.0) -> dict:
    """Counts of trajectories whose final yaw is below ``-side_deg``, between, above
    ``side_deg``, and the mean initial (x, y, z, vx, vy, vz) of the two sides."""
    import h5py

    with h5py.File(path, "r") as f:
        names = json.loads(f.attrs["states"])
        ipsi = names.index("psi")
        first, last = [], []
        for key in sorted(f["trajectories"], key=int):
            x = f["trajectories"][key]["states"]
            first.append(x[0, :6])
            last.append(float(x[-1, ipsi]))
    psi_f, x0 = np.degrees(np.array(last)), np.array(first)
    neg, pos = psi_f < -side_deg, psi_f > side_deg
    return {"trajectories": int(len(psi_f)), "below": int(neg.sum()), "between": int((~neg & ~pos).sum()),
            "above": int(pos.sum()), "mean_start_below": x0[neg].mean(axis=0).tolist() if neg.any() else None,
            "mean_start_above": x0[pos].mean(axis=0).tolist() if pos.any() else None}


def along_line(centre: float, half: float, signs, points: int = 9, weights=None) -> list[dict]:
    """The optimal final yaw and the closed loop's crossing yaw (deg) from the starts
    ``nominal + (centre + s half signs) * BOX`` for ``s`` in [0, 2]; ``weights``: network N's
    file (default gate.yaml's)."""
    import sys

    from ettcli import build_system, load_case
    from ettcli.io.case import override_weights
    from ettcli.generators.collocation import HermiteSimpson, collocation_spec

    sys.path.insert(0, str(HERE))
    from closed_loop import fly

    gate = load_case(HERE / "gate.yaml")
    override_weights(gate, [f"N={weights}"] if weights is not None else None, "weights")
    system = build_system(gate)
    ocp = load_case(HERE / "case.yaml")
    hs = HermiteSimpson(ocp, collocation_spec(ocp))
    ipsi = system.state_names.index("psi")
    ss = np.linspace(0.0, 2.0, points)
    X0 = np.tile(system.x0, (points, 1))
    X0[:, :6] += (centre + ss[:, None] * half * np.asarray(signs, dtype=float)) * BOX
    crossings = fly(system, X0, float(gate.model.event.t_max), tol=1e-12)
    rows = []
    for s, x0, cr in zip(ss, X0, crossings):
        sol = hs.solve(x0)
        rows.append({"s": float(s), "optimal_ok": bool(sol.ok), "optimal_final_yaw_deg": float(np.degrees(sol.x[-1, ipsi])),
                     "closed_loop_yaw_deg": float(np.degrees(cr[ipsi])), "closed_loop_y": float(cr[1]),
                     "closed_loop_z": float(cr[2])})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(HERE / "data" / "optimal.h5"))
    ap.add_argument("--centre", type=float, default=-0.875)
    ap.add_argument("--half", type=float, default=0.02)
    ap.add_argument("--signs", default="1,-1,-1,1,-1,-1")
    ap.add_argument("--points", type=int, default=9)
    ap.add_argument("--weights", default=None,
                    help="network N's weights (default: gate.yaml's; the README's line: weights/gcnet_gate.h5)")
    a = ap.parse_args()
    b = final_yaw_branches(a.data)
    print(f"{a.data}: final yaw of {b['trajectories']} optimal trajectories: {b['below']} below -60 deg, "
          f"{b['between']} between, {b['above']} above +60 deg")
    for side in ("below", "above"):
        if b[f"mean_start_{side}"] is not None:
            print(f"  mean start of those {side}: (x, y, z, vx, vy, vz) = "
                  f"({', '.join(f'{v:+.2f}' for v in b[f'mean_start_{side}'])})")
    signs = [float(v) for v in a.signs.split(",")]
    print(f"along the line from the sub-box centre {a.centre} through its corner {a.signs} (half {a.half}):")
    for r in along_line(a.centre, a.half, signs, a.points, a.weights):
        print(f"  s {r['s']:4.2f}  optimal final yaw {r['optimal_final_yaw_deg']:+7.1f} deg"
              f"{'' if r['optimal_ok'] else ' (not solved)'}   closed loop at the gate: yaw "
              f"{r['closed_loop_yaw_deg']:+7.1f} deg, y {r['closed_loop_y']:+.4f} m, z {r['closed_loop_z']:+.4f} m",
              flush=True)


if __name__ == "__main__":
    main()
