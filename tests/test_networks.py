"""Networks: heyoka expression == torch (the paper's SIREN formula written out) to ~1e-13."""

import heyoka as hy
import numpy as np
import pytest
import torch

from ettcli.io.config import NetworkSpec
from ettcli.errors import InputError
from ettcli.model.networks import heyoka_parameters, load_weights, network_expression, numpy_forward, save_weights, \
    siren_init
from ettcli.training.torchnet import TorchNetwork


def spec(**kw):
    base = dict(inputs=["a", "b", "c"], hidden=[8, 8], outputs=2, activation="sin", omega0=30.0,
                input_bounds=[[-1, 2], [0, 5], [-3, -1]])
    base.update(kw)
    return NetworkSpec.model_validate(base)


def reference_torch(sp, layers, x):
    """The paper's eq. (SIREN) with torch.nn.Linear, written out independently of ettcli."""
    lo = torch.tensor([b[0] for b in sp.input_bounds], dtype=torch.float64)
    hi = torch.tensor([b[1] for b in sp.input_bounds], dtype=torch.float64)
    z = 2 * (x - lo) / (hi - lo) - 1
    lins = [torch.nn.Linear(W.shape[1], W.shape[0], dtype=torch.float64) for W, _ in layers]
    for lin, (W, b) in zip(lins, layers):
        lin.weight.data = torch.tensor(W)
        lin.bias.data = torch.tensor(b)
    act = {"sin": lambda v: torch.sin(sp.omega0 * v), "tanh": torch.tanh}[sp.activation]
    for lin in lins[:-1]:
        if sp.activation == "sin":  # sin(omega0 W x + b): omega0 scales the weights, not the bias
            z = torch.sin(sp.omega0 * (z @ lin.weight.T) + lin.bias)
        else:
            z = act(lin(z))
    return lins[-1](z)


