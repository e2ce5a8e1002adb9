"""Exception types that the CLI maps to exit codes.

``UserInputError`` (exit 2) is for anything the user can fix: a bad file, key, value or option.
``InternalFailure`` (exit 1) is for a failure of the tool itself that is not the user's fault.
"""

from __future__ import annotations


class CactoError(Exception):
    """Base class of every error the CLI reports as one line."""

    exit_code = 1


class UserInputError(CactoError):
    """Bad input: a file, key, value or option the user can correct (exit code 2)."""

    exit_code = 2


class InternalFailure(CactoError):
    """The tool failed for a reason that is not bad input (exit code 1)."""

    exit_code = 1


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that the same clean-up runs (exit 143)."""
