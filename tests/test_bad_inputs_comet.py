"""Bad inputs of the ``gravity:`` case block (the comet case's mascon field), as one table.

Each row: an edit of a small valid case with a two-mascon gravity block, the exit code, the
words its one error line must contain, and the output that must not be left behind. Every
one is refused while the case loads, before any integrator is built.
"""

from __future__ import annotations

import pytest
import yaml

from cli_harness import assert_bad_input, run

MASCONS = "x,y,z,GM\n1.0,0.0,0.0,0.5\n-1.0,0.0,0.0,0.5\n"


def _case(tmp_path, edit=None, mascons=MASCONS):
    """A planar orbit about two mascons, written to tmp_path; ``edit(dict)`` breaks it."""
    (tmp_path / "m.csv").write_text(mascons)
    c = {"name": "two_mascons", "state": ["x", "y", "z", "vx", "vy", "vz"],
         "gravity": {"kind": "mascons", "file": "m.csv", "position": ["x", "y", "z"],
                     "acceleration": ["gx", "gy", "gz"], "potential": "U"},
         "dynamics": {"x": "vx", "y": "vy", "z": "vz", "vx": "gx", "vy": "gy", "vz": "gz"},
         "initial_state": {"x": 0.0, "y": 3.0, "z": 0.0, "vx": 0.5, "vy": 0.0, "vz": 0.0},
         "event": {"time": 1.0}, "expansion": {"variables": ["x"], "order": 1}}
    if edit is not None:
        edit(c)
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def _set(path, value):
    def edit(c):
        *head, last = path.split(".")
        d = c
        for k in head:
            d = d[k]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value
    return edit


ROWS = [
    # (id, edit, mascon CSV, exit code, words)
    ("file missing", _set("gravity.file", "nope.csv"), MASCONS, 2, ["gravity.file", "file not found", "nope.csv"]),
    ("three columns", None, "x,y,z\n1,0,0\n", 2, ["gravity.file", "3 columns", "x, y, z, GM"]),
    ("not numeric", None, "x,y,z,GM\n1,0,zero,1\n", 2, ["gravity.file", "not a numeric CSV"]),
    ("non-finite", None, "x,y,z,GM\n1,0,0,nan\n", 2, ["gravity.file", "row 2", "non-finite"]),
    ("GM not positive", None, "x,y,z,GM\n1,0,0,1\n2,0,0,-0.5\n", 2, ["gravity.file", "row 3", "GM = -0.5", "> 0"]),
    ("empty", None, "x,y,z,GM\n", 2, ["gravity.file", "0 rows"]),
    # no header row: its first mascon was skipped as the header, silently (a review: 3.8% of the GM lost)
    ("no header", None, "1,0,0,0.5\n-1,0,0,0.5\n", 2, ["gravity.file", "is numbers, not the header row", "x,y,z,GM"]),
    ("name clash", _set("gravity.acceleration", ["x", "gy", "gz"]), MASCONS, 2,
     ["gravity.acceleration[0]", "'x'", "already used"]),
    ("reserved name", _set("gravity.potential", "t"), MASCONS, 2, ["gravity.potential", "reserved"]),
    ("unknown kind", _set("gravity.kind", "polyhedron"), MASCONS, 2, ["gravity.kind", "mascons"]),
    ("two coordinates", _set("gravity.position", ["x", "y"]), MASCONS, 2, ["gravity.position"]),
    ("unknown key", _set("gravity.G", 6.674e-11), MASCONS, 2, ["gravity", "G"]),
    ("missing file key", _set("gravity.file", KeyError), MASCONS, 2, ["gravity.file", "missing"]),
    ("bad position expression", _set("gravity.position", ["x", "y", "z +"]), MASCONS, 2, ["gravity.position[2]"]),
    ("undefined name in position", _set("gravity.position", ["x", "y", "q"]), MASCONS, 2, ["'q'"]),
]


