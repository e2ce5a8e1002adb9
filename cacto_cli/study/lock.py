"""One ``cacto study`` at a time per study directory: ``OUT/.study.lock`` holds the owner's pid.

A second invocation on the same directory would train the same runs twice at once; it is refused
while the owner lives. A lock left by a process that no longer exists (``kill -9``) is taken over.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from cacto_cli.errors import UserInputError

LOCK_FILE = ".study.lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def _owner(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


@contextmanager
def study_lock(out: Path) -> Iterator[Path]:
    """Hold ``out/.study.lock`` for the duration; a live owner other than this process is refused."""
    path = out / LOCK_FILE
    for _attempt in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            owner = _owner(path)
            if owner is not None and owner != os.getpid() and _alive(owner):
                raise UserInputError(
                    f"{out}: another cacto study (pid {owner}) is running on this study directory"
                ) from None
            path.unlink(missing_ok=True)  # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as handle:
            handle.write(f"{os.getpid()}\n")
        break
    else:
        raise UserInputError(f"{out}: cannot take the study lock {path}")
    try:
        yield path
    finally:
        if _owner(path) == os.getpid():
            path.unlink(missing_ok=True)
