"""Feed-forward networks: weights on disk, and their heyoka expressions.

Convention (the paper's, Methods eq. SIREN). A network with hidden sizes ``h_1..h_L`` maps

    z_0 = normalise(x),     z_i = act(s W_i z_{i-1} + b_i)  (i = 1..L),     y = W_{L+1} z_L + b_{L+1}

with a linear last layer. For ``activation: sin`` (SIREN) ``s = omega0`` multiplies the
weights but **not** the bias: ``sin(omega0 W x + b)``; for every other activation ``s = 1``.
``normalise`` maps each input's ``[min, max]`` (``input_bounds``) affinely onto ``[-1, 1]``;
without ``input_bounds`` inputs enter unchanged.

Weights on disk are the ``W_i``, ``b_i`` above in torch ``nn.Linear`` layout, ``W_i`` of shape
``(out, in)``: an HDF5 file with datasets ``W0, b0, W1, b1, ...`` (layer 0 first), or a torch
``state_dict`` (``.pt``/``.pth``) whose ``*.weight``/``*.bias`` tensors appear in layer order.

In heyoka every weight is a runtime parameter (``hy.par``), so new weights never need a new
integrator. ``heyoka.model.ffnn`` takes all weights first (layer by layer, row-major), then
all biases; for SIREN the hidden-layer weights are stored there premultiplied by ``omega0``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..atomic import note_input
from ..errors import InputError

__all__ = ["layer_shapes", "load_weights", "save_weights", "network_attrs", "heyoka_parameters", "network_expression",
           "network_block", "numpy_forward", "siren_init", "parameter_scales", "layers_from_heyoka"]

if TYPE_CHECKING:  # the spec is a case-file model; the weights code only reads its attributes
    from ..io.config import NetworkSpec


def layer_shapes(spec: NetworkSpec) -> list[tuple[int, int]]:
    sizes = [len(spec.inputs), *spec.hidden, spec.outputs]
    return [(sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)]


_REAL_KINDS = "fiu"  # numpy dtype kinds of real numbers: floating point, signed and unsigned integers


def _real_array(value, where: str, name: str) -> np.ndarray:
    """``value`` as float64, refusing complex, boolean, string and object data (numpy would
    drop imaginary parts, read booleans as 0/1, or fail on strings)."""
    arr = np.asarray(value)
    if arr.dtype.kind not in _REAL_KINDS:
        raise InputError(where, f"{name} has dtype {arr.dtype} ({_KIND_NAMES.get(arr.dtype.kind, 'not numbers')}); "
                                "weights must be real numbers (float64 or float32): write them as floats")
    return arr.astype(np.float64)


_KIND_NAMES = {"c": "complex numbers", "b": "booleans", "S": "byte strings", "U": "strings", "O": "Python objects",
               "V": "a compound type", "M": "dates", "m": "time spans"}


def _check_layers(spec: NetworkSpec, layers, where: str, source: str = ""):
    """Check count, shapes, dtypes and finiteness of ``[(W0, b0), ...]`` (read from ``source``)."""
    shapes = layer_shapes(spec)
    if len(layers) != len(shapes):
        raise InputError(where, f"has {len(layers)} layers, the network {len(spec.inputs)}->{spec.hidden}->"
                                f"{spec.outputs} needs {len(shapes)}; check 'hidden' or retrain")
    out = []
    for i, ((W, b), (o, n)) in enumerate(zip(layers, shapes)):
        W = _real_array(W, where, f"W{i}")
        b = _real_array(b, where, f"b{i}")
        if W.shape != (o, n):
            raise InputError(where, f"layer {i}: W{i} has shape {W.shape}, expected {(o, n)} (torch Linear layout "
                                    f"(out, in)); check 'inputs', 'hidden' and 'outputs'")
        if b.shape != (o,):
            raise InputError(where, f"layer {i}: b{i} has shape {b.shape}, expected {(o,)}")
        for name, arr in ((f"W{i}", W), (f"b{i}", b)):
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            if bad:
                raise InputError(where, f"{source + ': ' if source else ''}layer {i}: {name} has {bad} non-finite "
                                        f"value(s) (NaN or inf) of {arr.size}; retrain the network or fix the file")
        out.append((W, b))
    return out


def load_weights(spec: NetworkSpec, path: Path, where: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read and check the layers ``[(W0, b0), (W1, b1), ...]`` of ``spec`` from ``path``."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise InputError(where, f"weights file {str(path)!r} is not a regular file (a directory or a device); give "
                                "the HDF5 or torch file of the weights")
    if not path.is_file():
        raise InputError(where, f"weights file {str(path)!r} not found; train it with 'ett train' or fix the path "
                                "(relative paths are relative to the case file)")
    note_input(path, f"the weights file of {where}")
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        import h5py

        from ..hdf5_safety import check_self_contained, check_shape

        shapes = layer_shapes(spec)
        try:
            with h5py.File(path, "r") as f:
                check_self_contained(f, lambda text: f"{path}: {text}", lambda m: InputError(where, m))
                layers = []
                i = 0
                while f"W{i}" in f:
                    if f"b{i}" not in f:
                        raise InputError(where, f"{path}: dataset W{i} has no matching b{i}")
                    if i >= len(shapes):
                        raise InputError(where, f"{path} has more than the {len(shapes)} layers of the network "
                                                f"{len(spec.inputs)}->{spec.hidden}->{spec.outputs}; check 'hidden' or "
                                                "retrain")
                    pair = []
                    for name, want in ((f"W{i}", shapes[i]), (f"b{i}", shapes[i][:1])):
                        ds = f[name]
                        if not isinstance(ds, h5py.Dataset):
                            raise InputError(where, f"{path}: {name} is a {type(ds).__name__}, not a dataset; write "
                                                    "one real-valued dataset per weight matrix and bias")
                        # its shape before it is read (a declared 20,000 x 20,000 dataset reads 3 GB)
                        check_shape(ds, want, lambda text: f"{path}: layer {i}: {text} (torch Linear layout (out, in)); "
                                                           "check 'inputs', 'hidden' and 'outputs'",
                                    lambda m: InputError(where, m), label=name)
                        pair.append(_real_array(ds[()], where, f"{path}: dataset {name}"))
                    layers.append(tuple(pair))
                    i += 1
                trained_with = {k: f.attrs[k] for k in _TRAINED_WITH if k in f.attrs}
        except OSError as exc:
            raise InputError(where, f"{path} is not a readable HDF5 file ({exc})") from None
        _check_trained_with(spec, trained_with, where, path)
        if not layers:
            raise InputError(where, f"{path} has no datasets W0, b0, ...; write one dataset pair per layer")
    elif suffix in (".pt", ".pth"):
        from ..torch_kernels import pin_torch_kernels

        pin_torch_kernels()  # before torch's first import: a later cloning run trains with the pinned kernels
        import torch

        try:
            sd = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many kinds
            raise InputError(where, f"{path} is not a torch state_dict ({type(exc).__name__}: {exc})") from None
        if not isinstance(sd, dict):
            raise InputError(where, f"{path} holds a {type(sd).__name__}, expected a state_dict")
        ws = [k for k in sd if k.endswith("weight")]
        layers = []
        for k in ws:
            bk = k[: -len("weight")] + "bias"
            if bk not in sd:
                raise InputError(where, f"{path}: {k} has no matching {bk}")
            pair = []
            for name in (k, bk):
                t = sd[name]
                if not isinstance(t, torch.Tensor):
                    raise InputError(where, f"{path}: {name} is a {type(t).__name__}, not a tensor")
                if t.is_complex() or t.dtype == torch.bool or not t.is_floating_point() and t.dtype not in (
                        torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8):
                    raise InputError(where, f"{path}: tensor {name} has dtype {t.dtype}; weights must be real numbers "
                                            "(float64 or float32): convert it with .double()")
                pair.append(t.detach().double().numpy())
            layers.append(tuple(pair))
    else:
        raise InputError(where, f"weights file {str(path)!r} has suffix {suffix!r}; use .h5 (datasets W0, b0, ...) "
                                "or .pt (a torch state_dict)")
    return _check_layers(spec, layers, where, str(path))


#: What a weights file written by ``ett train`` records of the network it was trained as: the
#: layers alone do not say how the inputs were normalised or scaled, and the same weights read
#: with other ``input_bounds`` or another ``omega0`` are silently another function.
_TRAINED_WITH = ("input_bounds", "activation", "omega0")


def network_attrs(spec: NetworkSpec) -> dict:
    """The HDF5 attributes that pin the weights to ``spec``'s normalisation and activation."""
    import json

    bounds = None if spec.input_bounds is None else [[float(a), float(b)] for a, b in spec.input_bounds]
    attrs = {"input_bounds": json.dumps(bounds), "activation": spec.activation}
    if spec.activation == "sin":  # omega0 is a SIREN's alone (files before 0.1.0's last changes hold NaN for others)
        attrs["omega0"] = float(spec.omega0)
    return attrs