@pytest.mark.parametrize("activation", ["sin", "tanh"])
def test_heyoka_matches_torch(activation):
    sp = spec(activation=activation, omega0=30.0 if activation == "sin" else None)
    layers = siren_init(sp, np.random.default_rng(7))
    a, b, c = hy.make_vars("a", "b", "c")
    out = network_expression(sp, [a, b, c], par_offset=0)
    cf = hy.cfunc(out, [a, b, c])
    x = np.random.default_rng(8).uniform([-1, 0, -3], [2, 5, -1], size=(200, 3))
    got = cf(np.ascontiguousarray(x.T), pars=np.repeat(heyoka_parameters(sp, layers)[:, None], 200, axis=1)).T
    ref = reference_torch(sp, layers, torch.tensor(x)).detach().numpy()
    # double precision through 3 layers of ~8-term sums: agreement to ~10 ulp of O(1) values
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(numpy_forward(sp, layers, x), ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(TorchNetwork(sp, layers)(torch.tensor(x)).detach().numpy(), ref, rtol=0, atol=1e-13)


def test_weights_roundtrip_h5_and_state_dict(tmp_path):
    sp = spec()
    layers = siren_init(sp, np.random.default_rng(1))
    save_weights(tmp_path / "w.h5", layers)
    for (W, b), (W2, b2) in zip(layers, load_weights(sp, tmp_path / "w.h5", "w")):
        assert (W == W2).all() and (b == b2).all()
    net = TorchNetwork(sp, layers)
    torch.save(net.state_dict(), tmp_path / "w.pt")
    for (W, b), (W2, b2) in zip(layers, load_weights(sp, tmp_path / "w.pt", "w")):
        assert (W == W2).all() and (b == b2).all()


def test_wrong_shape_names_the_layer(tmp_path):
    sp = spec()
    layers = siren_init(sp, np.random.default_rng(1))
    layers[1] = (np.zeros((8, 7)), layers[1][1])
    save_weights(tmp_path / "w.h5", layers)
    with pytest.raises(InputError, match=r"layer 1: W1 has shape \(8, 7\), expected \(8, 8\)"):
        load_weights(sp, tmp_path / "w.h5", "case.yaml: networks.u.weights")


def test_wrong_layer_count_and_missing_file(tmp_path):
    sp = spec()
    layers = siren_init(sp, np.random.default_rng(1))[:2]
    save_weights(tmp_path / "w.h5", layers)
    with pytest.raises(InputError, match="has 2 layers"):
        load_weights(sp, tmp_path / "w.h5", "w")
    with pytest.raises(InputError, match="not found"):
        load_weights(sp, tmp_path / "missing.h5", "w")
    (tmp_path / "w.txt").write_text("x")
    with pytest.raises(InputError, match="suffix"):
        load_weights(sp, tmp_path / "w.txt", "w")


def test_weights_trained_with_other_normalisation_or_omega0_are_refused(tmp_path):
    """A file written with ``network_attrs`` pins its input_bounds, activation and omega0: the same
    layers read under another normalisation are another function, so the case must match."""
    from ettcli.model.networks import network_attrs

    sp = spec()
    layers = siren_init(sp, np.random.default_rng(1))
    save_weights(tmp_path / "w.h5", layers, attrs=network_attrs(sp))
    load_weights(sp, tmp_path / "w.h5", "case.yaml networks.u.weights")  # the training spec: accepted
    wider = spec(input_bounds=[[-1, 2], [0, 5], [-3, 9]])
    with pytest.raises(InputError, match=r"^case.yaml networks.u.input_bounds: .*trained with input_bounds "
                                         r"\[\[-1.0, 2.0\], \[0.0, 5.0\], \[-3.0, -1.0\]\], the case has .*-3.0, 9.0"):
        load_weights(wider, tmp_path / "w.h5", "case.yaml networks.u.weights")
    with pytest.raises(InputError, match=r"networks.u.omega0: .*trained with omega0 30.0, the case has 3.0"):
        load_weights(spec(omega0=3.0), tmp_path / "w.h5", "case.yaml networks.u.weights")
    with pytest.raises(InputError, match=r"networks.u.activation: .*trained with activation sin, the case has tanh"):
        load_weights(spec(activation="tanh", omega0=None), tmp_path / "w.h5", "case.yaml networks.u.weights")
    with pytest.raises(InputError, match=r"trained with input_bounds .*the case has null"):
        load_weights(spec(input_bounds=None), tmp_path / "w.h5", "case.yaml networks.u.weights")
    # files without the attributes (written by hand or other tools) are read as they are
    save_weights(tmp_path / "plain.h5", layers)
    load_weights(wider, tmp_path / "plain.h5", "case.yaml networks.u.weights")


def test_weights_of_a_non_siren_network_record_no_omega0(tmp_path):
    """omega0 is a SIREN's alone: a tanh network's file records its bounds and activation, and no
    omega0 (it held NaN, a number that means nothing); read under a SIREN spec it is refused by
    its activation."""
    import h5py

    from ettcli.model.networks import network_attrs

    sp = spec(activation="tanh", omega0=None)
    save_weights(tmp_path / "w.h5", siren_init(spec(), np.random.default_rng(1)), attrs=network_attrs(sp))
    with h5py.File(tmp_path / "w.h5") as f:
        assert f.attrs["activation"] == "tanh" and "omega0" not in f.attrs
    load_weights(sp, tmp_path / "w.h5", "case.yaml networks.u.weights")
    with pytest.raises(InputError, match=r"networks.u.activation: .*trained with activation tanh, the case has sin"):
        load_weights(spec(), tmp_path / "w.h5", "case.yaml networks.u.weights")


def test_siren_init_bounds():
    sp = spec(hidden=[64, 64])
    layers = siren_init(sp, np.random.default_rng(0))
    assert np.abs(layers[0][0]).max() <= 1 / 3  # U(-1/n, 1/n), n = 3 inputs
    assert np.abs(layers[1][0]).max() <= np.sqrt(6 / 64) / 30
    assert np.abs(layers[1][0]).max() > 0.9 * np.sqrt(6 / 64) / 30  # drawn over the whole range


@pytest.mark.parametrize("hi,warned", [(1.0, True), (2.0, False)])
def test_expand_warns_when_the_nominal_trajectory_leaves_a_networks_input_bounds(tmp_path, hi, warned):
    """x' = 1 + 1e-3 u(x) from x = 0.5 to the event x = 1.2 (t ~ 0.7): with input_bounds [0, 1]
    the network is evaluated up to x = 1.2, 20% of its range beyond its bounds, and ``ett
    expand`` says so on stderr (a warning: the map is still written, and is the same); with
    [0, 2] it stays inside and nothing is said."""
    import yaml

    from cli_harness import run

    sp = NetworkSpec.model_validate(dict(inputs=["x"], hidden=[4], outputs=1, activation="tanh",
                                         input_bounds=[[0.0, hi]]))
    save_weights(tmp_path / "u.h5", siren_init(sp, np.random.default_rng(2)))
    case = {"name": "excursion", "state": ["x"], "parameters": {},
            "networks": {"u": {"inputs": ["x"], "hidden": [4], "outputs": 1, "activation": "tanh",
                               "input_bounds": [[0.0, hi]], "weights": "u.h5"}},
            "dynamics": {"x": "1 + 1e-3*u[0]"}, "initial_state": {"x": 0.5},
            "event": {"expression": "x - 1.2", "direction": "increasing", "t_max": 5.0},
            "expansion": {"variables": ["x"], "order": 2}}
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(case))
    r = run("expand", tmp_path / "case.yaml", "-o", tmp_path / "m.h5", "-q")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "m.h5").exists()
    said = "outside its input_bounds" in r.stderr
    assert said == warned, r.stderr
    if warned:
        import re

        m = re.search(r"network 'u': input 'x' reaches 1\.2 at t = ([0-9.]+) on the nominal trajectory, outside its "
                      r"input_bounds \[0, 1\] by 20% of the range", r.stderr)
        assert m and abs(float(m.group(1)) - 0.7) < 2e-3, r.stderr  # the event: x = 1.2 at t = 0.7 / (1 + 1e-3 u)


