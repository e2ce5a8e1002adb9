"""Parsers of the options the commands share: ``--x0``, ``--fix``, ``--label``.

Each turns the text of an option into the plain values the library takes, and reports a malformed
one as a one-line UserInputError naming the option.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.errors import UserInputError
from cacto_cli.run_dir import EVALUATION_TO_KEYS

# What ``--set`` may change in an evaluation of a run directory (``RunDir.use_overrides``).
RUN_SET_HELP = (
    "For this evaluation only (repeatable): executor.KEY=VALUE (where TO runs) or to.KEY=VALUE, KEY one of "
    + ", ".join(EVALUATION_TO_KEYS)
    + " (named in the outputs and the cache key)."
)


def parse_state(text: str | Any, names: tuple[str, ...], option: str = "--x0") -> np.ndarray:
    """'v1,v2,…' (or a sequence of numbers) -> a finite state vector of len(names)."""
    parts = [p.strip() for p in text.split(",")] if isinstance(text, str) else list(text)
    if isinstance(text, str) and parts == [""]:
        parts = []
    if len(parts) != len(names):
        raise UserInputError(
            f"{option}: expected {len(names)} comma-separated numbers ({', '.join(names)}), got {len(parts)}"
        )
    values = []
    for name, part in zip(names, parts, strict=True):
        try:
            value = float(part)
        except (TypeError, ValueError):
            raise UserInputError(f"{option}: {name} = {part!r} is not a number") from None
        if not math.isfinite(value):
            raise UserInputError(f"{option}: {name} must be finite, got {part!r}")
        values.append(value)
    return np.array(values)


def parse_fix(items: Sequence[str] | None, state_names: tuple[str, ...]) -> dict[str, float]:
    """``NAME=VALUE`` strings -> {state name: value}; unknown names and non-numbers are UserInputErrors."""
    fixed: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise UserInputError(f"--fix {item!r}: expected NAME=VALUE, e.g. vx=0")
        name, raw = (part.strip() for part in item.split("=", 1))
        if name not in state_names:
            raise UserInputError(
                f"--fix {item!r}: unknown state {name!r}; states are {', '.join(state_names)}"
            )
        try:
            value = float(raw)
        except ValueError:
            raise UserInputError(f"--fix {item!r}: {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise UserInputError(f"--fix {item!r}: the value must be finite")
        fixed[name] = value
    return fixed


def parse_labels(items: Sequence[str] | None) -> list[tuple[str, Path]]:
    """``NAME=RUN[,NAME=RUN…]`` (repeatable) -> [(group name, run directory)]."""
    pairs: list[tuple[str, Path]] = []
    for item in items or []:
        for part in item.split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise UserInputError(f"--label {part.strip()!r}: expected NAME=RUN, e.g. CACTO-SL=runs/s0")
            name, raw = (p.strip() for p in part.split("=", 1))
            if not name or not raw:
                raise UserInputError(f"--label {part.strip()!r}: expected NAME=RUN with both parts non-empty")
            pairs.append((name, Path(raw)))
    return pairs
