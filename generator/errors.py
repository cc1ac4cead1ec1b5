"""Errors that end a run with one clear line and a documented exit code.

One family: :class:`InterlockError`. Bad input (:class:`BadInputError`) is also a :class:`ValueError` and
output problems (:class:`OutputError`) are also an :class:`OSError`, so a Python caller can catch them the
usual way. Messages name the parameter at fault with :func:`param`: ``str(err)`` says ``pieces=1`` (the
Python API's name), and the command line shows the same message with its flag, ``--pieces 1``
(:meth:`InterlockError.cli_message`).
"""

from __future__ import annotations

import re

EXIT_OK = 0
EXIT_VERIFY_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_UNREACHABLE = 3
EXIT_OUTPUT = 4
EXIT_INTERRUPTED = 130

# A parameter reference inside a message: OPEN name [= value] CLOSE (private characters, never shown).
_OPEN, _CLOSE = "\u27e6", "\u27e7"
_REFERENCE = re.compile(f"{_OPEN}([a-z_]+)(?:=(.*?))?{_CLOSE}")

#: Python parameter name -> command-line flag, where the two differ beyond ``_`` -> ``-``.
_FLAGS = {"max_memory_mb": "--max-memory", "render": "--no-render"}


def param(name: str, value: object = None) -> str:
    """A reference to parameter ``name`` (with the ``value`` given, if any) for an error message.

    Parameters
    ----------
    name : str
        The Python parameter name, e.g. ``"time_limit"``.
    value : object, optional
        The value as it should be shown, already formatted (e.g. ``f"{x:g}"``).

    Returns
    -------
    str
        A marker that :class:`InterlockError` renders as ``time_limit=5`` for Python callers and as
        ``--time-limit 5`` on the command line.
    """
    return f"{_OPEN}{name}{_CLOSE}" if value is None else f"{_OPEN}{name}={value}{_CLOSE}"


#: How a bare reference reads for Python callers, where the parameter's name alone would not.
_PYTHON_BARE = {"render": "render=False", "force": "force=True", "out": "folder", "repair": "repair=True", "labels": "labels=True"}


def _as_python(match: re.Match) -> str:
    name, value = match.group(1), match.group(2)
    if value is None:
        return _PYTHON_BARE.get(name, name)
    return f"{name}={value}"


def _as_flag(match: re.Match) -> str:
    name, value = match.group(1), match.group(2)
    flag = _FLAGS.get(name, "--" + name.replace("_", "-"))
    return flag if value is None else f"{flag} {value}"


def render(message: str, cli: bool = False) -> str:
    """A message with :func:`param` markers as Python callers read it (``size=80``) or, with ``cli``, as the
    command line shows it (``--size 80``); used for warnings, which are not exceptions."""
    return _REFERENCE.sub(_as_flag if cli else _as_python, message)


class InterlockError(Exception):
    """Base class: ``str(err)`` is the one line shown to the user; ``exit_code`` is the process status."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, message: str, *args: object) -> None:
        super().__init__(message, *args)
        self.message = message  # with parameter markers; see :func:`param`

    def __str__(self) -> str:
        return _REFERENCE.sub(_as_python, self.message)

    def cli_message(self) -> str:
        """The message as the command line shows it: parameters named by their flags."""
        return _REFERENCE.sub(_as_flag, self.message)


class BadInputError(InterlockError, ValueError):
    """The mesh or an option cannot be used (exit 2)."""

    exit_code = EXIT_BAD_INPUT


class UnreachableError(InterlockError):
    """The requested puzzle cannot be made within the limits (exit 3)."""

    exit_code = EXIT_UNREACHABLE

    def __init__(self, message: str, best_pieces: int = 0):
        super().__init__(message)
        self.best_pieces = best_pieces


class OutputError(InterlockError, OSError):
    """The output folder cannot be written (exit 4)."""

    exit_code = EXIT_OUTPUT

    def __str__(self) -> str:  # OSError has its own __str__; keep the one-line message
        return InterlockError.__str__(self)
