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