def test_softplus_matches_torch_and_does_not_overflow():
    """log(1 + exp(z)) overflowed to inf from z = 710 (a network extrapolating far outside its
    input_bounds; a review) and differed from the softplus it was trained with (torch's: z
    itself above 20). Pre-activations from -40 to 800, against torch's softplus in float64."""
    sp = spec(activation="softplus", omega0=None, hidden=[1], inputs=["a"], input_bounds=[[-1, 1]], outputs=1)
    layers = [(np.array([[1.0]]), np.array([0.0])), (np.array([[1.0]]), np.array([0.0]))]
    a = hy.make_vars("a")
    cf = hy.cfunc(network_expression(sp, [a], par_offset=0), [a])
    z = np.array([-40.0, -5.0, 0.0, 5.0, 19.9, 20.1, 710.0, 800.0])
    got = cf(z[None, :], pars=np.repeat(heyoka_parameters(sp, layers)[:, None], len(z), axis=1))[0]
    ref = torch.nn.functional.softplus(torch.tensor(z, dtype=torch.float64)).numpy()
    assert np.all(np.isfinite(got))
    # absolute 2e-16: log(1 + exp(z)) rounds 1 + exp(z) (heyoka has no log1p), an ulp of O(1) values
    np.testing.assert_allclose(got, ref, rtol=1e-15, atol=2e-16)
    np.testing.assert_allclose(numpy_forward(sp, layers, z[:, None])[:, 0], ref, rtol=1e-15, atol=2e-16)


def test_every_committed_weights_file_records_what_it_was_trained_with():
    """docs/case-format.md: a weights file records its input_bounds, activation (and omega0), so
    that a case naming it under other settings is refused. Five committed files predated that
    and were read under any settings (a review loaded the tanh LV network as sigmoid)."""
    import glob

    import h5py

    from ettcli.io.case import load_case

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    checked = 0
    for p in sorted(glob.glob(str(root / "cases" / "*" / "*.yaml"))):
        if "networks:" not in open(p).read():  # uncertainty files, cases without networks
            continue
        case = load_case(p)
        for name, sp in case.model.networks.items():
            if not sp.weights:
                continue
            with h5py.File(case.resolve(sp.weights)) as f:
                assert f.attrs.get("activation") == sp.activation, (p, name)
            load_weights(sp, case.resolve(sp.weights), f"{p} networks.{name}.weights")  # its own settings: read
            checked += 1
    assert checked >= 8
    # and the weights no case names (a script's intermediate network, e.g. the drone's DAgger one)
    for w in sorted(glob.glob(str(root / "cases" / "*" / "weights" / "*.h5"))):
        with h5py.File(w) as f:
            assert "activation" in f.attrs and "input_bounds" in f.attrs, w
