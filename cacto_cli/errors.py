"""Exception types that the CLI maps to exit codes.

``UserInputError`` (exit 2) is for anything the user can fix: a bad file, key, value or option.
``InternalFailure`` (exit 1) is for a failure of the tool itself that is not the user's fault.

The library does not know the command line: a bad argument of a library call is an
:class:`InvalidArgument` naming the argument (``region``, ``mesh``, ``workers`` …), and the CLI
layer reports it under the option the value came from (``--region``, ``--mesh``, ``--workers`` …).
"""

from __future__ import annotations

import difflib
import reprlib
from collections.abc import Iterable
from typing import Any

# The longest value an error message shows: an alias-expanded YAML list must not become a
# multi-megabyte line.
BRIEF_LIMIT = 80


def brief(value: Any, limit: int = BRIEF_LIMIT) -> str:
    """A bounded ``repr`` of ``value``: long lists, mappings and strings shown in part (``...``)."""
    text = _BRIEF.repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."


def suggest(name: str, candidates: Iterable[str]) -> str:
    """A ' (did you mean ...?)' suffix naming the closest candidate, or ''."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


_BRIEF = reprlib.Repr()
_BRIEF.maxlevel = 3
_BRIEF.maxlist = _BRIEF.maxtuple = _BRIEF.maxdict = _BRIEF.maxset = 8
_BRIEF.maxstring = _BRIEF.maxother = 60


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


class ConfigError(UserInputError):
    """A configuration value that is wrong: ``source: key: message``."""

    def __init__(self, source: str, key: str, message: str) -> None:
        super().__init__(f"{source}: {key}: {message}")
        self.source = source
        self.key = key
        self.message = message


class InvalidArgument(UserInputError):
    """A bad argument of a library call, e.g. an unknown region or a non-positive mesh.

    ``argument`` names the parameter, ``item`` optionally the entry of it that is wrong (a state name
    of ``fix``, a path of ``out_dir``), ``where`` optionally what it was checked against (a run).
    :meth:`render` spells the message with any name for the argument; the CLI passes the option.
    """

    def __init__(self, argument: str, message: str, *, item: str | None = None, where: str = "") -> None:
        self.argument = argument
        self.message = message
        self.item = item
        self.where = where
        super().__init__(self.render(argument))

    def render(self, name: str) -> str:
        """``[where: ]name[ item]: message``."""
        head = name if self.item is None else f"{name} {self.item}"
        text = f"{head}: {self.message}"
        return f"{self.where}: {text}" if self.where else text


class RegionError(InvalidArgument):
    """An evaluation region that the run's system does not have."""

    def __init__(self, region: str, valid: list[str], where: str = "") -> None:
        names = ", ".join(sorted(valid)) or "none"
        super().__init__("region", f"unknown region {region!r}; valid regions: {names}", where=where)
        self.region = region
        self.valid = sorted(valid)


class RunDirExistsError(UserInputError):
    """A new run directory was asked for where a non-empty one exists."""

    def __init__(self, path: str) -> None:
        super().__init__(f"{path}: run directory exists and is not empty")
        self.path = path


class WarmStartError(UserInputError):
    """A warm start that TO cannot start from: wrong shapes or values that are not finite."""
