"""Checkpoint retention: which checkpoints of a run directory are kept, and removing the others.

Kept are the latest checkpoint (what ``cacto train --resume`` continues from; at the end of a run,
the final one), the ``keep`` most recent ones, and every checkpoint an evaluation refers to: an
``eval/NNNNNNN/`` output folder, or a JSON file under ``eval/`` (the grid-eval cache that learning
curves and studies read, their curve files) naming it. ``keep = 0`` keeps every checkpoint.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cacto_cli.learning.checkpoint import list_checkpoints

_NAME = re.compile(r"^\d{7,}$")
_FILE = re.compile(r"(?:^|[/\\])(\d{7,})\.h5$")
# A JSON file larger than any cacto writes under eval/ is not read (it cannot name more checkpoints).
_MAX_JSON_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class RetentionPlan:
    """The checkpoints of a run split into kept (with why) and removable, each sorted by updates."""

    kept: list[tuple[int, Path, str]] = field(default_factory=list)
    removed: list[tuple[int, Path]] = field(default_factory=list)


def _names_in(value: Any) -> Iterator[str]:
    """Checkpoint names a JSON value refers to: ``"checkpoint": "0000040"``, ``{"name": ...}``
    under a ``checkpoint`` key, or a path ending in ``NNNNNNN.h5``."""
    if isinstance(value, dict):
        for key, item in value.items():
            if key == "checkpoint" and isinstance(item, str) and _NAME.match(item):
                yield item
            elif key == "checkpoint" and isinstance(item, dict):
                name = item.get("name")
                if isinstance(name, str) and _NAME.match(name):
                    yield name
            yield from _names_in(item)
    elif isinstance(value, list):
        for item in value:
            yield from _names_in(item)
    elif isinstance(value, str):
        match = _FILE.search(value)
        if match:
            yield match.group(1)


def referenced_checkpoints(run_path: Path) -> set[str]:
    """The names (``0000040``) of the checkpoints that the run's ``eval/`` folder refers to."""
    eval_dir = run_path / "eval"
    found: set[str] = set()
    if not eval_dir.is_dir():
        return found
    for path in eval_dir.rglob("*"):
        if path.is_dir() and _NAME.match(path.name):
            found.add(path.name)
        elif path.suffix == ".json" and path.is_file():
            try:
                if path.stat().st_size > _MAX_JSON_BYTES:
                    continue
                found.update(_names_in(json.loads(path.read_text())))
            except (OSError, ValueError):
                continue  # an unreadable file refers to nothing; it never makes pruning fail
    return found


def plan_retention(run_path: Path, keep: int) -> RetentionPlan:
    """Which checkpoints of the run directory ``run_path`` to keep with ``keep`` recent ones."""
    checkpoints = list_checkpoints(run_path)
    if not checkpoints:
        return RetentionPlan()
    referenced = referenced_checkpoints(run_path) if keep > 0 else set()
    recent = {updates for updates, _ in checkpoints[-keep:]} if keep > 0 else set()
    latest = checkpoints[-1][0]
    plan = RetentionPlan()
    for updates, path in checkpoints:
        name = path.stem
        if keep == 0:
            why = "every checkpoint is kept (keep 0)"
        elif updates == latest:
            why = "latest: resume continues from it"
        elif name in referenced:
            why = "an evaluation refers to it"
        elif updates in recent:
            why = f"one of the last {keep}"
        else:
            plan.removed.append((updates, path))
            continue
        plan.kept.append((updates, path, why))
    return plan


def apply_retention(run_path: Path, keep: int) -> list[Path]:
    """Remove the checkpoints :func:`plan_retention` does not keep; returns the removed files."""
    removed = []
    for _, path in plan_retention(run_path, keep).removed:
        path.unlink(missing_ok=True)
        removed.append(path)
    return removed