def _check_trained_with(spec: NetworkSpec, recorded: dict, where: str, path: Path) -> None:
    """Refuse weights whose recorded normalisation or activation is not ``spec``'s (files without
    the attributes - written by hand or by other tools - are taken as they are)."""
    if not recorded:
        return
    expected = network_attrs(spec)
    for key, value in recorded.items():
        value = value.decode() if isinstance(value, bytes) else value
        if key == "omega0":
            if spec.activation != "sin" or not np.isfinite(float(value)):
                continue
            same = np.isclose(float(value), expected[key], rtol=1e-12, atol=0.0)
        else:
            same = str(value) == expected[key]
        if not same:
            raise InputError(f"{where.rsplit('.', 1)[0]}.{key}" if where.endswith(".weights") else where,
                             f"{path} was trained with {key} {value}, the case has {expected[key]}; use the "
                             f"training case's {key} (the weights are another function under any other)")


def save_weights(path: Path, layers, attrs: dict | None = None) -> None:
    """Write layers as HDF5 datasets ``W0, b0, ...`` (atomic: temp file + rename)."""
    import h5py

    from ..atomic import atomic_path

    with atomic_path(Path(path), force=True) as tmp:
        with h5py.File(tmp, "w") as f:
            for i, (W, b) in enumerate(layers):
                f.create_dataset(f"W{i}", data=np.asarray(W, dtype=np.float64))
                f.create_dataset(f"b{i}", data=np.asarray(b, dtype=np.float64))
            for k, v in (attrs or {}).items():
                f.attrs[k] = v


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _scales(spec: NetworkSpec, n_layers: int) -> list[float]:
    s = spec.omega0 if spec.activation == "sin" else 1.0
    return [s] * (n_layers - 1) + [1.0]


