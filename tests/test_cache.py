"""Integrators are cached by structure: new parameter values or weights reuse them."""

import numpy as np

from conftest import harmonic
from ettcli import build_system, expand, load_case
from ettcli.engine.cache import IntegratorCache, clear_memory


def test_disk_cache_reuses_integrators_and_gives_identical_maps(write_case, tmp_path):
    cache = IntegratorCache(tmp_path / "cache")
    case = load_case(write_case(harmonic()))
    clear_memory()
    a = expand(build_system(case), cache)
    assert a.attrs["integrator_source"] == "built"
    assert len(list((tmp_path / "cache").glob("*.pickle"))) >= 2
    clear_memory()
    b = expand(build_system(case), cache)
    assert b.attrs["integrator_source"] == "disk"
    assert np.array_equal(a.coefficients, b.coefficients)


def test_new_parameter_values_share_the_key_and_structure_changes_do_not(write_case, tmp_path):
    cache = IntegratorCache(tmp_path / "cache")
    clear_memory()
    expand(build_system(load_case(write_case(harmonic(), "a.yaml"))), cache)
    n = len(list((tmp_path / "cache").glob("*.pickle")))
    other = expand(build_system(load_case(write_case(harmonic(parameters={"k": 3.0}), "b.yaml"))), cache)
    assert other.attrs["integrator_source"] == "memory"  # same structure, new value
    assert len(list((tmp_path / "cache").glob("*.pickle"))) == n
    # the value really was used: the event time is pi / (2 sqrt(k)) - style closed form
    x0, v0, k = 0.3, 1.1, 3.0
    assert abs(other.nominal_outputs[2] - np.arctan2(v0 / np.sqrt(k), x0) / np.sqrt(k)) < 1e-14
    changed = expand(build_system(load_case(write_case(harmonic(dynamics={"x": "v", "v": "-k*x - 0.1*v"}), "c.yaml"))),
                     cache)
    assert changed.attrs["integrator_source"] == "built"


def test_a_corrupt_cache_entry_is_rebuilt(write_case, tmp_path):
    cache = IntegratorCache(tmp_path / "cache")
    case = load_case(write_case(harmonic()))
    clear_memory()
    expand(build_system(case), cache)
    for f in (tmp_path / "cache").glob("*.pickle"):
        f.write_bytes(b"garbage")
    clear_memory()
    m = expand(build_system(case), cache)
    assert m.attrs["integrator_source"] == "built"


def _long_problem(last: str, extra: str = ""):
    """A right-hand side whose text heyoka abbreviates ('...' after ~1,000 characters), differing
    only in its last term."""
    import ettcli

    terms = " + ".join(f"{0.001 * (i + 1)!r}*sin({i + 1}*x)" for i in range(120))
    return ettcli.make_problem(state=["x", "v"], dynamics={"x": "v", "v": f"-x + {terms} + {last}*v{extra}"},
                               initial_state={"x": 0.1, "v": 0.0}, event={"time": 0.5}, variables=["x"], order=2)


def test_right_hand_sides_that_differ_past_their_abbreviated_text_have_other_keys():
    """The structure key hashed str(rhs), which heyoka abbreviates: two systems differing past the
    cut shared a key, so the second loaded the first's compiled integrator and wrote its map."""
    from ettcli.model.system import depends_on_time

    a, b = _long_problem("0.25").system, _long_problem("0.5").system
    assert str(a.rhs[1]) == str(b.rhs[1])  # the abbreviation this guards against
    assert a.structure_key("k") != b.structure_key("k")
    assert a.structure_key("k") == _long_problem("0.25").system.structure_key("k")  # same structure, same key
    timed = _long_problem("(0.25 + 0.01*t)").system  # the time past the cut too
    assert str(timed.rhs[1]) == str(a.rhs[1]) and depends_on_time(timed.rhs[1]) and not depends_on_time(a.rhs[1])
    clear_memory()
    ma = expand(a, IntegratorCache(enabled=True))
    mb = expand(b, IntegratorCache(enabled=True))
    assert mb.attrs["integrator_source"] == "built"
    assert not np.allclose(ma.coefficients, mb.coefficients)
