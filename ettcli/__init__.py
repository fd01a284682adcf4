"""ett: Event Transition Tensors for neural ODEs.

The public API is small; the CLI (``ett``) is built on it:

>>> from ettcli import load_case, build_system, expand
>>> case = load_case("cases/kepler_sphere/case.yaml")
>>> ett = expand(build_system(case))
>>> ett.evaluate([[1e-3, 0, 0, 0]])
"""

from ._version import __version__

from ._case import LoadedCase, load_case
from ._errors import EttError, EventNotReached, FileFormatError, GrazingEvent, InputError, NonFiniteValues, NumericalError
from ._ettmap import EttMap
from ._api import expand
from ._system import System, build_system

__all__ = [
    "__version__",
    "LoadedCase",
    "load_case",
    "System",
    "build_system",
    "expand",
    "EttMap",
    "EttError",
    "InputError",
    "FileFormatError",
    "NumericalError",
    "EventNotReached",
    "GrazingEvent",
    "NonFiniteValues",
]