def heyoka_parameters(spec: NetworkSpec, layers) -> np.ndarray:
    """The values of the network's ``hy.par`` block: scaled weights, then biases."""
    scales = _scales(spec, len(layers))
    ws = [(s * W).ravel() for s, (W, _) in zip(scales, layers)]
    bs = [b.ravel() for _, b in layers]
    return np.concatenate(ws + bs)


def _normaliser(spec: NetworkSpec):
    if spec.input_bounds is None:
        return None
    lo = np.array([b[0] for b in spec.input_bounds])
    hi = np.array([b[1] for b in spec.input_bounds])
    return 2.0 / (hi - lo), -(hi + lo) / (hi - lo)


def _activation(name: str):
    import heyoka as hy

    return {
        "sin": hy.sin,
        "tanh": hy.tanh,
        "sigmoid": hy.sigmoid,
        # torch's Softplus (threshold 20): z itself above 20, where log(1 + exp(z)) overflowed to inf
        # from z = 710 (a review); the two differ there by log1p(exp(-z)) < 2.1e-9
        "softplus": lambda z: hy.select(hy.gt(z, 20.0), z, hy.log(1.0 + hy.exp(z))),
        "linear": lambda z: z,
    }[name]


def network_block(name: str, spec: NetworkSpec, inputs, outputs, par_offset: int):
    """The :class:`~ettcli.model.system.NetworkBlock` of a network built by
    :func:`network_expression` (``inputs`` as passed to it, ``outputs`` what it returned)."""
    from .system import NetworkBlock

    norm = _normaliser(spec)
    return NetworkBlock(name=name, inputs=list(inputs), scale=None if norm is None else norm[0],
                        shift=None if norm is None else norm[1], shapes=layer_shapes(spec),
                        activation=spec.activation, par_offset=int(par_offset), outputs=list(outputs))


