"""Strict case files: every mistake is one line naming the YAML path, the value and the fix."""

import pytest

from conftest import harmonic
from ettcli import load_case
from ettcli.errors import InputError


def err(write_case, data) -> str:
    path = write_case(data)
    with pytest.raises(InputError) as ei:
        load_case(path)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(str(path)), msg  # every message names the file first
    return msg


def test_valid_case_loads(write_case):
    c = load_case(write_case(harmonic()))
    assert c.outputs == ["x", "v", "t"]
    assert c.settings.integrator.compact_mode is True
    assert len(c.sha256) == 64


@pytest.mark.parametrize("mutate,fragments", [
    (lambda c: c.update(bogus=1), ["bogus", "unknown key", "allowed keys here: name"]),
    (lambda c: c["event"].update(t_maxx=3), ["event.t_maxx", "unknown key", "t_max"]),
    (lambda c: c["event"].pop("t_max"), ["event.t_max", "missing required key"]),
    (lambda c: c["event"].update(direction="down"), ["event.direction", "'increasing', 'decreasing' or 'any'", "'down'"]),
    (lambda c: c["expansion"].update(order="four"), ["expansion.order", "valid integer", "'four'"]),
    (lambda c: c["expansion"].update(order=0), ["expansion.order", "greater than or equal to 1"]),
    (lambda c: c.pop("dynamics"), ["dynamics", "give either 'dynamics'", "or 'hamiltonian'"]),
    (lambda c: c.update(hamiltonian={"coordinates": ["x"], "momenta": ["v"], "expression": "v**2/2"}),
     ["dynamics", "exactly one of them"]),
    (lambda c: c["dynamics"].pop("v"), ["dynamics", "no right-hand side for state 'v'"]),
    (lambda c: c["dynamics"].update(w="1"), ["dynamics.w", "'w' is not a state"]),
    (lambda c: c["initial_state"].pop("x"), ["initial_state", "no initial value for state 'x'"]),
    (lambda c: c["expansion"].update(variables=["x", "q"]), ["expansion.variables[1]", "'q' is neither"]),
    (lambda c: c["expansion"].update(variables=["x", "x"]), ["expansion.variables[1]", "listed twice"]),
    (lambda c: c.update(outputs=["x", "z"]), ["outputs[1]", "'z' is not an output"]),
    (lambda c: c.update(parameters={"x": 1.0}), ["parameters.x", "already used as a state"]),
    (lambda c: c.update(state=["x", "t"], dynamics={"x": "t", "t": "1"}, initial_state={"x": 0, "t": 0}),
     ["state[1]", "'t' is reserved"]),
    (lambda c: c["dynamics"].update(v="-k*x +"), ["dynamics.v", "cannot parse"]),
    # Python reads 'ｘ' (fullwidth) as 'x' in expressions: a state so named was silently x
    (lambda c: c.update(state=["x", "v", "ｘ"], dynamics={**c["dynamics"], "ｘ": "ｘ"},
                        initial_state={**c["initial_state"], "ｘ": 1.0}),
     ["state[2]", "'ｘ' is not in the form expressions read names in", "name it 'x'"]),
    (lambda c: c.update(definitions={"ｘ": "100*x"}), ["definitions.ｘ", "name it 'x'"]),
    (lambda c: c.update(parameters={"µ": 1.0}), ["parameters.µ", "name it 'μ'"]),
    (lambda c: c.update(uncertainty={"q": {"distribution": "normal", "std": 1}}), ["uncertainty.q", "not an expansion variable"]),
    (lambda c: c.update(uncertainty={"x": {"distribution": "normal", "std": -1}}), ["uncertainty.x.std", "greater than 0"]),
    (lambda c: c.update(uncertainty={"x": {"distribution": "normal"}}), ["uncertainty.x.std", "missing"]),
    (lambda c: c.update(uncertainty={"x": {"distribution": "gamma"}}), ["uncertainty.x.distribution", "'gamma'"]),
    (lambda c: c.update(uncertainty={"x": {"distribution": "uniform"}}), ["uncertainty.x", "half_width"]),
    (lambda c: c.update(settings={"integrator": {"tolerance": -1}}), ["settings.integrator.tolerance", "greater than 0"]),
    (lambda c: c.update(settings={"integrator": {"tol": 1e-10}}), ["settings.integrator.tol", "unknown key", "tolerance"]),
    (lambda c: c["event"].update(t_max=-1.0), ["event.t_max", "later than t0"]),
    (lambda c: c.update(event=3), ["event", "expected a mapping"]),
    (lambda c: c.update(networks={"u": {"inputs": ["x"], "hidden": [4], "outputs": 1, "activation": "relu"}}),
     ["networks.u.activation", "'relu'"]),
    (lambda c: c.update(networks={"u": {"inputs": ["x"], "hidden": [4], "outputs": 1, "input_bounds": [[0, 1], [0, 1]]}}),
     ["networks.u", "input_bounds has 2 pairs for 1 inputs"]),
])
def test_bad_case_is_one_line_with_path(write_case, mutate, fragments):
    c = harmonic()
    mutate(c)
    msg = err(write_case, c)
    for f in fragments:
        assert f in msg, (f, msg)


def test_yaml_syntax_error_names_the_line(write_case):
    msg = err(write_case, "name: x\nstate: [x\n")
    assert "not valid YAML" in msg and "line" in msg


def test_a_binary_file_as_the_case_says_so_not_fix_the_syntax(tmp_path):
    """An HDF5 file given as the case (the weights or the ETT file, a slip in a pipeline) was
    'not valid YAML: utf-8 codec ...; fix the syntax', the wrong fix (a review)."""
    import shutil
    from pathlib import Path

    from ettcli import InputError, load_case

    p = tmp_path / "case.yaml"
    shutil.copy(Path(__file__).parent / "data" / "ett_format_v1.h5", p)
    with pytest.raises(InputError) as info:
        load_case(p)
    msg = str(info.value)
    assert "not a text file (an HDF5 file)" in msg and "give the case YAML file" in msg and "syntax" not in msg
    # text in another encoding is text: the fix is to save it as UTF-8 (a review)
    text = (Path(__file__).parent.parent / "cases" / "kepler_sphere" / "case.yaml").read_text()
    for data, words in ((("# r\xe9sum\xe9\n" + text).encode("latin-1"), ["not UTF-8 text", "0xe9", "save the file as UTF-8"]),
                        (text.encode("utf-16"), ["UTF-16", "save the file as UTF-8"])):
        p.write_bytes(data)
        with pytest.raises(InputError) as info:
            load_case(p)
        assert all(w in str(info.value) for w in words), str(info.value)


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_case(tmp_path / "nope.yaml")
