"""Errors that end a run with one clear line and a documented exit code."""

from __future__ import annotations

EXIT_OK = 0
EXIT_VERIFY_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_UNREACHABLE = 3
EXIT_OUTPUT = 4
EXIT_INTERRUPTED = 130


class InterlockError(Exception):
    """Base class: ``str(err)`` is the one line shown to the user; ``exit_code`` is the process status."""

    exit_code = EXIT_BAD_INPUT


class BadInputError(InterlockError):
    """The mesh or an option cannot be used (exit 2)."""

    exit_code = EXIT_BAD_INPUT


class UnreachableError(InterlockError):
    """The requested puzzle cannot be made within the limits (exit 3)."""

    exit_code = EXIT_UNREACHABLE

    def __init__(self, message: str, best_pieces: int = 0):
        super().__init__(message)
        self.best_pieces = best_pieces


class OutputError(InterlockError):
    """The output folder cannot be written (exit 4)."""

    exit_code = EXIT_OUTPUT