def network_expression(spec: NetworkSpec, inputs, par_offset: int):
    """heyoka expressions of the outputs, weights at ``hy.par[par_offset:...]``."""
    import heyoka as hy

    norm = _normaliser(spec)
    if norm is not None:
        a, c = norm
        inputs = [float(ai) * x + float(ci) for x, ai, ci in zip(inputs, a, c)]
    n = spec.n_parameters
    act = _activation(spec.activation)
    return hy.model.ffnn(
        inputs=list(inputs),
        nn_hidden=list(spec.hidden),
        n_out=spec.outputs,
        activations=[act] * len(spec.hidden) + [lambda z: z],
        nn_wb=[hy.par[par_offset + i] for i in range(n)],
    )


_NP_ACT = {
    "sin": np.sin,
    "tanh": np.tanh,
    "sigmoid": lambda z: 1.0 / (1.0 + np.exp(-z)),
    "softplus": lambda z: np.where(z > 20.0, z, np.logaddexp(0.0, z)),
    "linear": lambda z: z,
}


def numpy_forward(spec: NetworkSpec, layers, x: np.ndarray) -> np.ndarray:
    """Reference forward pass in numpy, ``x`` of shape ``(N, n_in)``."""
    z = np.atleast_2d(np.asarray(x, dtype=np.float64))
    norm = _normaliser(spec)
    if norm is not None:
        z = z * norm[0] + norm[1]
    scales = _scales(spec, len(layers))
    act = _NP_ACT[spec.activation]
    for i, ((W, b), s) in enumerate(zip(layers, scales)):
        z = s * z @ W.T + b
        if i < len(layers) - 1:
            z = act(z)
    return z


def siren_init(spec: NetworkSpec, rng: np.random.Generator):
    """The paper's initialisation: ``U(-1/n, 1/n)`` for the first layer, then
    ``U(-sqrt(6/n)/omega0, sqrt(6/n)/omega0)``; biases ``U(-1/sqrt(n), 1/sqrt(n))`` as torch's
    ``nn.Linear``. ``n`` is the layer's fan-in. For non-SIREN activations, torch's default."""
    layers = []
    for i, (o, n) in enumerate(layer_shapes(spec)):
        if spec.activation == "sin":
            bound = 1.0 / n if i == 0 else np.sqrt(6.0 / n) / spec.omega0
        else:
            bound = 1.0 / np.sqrt(n)
        W = rng.uniform(-bound, bound, size=(o, n))
        b = rng.uniform(-1.0 / np.sqrt(n), 1.0 / np.sqrt(n), size=o)
        layers.append((W, b))
    return layers


def parameter_scales(spec: NetworkSpec) -> np.ndarray:
    """Per entry of the heyoka parameter block: the factor between the file's weight and heyoka's
    (``omega0`` for SIREN hidden-layer weights, else 1)."""
    shapes = layer_shapes(spec)
    scales = _scales(spec, len(shapes))
    ws = [np.full(o * n, s) for s, (o, n) in zip(scales, shapes)]
    bs = [np.ones(o) for o, _ in shapes]
    return np.concatenate(ws + bs)


def layers_from_heyoka(spec: NetworkSpec, block: np.ndarray):
    """Inverse of :func:`heyoka_parameters`: the layers ``[(W, b), ...]`` of a parameter block."""
    shapes = layer_shapes(spec)
    vals = np.asarray(block, dtype=np.float64) / parameter_scales(spec)
    layers, pos = [], 0
    Ws = []
    for o, n in shapes:
        Ws.append(vals[pos : pos + o * n].reshape(o, n))
        pos += o * n
    for (o, _), W in zip(shapes, Ws):
        layers.append((W, vals[pos : pos + o].copy()))
        pos += o
    return layers
