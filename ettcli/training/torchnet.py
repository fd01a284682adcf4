"""The torch twin of a case network (for behavioural cloning and cross-checks).

Same convention as :mod:`ettcli.model.networks`: hidden layers ``act(s W z + b)`` with ``s =
omega0`` for SIREN, a linear last layer, inputs normalised by ``input_bounds``. Layers are
``nn.Linear`` so a ``state_dict`` is directly a weights file ``ett`` reads.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..io.config import NetworkSpec
from ..model.networks import layer_shapes

_ACT = {
    "sin": torch.sin,
    "tanh": torch.tanh,
    "sigmoid": torch.sigmoid,
    "softplus": nn.functional.softplus,
    "linear": lambda z: z,
}


class TorchNetwork(nn.Module):
    def __init__(self, spec: NetworkSpec, layers=None, dtype=torch.float64):
        super().__init__()
        self.spec = spec
        self.linears = nn.ModuleList([nn.Linear(n, o, dtype=dtype) for o, n in layer_shapes(spec)])
        self.scale = float(spec.omega0) if spec.activation == "sin" else 1.0
        self.act = _ACT[spec.activation]
        if spec.input_bounds is not None:
            lo = torch.tensor([b[0] for b in spec.input_bounds], dtype=dtype)
            hi = torch.tensor([b[1] for b in spec.input_bounds], dtype=dtype)
            self.register_buffer("in_a", 2.0 / (hi - lo))
            self.register_buffer("in_c", -(hi + lo) / (hi - lo))
        else:
            self.in_a = None
        if layers is not None:
            self.set_layers(layers)

    def set_layers(self, layers) -> None:
        with torch.no_grad():
            for lin, (W, b) in zip(self.linears, layers):
                lin.weight.copy_(torch.as_tensor(np.asarray(W)))
                lin.bias.copy_(torch.as_tensor(np.asarray(b)))

    def get_layers(self):
        return [(lin.weight.detach().cpu().double().numpy().copy(), lin.bias.detach().cpu().double().numpy().copy())
                for lin in self.linears]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = x if self.in_a is None else x * self.in_a + self.in_c
        n = len(self.linears)
        for i, lin in enumerate(self.linears):
            if i < n - 1:
                z = self.act(self.scale * nn.functional.linear(z, lin.weight) + lin.bias)
            else:
                z = lin(z)
        return z
