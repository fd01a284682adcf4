"""Regenerate weights/u.h5: the paper's SIREN initialisation, seed 1 (not trained)."""

from pathlib import Path

import numpy as np

from ettcli import load_case
from ettcli.model.networks import save_weights, siren_init

here = Path(__file__).parent
case = load_case(here / "case.yaml")
spec = case.model.networks["u"]
layers = siren_init(spec, np.random.default_rng(1))
save_weights(here / "weights" / "u.h5", layers, attrs={"origin": "siren_init, numpy default_rng(1), untrained"})
print("wrote", here / "weights" / "u.h5")
