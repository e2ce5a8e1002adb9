"""Evaluation-cache keys of earlier code, so that the grid results it cached are found again.

Runs made before the ``task:`` section keyed their results with their stored ``system:`` section
(the task inside it). Until this release a key held every ``to`` key (today's leaves out those at
their baseline, so that a new TO setting at its default keeps the keys); release 1 held the ``to``
keys it knew."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cacto_cli.migrate.hashes import RELEASE_1_KEYS
from cacto_cli.migrate.layout import StoredLayout
from cacto_cli.run_hash import at_baseline

# The ``to`` keys of release 1's cache keys (before to.codegen and to.cache_dir).
RELEASE_1_GRID_TO = (
    "solver",
    "tol",
    "max_iter",
    "print_level",
    "control_bounds",
    "linear_solver",
    "acceptable_tol",
    "max_seconds",
    "warm_start_limit",
)


def problem_sections(
    system: Mapping[str, Any], task: Mapping[str, Any], layout: StoredLayout | None
) -> dict[str, Any]:
    """The ``system`` (and ``task``) entries of a cache key: as the run's layout keyed them, so
    that the results cached then stay valid."""
    if layout is not None and layout.system is not None:
        return {"system": dict(layout.system)}
    return {"system": dict(system), "task": dict(task)}


def _at_baseline(options: Mapping[str, Any]) -> bool:
    return all(at_baseline("to", k, v) for k, v in options.items())


def earlier_keys(key: Mapping[str, Any], grid_to: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The keys earlier code gave the result that ``key`` names today; ``grid_to``: every ``to``
    key a grid depends on. A form is offered only where the keys it lacks are at their baseline
    (the earlier code could not have set them otherwise)."""
    found: list[dict[str, Any]] = []
    known = {k: v for k, v in grid_to.items() if k in RELEASE_1_KEYS["to"]}
    if not _at_baseline({k: v for k, v in grid_to.items() if k not in known}):
        return found
    found.append({**key, "to": dict(known)})
    if _at_baseline({k: v for k, v in known.items() if k not in RELEASE_1_GRID_TO}):
        found.append({**key, "to": {k: v for k, v in known.items() if k in RELEASE_1_GRID_TO}})
    return [form for form in found if form != key]
