"""The ``task:`` configuration section: the experiment around a system's dynamics, owned by cacto.

Time step, horizon, integrator (for continuous dynamics), the box initial states are drawn from,
the state scales of the networks' inputs, the control limits, the states of ``cacto evaluate`` and
named regions. A system plugin suggests values (``SystemPlugin.task_defaults``, and from its build
``Dynamics.sampling_low`` …); the configuration's ``task:`` keys and ``--set task.KEY=…`` override
them. ``null`` (the stored form of an unset key) means "what the system suggests, else cacto's rule":
the state scales are max(|low|, |high|) of the sampling box, the integrator ``rk4`` with one substep.

Earlier configurations gave these keys in ``system:``; :mod:`cacto_cli.migrate.task_keys` moves
them here on load.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from cacto_cli.errors import ConfigError, brief, suggest
from cacto_cli.integrators import INTEGRATORS

# The longest horizon (time steps): a TO problem of more stages needs gigabytes per solver.
MAX_HORIZON = 10_000
# The largest magnitude of a number the configuration takes without a range of its own (plugin
# options, task vectors): squares and products of such numbers stay far from float64's overflow.
MAX_MAGNITUDE = 1e9
# The longest time step (s), the most integrator substeps per step (each one is expanded in the
# symbolic dynamics) and the most evaluation states.
MAX_DT = 1e3
MAX_SUBSTEPS = 1000
MAX_EVALUATION_STATES = 10_000

VECTOR_KEYS = ("sampling_low", "sampling_high", "state_scale", "control_max")
TASK_KEYS = (
    "dt",
    "horizon",
    "integrator",
    "substeps",
    *VECTOR_KEYS,
    "evaluation_states",
    "regions",
)
# What each key means, for ``cacto config show``, ``cacto systems NAME`` and the README's table.
TASK_HELP = {
    "dt": "time step (s) of the discrete dynamics",
    "horizon": "T: time steps of an episode (2 … 10000)",
    "integrator": "continuous dynamics only: euler, semi_implicit_euler (x = [q, q̇]) or rk4 (default)",
    "substeps": "continuous dynamics only: integrator steps per time step (default 1)",
    "sampling_low": "lower corner of the box of initial states (one number per state)",
    "sampling_high": "upper corner of the box of initial states",
    "state_scale": "the networks' input scales (default: max(∣low∣, ∣high∣) of the sampling box)",
    "control_max": "control limits u_max (one per control): the policy's scale and the penalty's",
    "evaluation_states": "initial states of `cacto evaluate` (rows of one number per state)",
    "regions": "named evaluation regions added to the system's (same form as evaluation.regions)",
}


@dataclass(frozen=True)
class TaskSettings:
    """A resolved ``task:`` section; ``None`` is "what the system suggests" (resolved at build)."""

    dt: float | None = None
    horizon: int | None = None
    integrator: str | None = None
    substeps: int | None = None
    sampling_low: tuple[float, ...] | None = None
    sampling_high: tuple[float, ...] | None = None
    state_scale: tuple[float, ...] | None = None
    control_max: tuple[float, ...] | None = None
    evaluation_states: tuple[tuple[float, ...], ...] | None = None
    regions: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The stored form: lists for tuples, ``None`` kept (YAML ``null``)."""
        out: dict[str, Any] = {}
        for key in TASK_KEYS:
            value = getattr(self, key)
            if key == "evaluation_states" and value is not None:
                value = [list(row) for row in value]
            elif isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, Mapping):
                value = copy.deepcopy(dict(value))
            out[key] = value
        return out

    @classmethod
    def from_dict(cls, stored: Mapping[str, Any]) -> TaskSettings:
        """The inverse of :meth:`to_dict` (values already checked by :func:`resolve_task`)."""
        values: dict[str, Any] = {}
        for key in TASK_KEYS:
            value = stored.get(key)
            if key == "evaluation_states" and value is not None:
                value = tuple(tuple(row) for row in value)
            elif isinstance(value, list):
                value = tuple(value)
            values[key] = value
        values["regions"] = copy.deepcopy(dict(stored.get("regions") or {}))
        return cls(**values)

    def is_unset(self) -> bool:
        """Whether every key is left to the system (what a first-contract system requires)."""
        return self == TaskSettings()


