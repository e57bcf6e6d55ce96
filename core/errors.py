"""The user-input error and the environment error.

A value the user gave (a config file or value, a command-line flag, an input file) that breaks a
rule raises :class:`InputError`; the command line prints it as one line and exits with status 2.
A machine that cannot do what was asked (a full disk, a folder another tidal command is writing)
raises :class:`EnvironmentProblem` (status 4); the command line maps ``OSError`` there too.
Misuse of the library by code (a wrong array shape passed by a caller, an unknown option name in
a function call) raises the ordinary ``ValueError`` or ``TypeError`` instead, so a bug never reads
as the user's fault.
"""
from __future__ import annotations

import reprlib
from typing import Any


class InputError(Exception):
    """Bad user input, with a complete one-line message.

    ``str(err)`` is ``<field> must <rule>, got <value>``.

    Parameters
    ----------
    field : str
        The dotted name of what was wrong (``diaphragm.r``, ``skin.fat.thickness``, ``recording``).
        Library code names config fields and files, never command-line flags; the command line
        maps fields to its flags.
    rule : str
        What the value must do, as a verb phrase (``be in (0, 1.5]``).
    value : Any
        The value received (shown with ``repr``).
    """

    def __init__(self, field: str, rule: str, value: Any):
        self.field, self.rule, self.value = field, rule, value
        super().__init__(f"{field} must {rule}, got {_shown(value)}")

    def renamed(self, field: str) -> "InputError":
        """The same error about ``field`` (e.g. the flag that carried the value)."""
        return InputError(field, self.rule, self.value)


def _shown(value: Any) -> str:
    """``repr(value)``, cut to a readable length: a config may hold 50,000 numbers where one belongs,
    and the message must stay one line a person reads."""
    return _REPR.repr(value)


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 400   # long enough for any path, short enough to read
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8
_REPR.maxlevel = 3


class EnvironmentProblem(InputError):
    """The machine, not the request, is at fault: a full disk, no permission, a busy folder.

    The same one-line form as :class:`InputError` (``<field> must <rule>, got <value>``); the
    command line exits with status 4 instead of 2.
    """


def invalid(field: str, rule: str, value: Any) -> ValueError:
    """A ``ValueError`` in the house form, for values a *caller* passed wrongly (API misuse).

    Raise it: ``raise invalid("degree", "be a non-negative integer", degree)``.

    Parameters
    ----------
    field : str
        The argument's name.
    rule : str
        What the value must do, as a verb phrase.
    value : Any
        The value received (shown with ``repr``).

    Returns
    -------
    ValueError
        With the message ``<field> must <rule>, got <value>``.
    """
    return ValueError(f"{field} must {rule}, got {value!r}")


class caller_error:
    """Context manager: inside it, a validator's :class:`InputError` becomes a ``ValueError``.

    Library code that checks its arguments with ``core.validate`` (the one validator per rule)
    uses it, because values reaching such code come from other code, not from the user.
    """

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None and issubclass(exc_type, InputError):
            raise ValueError(str(exc)) from None
        return False
