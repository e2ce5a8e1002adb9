"""Evaluation-cache keys of runs made before the ``task:`` section: their ``system:`` held the task."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cacto_cli.migrate.layout import StoredLayout


def problem_sections(
    system: Mapping[str, Any], task: Mapping[str, Any], layout: StoredLayout | None
) -> dict[str, Any]:
    """The ``system`` (and ``task``) entries of a cache key: as the run's layout keyed them, so
    that the results cached then stay valid."""
    if layout is not None and layout.system is not None:
        return {"system": dict(layout.system)}
    return {"system": dict(system), "task": dict(task)}
