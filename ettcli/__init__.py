"""ett: Event Transition Tensors for neural ODEs.

The public Python API (the ``ett`` CLI is built on it). A problem comes from a case file or
from Python; :func:`expand` computes its map; the map's statistics are exact (moments) or
sampled (probabilities, quantiles); :func:`simulate` is the Monte Carlo reference.

>>> import ettcli
>>> pb = ettcli.make_problem(state=["x", "v"], dynamics={"x": "v", "v": "-x"},
...                          initial_state={"x": 1.0, "v": 0.0}, event={"time": 1.0},
...                          variables=["x", "v"], order=2)
>>> ett = ettcli.expand(pb)
>>> ett.evaluate([[1e-3, 0.0]]).shape
(1, 2)

From a case file: ``ettcli.load_problem("cases/kepler_sphere/case.yaml")`` (or, as before,
``ettcli.expand(ettcli.build_system(ettcli.load_case(path)))``). See ``docs/python-api.md``.
"""

from .api import expand, load_problem, make_problem, moments, probabilities, quantiles, simulate, train
from .engine.cache import IntegratorCache
from .engine.ettmap import EttMap
from .errors import (
    EttError,
    EventNotReached,
    FileFormatError,
    GrazingEvent,
    InputError,
    NonFiniteValues,
    NumericalError,
    OutputExists,
)
from .io.case import LoadedCase, load_case
from .io.case_system import build_system
from .io.ettfile import read_ett, write_ett
from .model.options import IntegratorOptions
from .model.problem import Event, Problem
from .model.system import System
from .version import __version__

__all__ = [
    "__version__",
    # problems
    "make_problem",
    "load_problem",
    "Problem",
    "Event",
    "IntegratorOptions",
    "LoadedCase",
    "load_case",
    "System",
    "build_system",
    # the engine
    "expand",
    "IntegratorCache",
    "EttMap",
    # files
    "read_ett",
    "write_ett",
    # statistics and references
    "moments",
    "probabilities",
    "quantiles",
    "simulate",
    # training
    "train",
    # errors
    "EttError",
    "InputError",
    "FileFormatError",
    "NumericalError",
    "EventNotReached",
    "GrazingEvent",
    "NonFiniteValues",
    "OutputExists",
]
