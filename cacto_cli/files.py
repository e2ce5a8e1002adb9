"""Small file-system helpers shared by the commands' outputs."""

from __future__ import annotations

import os
from pathlib import Path

from cacto_cli.errors import InvalidArgument


def ensure_dir(path: str | os.PathLike[str], argument: str = "out_dir") -> Path:
    """Create ``path`` (and its parents) if needed; a failure is an :class:`InvalidArgument` naming it."""
    target = Path(path)
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        message = f"cannot create the directory ({exc.strerror or exc})"
        raise InvalidArgument(argument, message, item=str(target)) from None
    return target
