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


class InputErrors(InputError):
    """Several bad inputs found at once (a case's validation reports up to :data:`MAX_REPORTED`).

    The first line is the first error exactly as a single :class:`InputError` would give it;
    each further error follows on its own line (``  also: <where>: <message>``).

    Args:
        errors: the :class:`InputError` s, in the order found (at least one).
        more: how many further errors were found but not listed.

    Example:
        >>> from ettcli.errors import InputError, InputErrors
        >>> print(InputErrors([InputError("a.b", "unknown key"), InputError("c", "missing")]))
        a.b: unknown key
          also: c: missing
    """

    def __init__(self, errors: list, more: int = 0):
        first = errors[0]
        super().__init__(first.where, first.message[len(first.where) + 2:] if first.where else first.message)
        self.message = first.message
        self.errors = list(errors)
        self.more = more

    def __str__(self) -> str:
        lines = [" ".join(e.message.split()) for e in self.errors]
        text = lines[0] + "".join(f"\n  also: {l}" for l in lines[1:])
        return text + (f"\n  and {self.more} more (fix these first)" if self.more else "")


#: the most errors of one case reported at once
MAX_REPORTED = 5


def raise_all(errors: list) -> None:
    """Raise the InputErrors collected in ``errors`` (none: nothing): one as itself, several
    together (up to :data:`MAX_REPORTED`, duplicates dropped)."""
    flat, seen = [], set()
    more = sum(getattr(e, "more", 0) for e in errors)  # found earlier but not listed
    for e in errors:
        for one in getattr(e, "errors", [e]):
            key = str(one)
            if key not in seen:
                seen.add(key)
                flat.append(one)
    if not flat:
        return
    if len(flat) == 1 and not more:
        raise flat[0]
    raise InputErrors(flat[:MAX_REPORTED], more + max(0, len(flat) - MAX_REPORTED))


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
        >>> from ettcli.errors import TrainingDiverged, NumericalError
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
    """An output file exists and ``force`` was not given (``write_ett``; the CLI's outputs
    likewise): nothing is overwritten (exit 2).

    Example:
        >>> from ettcli import EttError, OutputExists
        >>> issubclass(OutputExists, EttError), OutputExists.exit_code
        (True, 2)
    """

    exit_code = 2


def fmt_value(value, limit: int = 80) -> str:
    """Echo a received value compactly for an error message. A large nested value (a YAML
    document's aliases can make one of billions of items) is shown by :mod:`reprlib`, which
    stops after a few items per level, instead of ``repr`` of all of it."""
    if _small(value):
        text = repr(value)
    else:
        import reprlib

        short = reprlib.Repr()
        short.maxlevel, short.maxstring, short.maxother, short.maxlong = 3, limit, limit, limit
        short.maxlist = short.maxtuple = short.maxdict = short.maxset = 6
        text = short.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _small(value, budget: int = 200) -> bool:
    """Whether ``value`` has at most ``budget`` items in all (containers and their contents),
    counted without visiting more than that."""
    stack = [value]
    seen = 0
    while stack:
        v = stack.pop()
        seen += 1
        if seen > budget:
            return False
        if isinstance(v, dict):
            stack.extend(v.keys())
            stack.extend(v.values())
        elif isinstance(v, (list, tuple, set, frozenset)):
            stack.extend(v)
    return True


def is_path(value) -> bool:
    """Whether ``value`` names a file as :class:`pathlib.Path` takes one (a str or a path-like;
    not bytes, which ``Path`` refuses)."""
    return isinstance(value, str) or hasattr(value, "__fspath__")


def require_path(value, where: str, what: str) -> None:
    """An InputError naming ``where`` unless ``value`` is a path (:func:`is_path`); ``what`` is
    the fix's object, e.g. ``"the case file's path (a str or a pathlib.Path)"``."""
    if not is_path(value):
        raise InputError(where, f"got {fmt_value(value)} ({type(value).__name__}); give {what}")


def require_flag(value, where: str) -> bool:
    """``value`` as a bool if it is one (numpy's too), else an InputError naming ``where``: a
    truthy ``"no"`` must not switch an option on."""
    import numpy as np

    if not isinstance(value, (bool, np.bool_)):
        raise InputError(where, f"got {fmt_value(value)}; give True or False")
    return bool(value)