@pytest.mark.parametrize("edit,mascons,code,words", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_gravity_bad_inputs(tmp_path, edit, mascons, code, words):
    case = _case(tmp_path, edit, mascons)
    out = tmp_path / "out.ett"
    assert_bad_input(["expand", case, "-o", out, "--no-cache", "-q"], code, words, [out])


def test_valid_gravity_case_expands(tmp_path):
    """The unbroken table case runs (so the rows above fail for their defect alone), and its
    potential is reachable as a name in an expression (the energy is conserved to 1e-13)."""
    case = _case(tmp_path, _set("definitions", {"E": "0.5*(vx**2 + vy**2 + vz**2) - U"}))
    out = tmp_path / "out.ett"
    r = run("expand", case, "-o", out, "--no-cache", "-q")
    assert r.exit_code == 0, r.output
    from ettcli.io.case import load_case
    from ettcli.io.case_system import build_system
    import heyoka as hy
    import numpy as np

    s = build_system(load_case(case))
    ta = hy.taylor_adaptive(s.ode, s.x0)
    E = hy.cfunc([s.resolver("E")], vars=s.state_vars)
    e0 = E(s.x0)[0]
    ta.propagate_until(5.0)
    assert abs(E(ta.state)[0] - e0) < 1e-13 * abs(e0)


# --- the BGOE generator's block (training.data.generator) ----------------------------------
def _gen_set(key, value):
    def edit(g):
        if value is KeyError:
            del g[key]
        else:
            g[key] = value
    return edit


GEN_ROWS = [
    ("unknown key", _gen_set("epsilon_", 0.1), ["training.data.generator", "epsilon_"]),
    ("throttle not a parameter", _gen_set("throttle", "thr"), ["training.data.generator.throttle", "'thr'",
                                                               "not a parameter"]),
    ("mass not a state", _gen_set("mass", "M"), ["training.data.generator.mass", "'M'", "not a state"]),
    ("target incomplete", _gen_set("target", {"x": 0.0}), ["training.data.generator.target", "no target value"]),
    ("final mass order", _gen_set("final_mass", [1.0, 0.5]), ["training.data.generator.final_mass", "low <= high"]),
    ("epsilon zero", _gen_set("epsilon", 0.0), ["training.data.generator.epsilon", "(0, 1]"]),
    ("duration negative", _gen_set("duration", -1.0), ["training.data.generator.duration", "> 0"]),
    ("direction not in velocity equations", _gen_set("direction", ["ix", "iy", "w"]),
     ["training.data.generator.direction", "velocity equation"]),
    ("unknown kind", _gen_set("kind", "forward"), ["training.data.generator.kind"]),
    # found by a review: each of these was accepted (or failed after the work, or as an internal error)
    ("the mass in target", lambda g: g.update(target={**g["target"], "m": 1.0}), ["training.data.generator.target.m", "final_mass"]),
    ("target key not a state", lambda g: g.update(target={**g["target"], "vxx": 1.0}), ["training.data.generator.target.vxx",
                                                                        "'vxx' is not a state"]),
    ("throttle is a direction", _gen_set("throttle", "ix"), ["training.data.generator.throttle", "direction"]),
    ("the mass's rate without the throttle", _gen_set("throttle", "w"),
     ["training.data.generator.mass", "does not depend on the throttle 'w'"]),
    ("the mass a velocity", lambda g: g.update(mass="vz", target={**{k: v for k, v in g["target"].items() if k != "vz"},
                                                                  "m": 1.0}),
     ["training.data.generator.mass", "thrust direction"]),
    ("mass flow negative", _gen_set("mass_flow", "-Tmax/c"), ["training.data.generator.mass_flow", "-0.5",
                                                              "positive"]),
    ("mass flow zero", _gen_set("mass_flow", "0"), ["training.data.generator.mass_flow", "positive"]),
    ("region constant", _gen_set("region", "1"), ["training.data.generator.region", "does not depend on the state"]),
    ("region excludes the target", _gen_set("region", "x - 100"), ["training.data.generator.region",
                                                                  "outside the region"]),
    ("seed negative", _gen_set("seed", -1), ["training.data.generator.seed", "-1"]),
    ("seed beyond int64", _gen_set("seed", 2**70), ["training.data.generator.seed"]),
]


@pytest.mark.parametrize("edit,words", [r[1:] for r in GEN_ROWS], ids=[r[0] for r in GEN_ROWS])
def test_bgoe_generator_bad_inputs(tmp_path, edit, words):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bgoe import _train_case

    p = _train_case(tmp_path, edit)
    assert_bad_input(["train", p, "-q"], 2, words, [tmp_path / "pairs.h5", tmp_path / "K.h5"])


THRUST_ROWS = [
    # found by a review: each generated 'optimal' pairs that were not (exit 0, no word)
    ("thrust along the exhaust (-k u i): i* would maximise H", {"vx": "gx + 2*w*vy + w**2*x - Tmax*u*ix/m",
                                                                  "vy": "gy - 2*w*vx + w**2*y - Tmax*u*iy/m",
                                                                  "vz": "gz - Tmax*u*iz/m"},
     ["training.data.generator.direction[0]", "is -1 at the target", "k > 0", "not the exhaust's"]),
    ("throttle squared", {"vx": "gx + 2*w*vy + w**2*x + Tmax*u**2*ix/m"},
     ["training.data.generator.throttle", "'vx' is not linear in the throttle 'u'"]),
    ("one component scaled", {"vz": "gz + 2*Tmax*u*iz/m"},
     ["training.data.generator.direction", "differ at the target", "one magnitude"]),
    ("a direction entering two equations", {"vy": "gy - 2*w*vx + w**2*y + Tmax*u*iy/m + 0.1*ix"},
     ["training.data.generator.direction[0]", "'ix' enters the right-hand sides of ['vx', 'vy']"]),
    ("a direction squared", {"vz": "gz + Tmax*u*iz**2/m"},
     ["training.data.generator.direction[2]", "not linear in the direction 'iz'"]),
]


@pytest.mark.parametrize("dynamics,words", [r[1:] for r in THRUST_ROWS], ids=[r[0] for r in THRUST_ROWS])
def test_bgoe_refuses_a_thrust_its_closed_forms_do_not_minimise(tmp_path, dynamics, words):
    """BGOE's controls are Pontryagin's closed forms for a thrust +(k u) i, linear in the
    throttle u and the unit direction i, with k > 0: other dynamics are refused before any arc."""
    import sys
    from pathlib import Path

    import yaml

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bgoe import _train_case

    p = _train_case(tmp_path)
    c = yaml.safe_load(p.read_text())
    c["dynamics"].update(dynamics)
    p.write_text(yaml.safe_dump(c))
    assert_bad_input(["train", p, "-q"], 2, words, [tmp_path / "pairs.h5", tmp_path / "K.h5"])


def test_bgoe_pairs_each_direction_with_its_own_velocity_equation(tmp_path):
    """direction listed as [iy, ix, iz]: i*_j is paired with the velocity equation direction[j]
    enters (it was paired by state order: iy took -lambda_vx/|lambda_v|)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bgoe import CASE, TARGET

    import numpy as np

    from ettcli.generators.bgoe import BgoeSpec, build_problem
    from ettcli.io.case import load_case

    (tmp_path / "case.yaml").write_text(CASE)
    (tmp_path / "m.csv").write_text("x,y,z,GM\n0.3,0,0,0.5\n-0.3,0.1,0,0.4\n")
    case = load_case(tmp_path / "case.yaml")
    kw = dict(throttle="u", mass="m", mass_flow="Tmax/c", target=TARGET, final_mass=(0.5, 1.0), duration=1.5)
    a = build_problem(case, BgoeSpec(direction=["ix", "iy", "iz"], **kw))
    b = build_problem(case, BgoeSpec(direction=["iy", "ix", "iz"], **kw))
    Y = np.random.default_rng(0).normal(size=(5, 14))
    Y[:, 6] = 0.8  # the mass
    ea, eb = a.evaluate(Y), b.evaluate(Y)
    assert np.array_equal(ea[:, :3], eb[:, :3])  # H, region, u*
    assert np.array_equal(eb[:, 3:], ea[:, [4, 3, 5]])  # i* in the spec's order
    assert a.velocity == [3, 4, 5] and b.velocity == [4, 3, 5]


def test_a_bgoe_throttle_outside_the_dynamics_is_refused(tmp_path):
    """A throttle parameter that no right-hand side contains gave ballistic arcs labelled as
    optimal thrust (u* constant at the barrier's minimum), with exit 0."""
    import sys
    from pathlib import Path

    import yaml

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bgoe import _train_case

    p = _train_case(tmp_path, _gen_set("throttle", "k"))
    c = yaml.safe_load(p.read_text())
    c["parameters"]["k"] = 0.0
    p.write_text(yaml.safe_dump(c))
    assert_bad_input(["train", p, "-q"], 2, ["training.data.generator.throttle", "'k' enters no right-hand side"],
                     [tmp_path / "pairs.h5", tmp_path / "K.h5"])


def test_bgoe_generator_refuses_a_file_made_otherwise(tmp_path):
    """An existing pairs file not made by this generator spec is not silently used."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bgoe import _train_case

    p = _train_case(tmp_path)
    (tmp_path / "pairs.h5").write_bytes(b"")
    assert_bad_input(["train", p, "-q"], 2, ["training.data.file", "not generated by this generator spec"],
                     [tmp_path / "K.h5"])


def test_the_ett_file_records_the_mascon_files_hash(tmp_path):
    """A gravity field is data the map depends on like a network's weights: the ETT file's
    provenance carries the SHA-256 of the mascon CSV (so a changed field is seen), and a
    different field gives a different hash."""
    import hashlib
    import json

    from ettcli import read_ett

    case = _case(tmp_path)
    r = run("expand", case, "-o", tmp_path / "m.h5")
    assert r.exit_code == 0, r.output
    want = hashlib.sha256((tmp_path / "m.csv").read_bytes()).hexdigest()
    assert json.loads(read_ett(tmp_path / "m.h5").attrs["data_sha256"]) == {"gravity.file": want}  # JSON, as weights_sha256
    other = tmp_path / "other"
    other.mkdir()
    case2 = _case(other, mascons=MASCONS.replace("0.5\n-1.0", "0.25\n-1.0"))
    assert run("expand", case2, "-o", other / "m.h5").exit_code == 0
    assert json.loads(read_ett(other / "m.h5").attrs["data_sha256"])["gravity.file"] != want


@pytest.mark.parametrize("edit,words", [
    (lambda n: n.update(outputs=3), ["networks.K.outputs", "got 3", "4 output columns"]),
    (lambda n: n.update(inputs=["x", "y", "z", "vx", "vy", "speed", "m"]), ["networks.K.inputs", "['speed']",
                                                                            "not a state"]),
], ids=["outputs", "inputs"])
def test_a_network_that_cannot_take_the_bgoe_columns_is_refused_before_generating(tmp_path, edit, words):
    """The generator's columns are known before any arc (the states; throttle and direction):
    a mismatch is refused first, not after a whole generation (1,500 arcs on the comet)."""
    import sys
    from pathlib import Path

    import yaml

    sys.path.insert(0, str(Path(__file__).parent))
    from test_bgoe import _train_case

    p = _train_case(tmp_path)
    c = yaml.safe_load(p.read_text())
    edit(c["networks"]["K"])
    p.write_text(yaml.safe_dump(c))
    assert_bad_input(["train", p, "-q"], 2, words, [tmp_path / "pairs.h5", tmp_path / "K.h5"])
