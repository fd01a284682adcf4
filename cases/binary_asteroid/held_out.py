"""The learned Hamiltonian against the truth on the held-out arcs (step 2's check in ``make binary-asteroid``).

Each held-out arc of the training data (``learn.yaml``'s ``training.data.held_out``: arcs the
training never saw) is integrated from its first observation with heyoka's Taylor integrator
(tolerance 1e-14), once with the learned model (``--weights``: the network just trained) and
once with the plain CR3BP (the same Hamiltonian with ``s = 0``), and compared with the truth's
observations: per arc, the largest position error over its 57 minutes, in metres. Prints the
median and the largest over the arcs and writes them as JSON (``--json-file``).

Usage: ``python cases/binary_asteroid/held_out.py [--weights N.h5] [--json-file OUT.json]``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
LENGTH_UNIT_M = 1190.0  # learn.yaml's units: x, y, z in 1.19 km


def held_out_errors(weights: Path | None = None) -> dict:
    """Per held-out arc, the largest position error (m) of the learned model and of the CR3BP."""
    import heyoka as hy

    from ettcli import build_system, load_case
    from ettcli.io.case import training_spec
    from ettcli.training.data import load_arcs
    from ettcli.model.networks import load_weights

    case = load_case(HERE / "learn.yaml")
    over = None
    if weights is not None:
        spec = case.model.networks["N"]
        over = {"N": load_weights(spec, Path(weights), "--weights")}
    system = build_system(case, weights=over)
    data = training_spec(case).data_model("training")
    every = load_arcs(case.resolve(data.file), data, list(case.model.state), "training.data")
    arcs = [(every[i].t, every[i].x) for i in sorted(set(data.held_out))]  # held_out counts ett train's arc order
    ta = hy.taylor_adaptive(system.ode, np.zeros(system.n_states), tol=1e-14, compact_mode=True)
    learned = np.asarray(system.par_values, dtype=float)[: len(ta.pars)]
    plain = learned.copy()
    plain[system.par_names.index("s")] = 0.0  # the CR3BP: the network's term off
    out = {}
    for label, pars in (("learned", learned), ("cr3bp", plain)):
        errs = []
        for t, x in arcs:
            ta.time = float(t[0])
            ta.state[:] = x[0]
            ta.pars[:] = pars
            res = ta.propagate_grid(np.asarray(t, dtype=float))
            if res[0] != hy.taylor_outcome.time_limit:
                raise RuntimeError(f"integration stopped early: {res[0]}")
            errs.append(LENGTH_UNIT_M * np.abs(res[-1][1:, :3] - x[1:, :3]).max())
        out[label] = np.asarray(errs)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, help="the network's weights (default: learn.yaml's)")
    ap.add_argument("--json-file", type=Path, help="write the figures as JSON here")
    a = ap.parse_args()
    errs = held_out_errors(a.weights)
    summary = {label: {"arcs": int(len(e)), "median_m": float(np.median(e)), "max_m": float(e.max())}
               for label, e in errs.items()}
    def length(m: float) -> str:
        return f"{100 * m:.1f} cm" if m < 1.0 else f"{m:.2f} m"

    for label, s in summary.items():
        print(f"{label:>8s}: {s['arcs']} held-out arcs, largest position error per arc: median "
              f"{length(s['median_m'])}, largest {length(s['max_m'])}")
    if a.json_file is not None:
        a.json_file.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    sys.exit(main())
