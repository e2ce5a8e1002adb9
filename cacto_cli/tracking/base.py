"""The tracking interface and what every backend shares: the kind in use and a row's scalars."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

TRACKING_EXTRA = 'pip install "cacto[tracking]"'
# The tag family of the second axis: the same scalars against the TO episodes solved so far.
BY_EPISODE = "by_episode"
# Keys of a metrics row that are its axes or its kind, not scalars of their own.
NOT_SCALARS = ("type",)


class Tracker(Protocol):
    """Where a run's metrics, config and figures go besides metrics.jsonl."""

    def log_row(self, record: Mapping[str, Any]) -> None:
        """One metrics row: every scalar at step ``updates`` and, as ``by_episode/…``, at ``to_episodes``."""

    def log_config(self, text: str, step: int = 0) -> None:
        """The resolved configuration (YAML text), at a step (updates)."""

    def log_image(self, tag: str, path: Path, step: int) -> None:
        """A PNG figure at a step (updates)."""

    def close(self) -> None:
        """Flush and release what the tracker holds."""


def installed(module: str) -> bool:
    """Whether a package can be imported here (without importing it)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def resolve_kind(kind: str) -> str:
    """``training.tracking`` made concrete: ``auto`` is tensorboard when installed, else none (silently)."""
    if kind == "auto":
        return "tensorboard" if installed("tensorboard") else "none"
    return kind


def scalars_of(record: Mapping[str, Any]) -> dict[str, float]:
    """The numeric fields of a metrics row (booleans as 0/1), finite ones only, in row order."""
    out: dict[str, float] = {}
    for key, value in record.items():
        if key in NOT_SCALARS or isinstance(value, str) or not isinstance(value, (int, float)):
            continue
        number = float(value)
        if math.isfinite(number):
            out[key] = number
    return out


def steps_of(record: Mapping[str, Any]) -> tuple[int, int]:
    """The two axes of a row: (updates, to_episodes)."""
    return int(record.get("updates", 0)), int(record.get("to_episodes", 0))
