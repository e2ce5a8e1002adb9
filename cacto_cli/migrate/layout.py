"""The layout of a run directory: ``layout.json`` names its version; an older run is read as today's.

- 0: made before the ``task:`` section (no ``layout.json``; config.yaml's ``system:`` holds the
  task keys; checkpoints carry :func:`~.hashes.pre_task_hash`, the evaluation cache is keyed so);
- 1: made by release 1 (no ``layout.json``; a ``task:`` section; checkpoints carry
  :func:`~.hashes.release_1_hash`);
- 2: ``layout.json`` with ``{"layout_version": 2}``; checkpoints carry the stable hash of
  :mod:`cacto_cli.run_hash`.

An older run is converted in memory when opened and keeps its layout on disk: no ``layout.json``
is added and config.yaml is stored back in its layout, so that it keeps accepting the hashes its
release gave its checkpoints.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cacto_cli.errors import UserInputError
from cacto_cli.files import atomic_write_text
from cacto_cli.migrate.hashes import pre_task_hash, release_1_hash

LAYOUT_VERSION = 2
LAYOUT_FILE = "layout.json"


@dataclass(frozen=True)
class StoredLayout:
    """How a run directory was written: its layout version and, for layout 0, its system section."""

    version: int = LAYOUT_VERSION
    system: Mapping[str, Any] | None = None  # layout 0: the stored system section, task keys inside

    @property
    def current(self) -> bool:
        """Whether the run was written in today's layout."""
        return self.version == LAYOUT_VERSION


def read_layout(folder: Path, stored: Mapping[str, Any]) -> StoredLayout:
    """The layout of the run directory ``folder`` whose config.yaml holds ``stored``."""
    path = folder / LAYOUT_FILE
    if not path.exists():
        if "task" in stored:
            return StoredLayout(1)
        system = stored.get("system")
        return StoredLayout(0, copy.deepcopy(dict(system)) if isinstance(system, Mapping) else None)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UserInputError(f"{path}: not a readable layout file ({exc})") from None
    version = data.get("layout_version") if isinstance(data, dict) else None
    if isinstance(version, bool) or not isinstance(version, int) or not 2 <= version <= LAYOUT_VERSION:
        raise UserInputError(
            f"{path}: layout_version must be an integer 2..{LAYOUT_VERSION}, got {version!r} "
            "(a run directory of a newer cacto?)"
        )
    return StoredLayout(version)


def write_layout(folder: Path) -> None:
    """Mark a new run directory as written in today's layout."""
    atomic_write_text(folder / LAYOUT_FILE, json.dumps({"layout_version": LAYOUT_VERSION}) + "\n")


def stored_form(resolved: Mapping[str, Any], layout: StoredLayout) -> dict[str, Any]:
    """A resolved configuration as the run's layout stores it in config.yaml."""
    if layout.system is None:
        return dict(resolved)
    stored = {k: v for k, v in resolved.items() if k != "task"}
    stored["system"] = copy.deepcopy(dict(layout.system))
    return stored


def earlier_hashes(resolved: Mapping[str, Any], layout: StoredLayout) -> set[str]:
    """The configuration hashes that the checkpoints of an older run may carry besides today's."""
    if layout.current:
        return set()
    hashes = {release_1_hash(resolved)}
    if layout.system is not None:
        hashes.add(pre_task_hash(resolved, layout.system))
    return hashes
