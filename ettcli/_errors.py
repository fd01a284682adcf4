"""Domain exceptions.

Every error a user can cause is an :class:`EttError`. The CLI boundary turns one into a
single line on stderr and a non-zero exit code; nothing below the CLI prints or exits.

Messages follow one shape: *where* (a YAML path such as ``case.yaml: event.t_max`` or a
flag such as ``--samples``), *what was received*, and *the fix*.
"""

from __future__ import annotations


class EttError(Exception):
    """Base class of every error ett reports to a user."""

    exit_code = 2

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:  # one line, always
        return " ".join(self.message.split())


class InputError(EttError):
    """Bad input: a case file, an uncertainty file, a flag, an expression."""

    exit_code = 2

    def __init__(self, where: str, message: str):
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class FileFormatError(EttError):
    """A file that is not an ETT file, or of an unsupported format version."""

    exit_code = 2


class NumericalError(EttError):
    """The mathematics failed: event not reached, grazing event, non-finite values."""

    exit_code = 3


class EventNotReached(NumericalError):
    pass


class GrazingEvent(NumericalError):
    pass


class DoubleRootEvent(GrazingEvent):
    """The event function has a (near-)double root along the nominal trajectory."""


class EventAtStart(NumericalError):
    """The initial state already lies on the event manifold."""


class NonFiniteValues(NumericalError):
    pass


class OutputExists(EttError):
    exit_code = 2


def fmt_value(value, limit: int = 80) -> str:
    """Echo a received value compactly for an error message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