def _number(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(source, key, f"expected a finite number, got {brief(value)}")
    if abs(value) > MAX_MAGNITUDE:
        raise ConfigError(
            source, key, f"must be in [-{MAX_MAGNITUDE:g}, {MAX_MAGNITUDE:g}], got {brief(value)}"
        )
    return float(value)


def _vector(source: str, key: str, value: Any) -> list[float] | None:
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(source, key, f"expected a list of numbers (one per component), got {brief(value)}")
    return [_number(source, f"{key}[{i}]", v) for i, v in enumerate(value)]


def _check_value(source: str, prefix: str, key: str, value: Any) -> Any:
    """One task value in stored form; a wrong type or range is a ConfigError naming ``prefix.key``."""
    name = f"{prefix}.{key}"
    if key == "dt":
        if value is None:
            return None
        dt = _number(source, name, value)
        if not 0 < dt <= MAX_DT:
            rule = "> 0" if dt <= 0 else f"in (0, {MAX_DT:g}]"
            raise ConfigError(source, name, f"must be {rule}, got {brief(value)}")
        return dt
    if key == "horizon":
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= MAX_HORIZON:
            raise ConfigError(source, name, f"must be an integer in 2..{MAX_HORIZON}, got {brief(value)}")
        return value
    if key == "integrator":
        if value is not None and value not in INTEGRATORS:
            hint = suggest(str(value), INTEGRATORS)
            raise ConfigError(
                source, name, f"must be one of {', '.join(INTEGRATORS)} or null, got {brief(value)}{hint}"
            )
        return value
    if key == "substeps":
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_SUBSTEPS
        ):
            # Below the range the message is the one it always was; above, it names the limit.
            limit = (
                ""
                if isinstance(value, int) and not isinstance(value, bool) and value < 1
                else f" (at most {MAX_SUBSTEPS})"
            )
            raise ConfigError(source, name, f"must be an integer >= 1{limit} or null, got {brief(value)}")
        return value
    if key in VECTOR_KEYS:
        vector = _vector(source, name, value)
        if vector is not None and key in ("state_scale", "control_max"):
            for i, v in enumerate(vector):
                if v <= 0:
                    raise ConfigError(source, f"{name}[{i}]", f"must be > 0, got {v:g}")
        return vector
    if key == "evaluation_states":
        if value is None:
            return None
        if not isinstance(value, list) or not value or len(value) > MAX_EVALUATION_STATES:
            raise ConfigError(
                source,
                name,
                f"expected a list of 1 to {MAX_EVALUATION_STATES} states (lists of numbers), "
                f"got {brief(value)}",
            )
        rows = [_vector(source, f"{name}[{i}]", row) for i, row in enumerate(value)]
        return rows
    if key == "regions":
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ConfigError(source, name, f"expected a mapping of named regions, got {brief(value)}")
        return copy.deepcopy(value)
    raise ConfigError(source, name, f"unknown key{suggest(key, TASK_KEYS)}")


def resolve_task(
    raw: Mapping[str, Any], defaults: Mapping[str, Any], source: str, prefix: str = "task"
) -> dict[str, Any]:
    """The stored form of a ``task:`` section: ``raw`` over the system's ``defaults``, every key
    checked (``file: task.KEY: message``), every key present (``None`` where nothing is given)."""
    for key in raw:
        if key not in TASK_KEYS:
            raise ConfigError(source, f"{prefix}.{key}", f"unknown key{suggest(str(key), TASK_KEYS)}")
    out = {}
    for key in TASK_KEYS:
        value = raw[key] if key in raw else copy.deepcopy(defaults.get(key))
        out[key] = _check_value(source, prefix, key, value)
    low, high = out["sampling_low"], out["sampling_high"]
    if low is not None and high is not None and len(low) == len(high):
        check_sampling_box(source, prefix, low, high)
    return out


def check_sampling_box(source: str, prefix: str, low: Iterable[float], high: Iterable[float]) -> None:
    """A :class:`ConfigError` ``PREFIX.sampling_high[i]`` where the box is empty along state i."""
    for i, (lo, hi) in enumerate(zip(low, high, strict=True)):
        if lo >= hi:
            raise ConfigError(
                source,
                f"{prefix}.sampling_high[{i}]",
                f"must be greater than sampling_low[{i}] = {lo:g}, got {hi:g}",
            )


def task_markdown_table() -> str:
    """The README's table of the ``task:`` keys (every default is the system's suggestion)."""
    lines = ["| key | meaning |", "| --- | --- |"]
    for key in TASK_KEYS:
        text = TASK_HELP[key]
        lines.append(f"| `task.{key}` | {text[0].upper() + text[1:]}. |")
    return "\n".join(lines)
