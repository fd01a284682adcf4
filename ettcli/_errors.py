"""Domain exceptions.

Every error a user can cause is an :class:`EttError`. The CLI boundary turns one into a
single line on stderr and a non-zero exit code; nothing below the CLI prints or exits.

Messages follow one shape: *where* (a YAML path such as ``case.yaml: event.t_max`` or a
neutral option name such as ``samples``, which the CLI maps to its flag), *what was received*, and *the fix*.
"""

from __future__ import annotations


class EttError(Exception):
    """Base class of every error ett reports to a user.

    ``str(error)`` is one line; ``exit_code`` is the CLI's exit status (2 input, 3 numerical).

    Example:
        >>> import ettcli
        >>> try:
        ...     ettcli.make_problem(state=["x"], dynamics={"x": "-x"}, initial_state={"x": 1.0},
        ...                         event={"time": 1.0}, variables=["y"], order=1)
        ... except ettcli.EttError as exc:
        ...     print(exc.exit_code, exc)
        2 make_problem: variables[0]: 'y' is not a state or parameter (x)
    """

    exit_code = 2

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:  # one line, always
        return " ".join(self.message.split())


class InputError(EttError):
    """Bad input: a case file, an uncertainty file, a flag, an argument, an expression (exit 2).

    Args:
        where: the location (a YAML path such as ``case.yaml: event.t_max``, an argument such
            as ``make_problem: order``); the CLI maps a neutral location to its flag.
        message: what was received and the fix.

    Example:
        >>> from ettcli import InputError
        >>> str(InputError("order", "got 0; give an integer from 1 to 12"))
        'order: got 0; give an integer from 1 to 12'
    """

    exit_code = 2

    def __init__(self, where: str, message: str):
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class FileFormatError(EttError):
    """A file that is not an ETT file, or of an unsupported format version (exit 2).

    Example:
        >>> import ettcli
        >>> try:
        ...     ettcli.read_ett("README.md")
        ... except ettcli.FileFormatError as exc:
        ...     print(exc.exit_code)
        2
    """

    exit_code = 2


class NumericalError(EttError):
    """The mathematics failed: event not reached, grazing event, non-finite values (exit 3).

    Example:
        >>> from ettcli import NumericalError
        >>> NumericalError("the shooting did not converge").exit_code
        3
    """

    exit_code = 3


class EventNotReached(NumericalError):
    """The event function does not cross zero before ``t_max`` (exit 3).

    Example:
        >>> from ettcli import EventNotReached, NumericalError
        >>> issubclass(EventNotReached, NumericalError)
        True
    """


class GrazingEvent(NumericalError):
    """The nominal trajectory is tangent to the event manifold (exit 3).

    Example:
        >>> from ettcli import GrazingEvent, NumericalError
        >>> issubclass(GrazingEvent, NumericalError)
        True
    """


class DoubleRootEvent(GrazingEvent):
    """The event function has a (near-)double root along the nominal trajectory."""


class EventAtStart(NumericalError):
    """The initial state already lies on the event manifold."""


class TrainingDiverged(NumericalError):
    """Training diverged: non-finite parameters or loss, or the model's integration failed (exit 3).

    Example:
        >>> from ettcli._errors import TrainingDiverged, NumericalError
        >>> issubclass(TrainingDiverged, NumericalError)
        True
    """


class NonFiniteValues(NumericalError):
    """A trajectory, a coefficient or a statistic came out NaN or infinite (exit 3).

    Example:
        >>> from ettcli import NonFiniteValues, NumericalError
        >>> issubclass(NonFiniteValues, NumericalError)
        True
    """


class OutputExists(EttError):
    exit_code = 2


def fmt_value(value, limit: int = 80) -> str:
    """Echo a received value compactly for an error message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
