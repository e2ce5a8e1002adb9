"""Building a system and a cost from their settings, checked against the plugin contract.

Shared by the configuration loader (which also adds the configured evaluation regions) and the TO
workers, which build their two plugins and nothing else: a plugin's option or contract error becomes
one line naming the config key (``system.dt``, ``cost.goal``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

from cacto_cli.contracts import (
    MAX_GRID_POINTS,
    REGION_KEYS,
    Cost,
    CostPlugin,
    PluginContractError,
    PluginOptionError,
    PluginUnavailableError,
    Region,
    System,
    SystemPlugin,
    check_declared_names,
    validate_cost,
    validate_region,
    validate_system,
)
from cacto_cli.errors import ConfigError, UserInputError, brief
from cacto_cli.plugin_options import OptionError
from cacto_cli.plugins import one_line, suggest
from cacto_cli.settings import PluginSettings

# The longest horizon (time steps) of a system: a TO problem of more stages needs gigabytes per solver.
MAX_HORIZON = 10_000


class PluginLookup(Protocol):
    """Where plugins are found by name (the registry)."""

    def system(self, name: str) -> SystemPlugin: ...

    def cost(self, name: str) -> CostPlugin: ...

    def owner(self, kind: str, name: str) -> str: ...


def _changed_options(plugin: SystemPlugin | CostPlugin, options: Mapping[str, Any]) -> list[str]:
    defaults = plugin.defaults()
    return [k for k, v in options.items() if k not in defaults or defaults[k] != v]


def _build_failure(
    kind: str,
    name: str,
    owner: str,
    plugin: SystemPlugin | CostPlugin,
    options: Mapping[str, Any],
    source: str,
    what: str,
    detail: str,
) -> ConfigError:
    """One line naming the plugin and, when the options differ from the defaults, those options.

    A plugin's ``build`` may fail in ways it did not foresee (a ZeroDivisionError for an option
    value); the options that differ from the defaults are the likely cause, so the key names the
    only one of them when there is one.
    """
    changed = _changed_options(plugin, options)
    key = f"{kind}.{changed[0]}" if len(changed) == 1 else kind
    with_options = ""
    if changed:
        with_options = " with " + ", ".join(f"{k}={options[k]!r}" for k in changed)
    return ConfigError(source, key, f"{owner}: {kind} {name!r} {what}{with_options}: {one_line(detail)}")


def exc_text(exc: BaseException) -> str:
    """An exception as ``Type: message`` on one line, at most 200 characters."""
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= 200 else text[:197] + "..."


def build_system(choice: PluginSettings, plugins: PluginLookup, source: str) -> System:
    """The system of ``choice`` built with its options and checked against the contract.

    Every failure is a one-line ConfigError (exit 2): a PluginOptionError under its option's key,
    anything else naming the plugin and the options that differ from the defaults.
    """
    plugin = plugins.system(choice.name)
    owner = plugins.owner("system", choice.name)
    options = dict(choice.options)
    try:
        built = plugin.build(plugin.build_input(options))
    except (PluginOptionError, OptionError) as exc:
        raise ConfigError(source, f"system.{exc.key}", exc.message) from None
    except PluginUnavailableError as exc:
        raise UserInputError(f"system {choice.name!r} is not available: {exc}") from None
    except Exception as exc:  # a plugin's own failure: one line, never a traceback
        detail = exc_text(exc)
        raise _build_failure(
            "system", choice.name, owner, plugin, options, source, "failed to build", detail
        ) from None
    try:
        system = validate_system(built)
        check_declared_names(plugin, system)
    except PluginContractError as exc:
        raise _build_failure(
            "system", choice.name, owner, plugin, options, source, "refused", str(exc)
        ) from None
    if system.horizon > MAX_HORIZON:
        key = "system.horizon" if "horizon" in choice.options else "system"
        message = f"a horizon of {system.horizon} steps is more than the {MAX_HORIZON} cacto supports"
        raise ConfigError(source, key, message)
    return system


def build_cost(choice: PluginSettings, system: System, plugins: PluginLookup, source: str) -> Cost:
    """The cost of ``choice`` built for ``system`` (the one it is paired with) and checked against it."""
    plugin = plugins.cost(choice.name)
    owner = plugins.owner("cost", choice.name)
    options = dict(choice.options)
    try:
        built = plugin.build(system, plugin.build_input(options))
    except (PluginOptionError, OptionError) as exc:
        raise ConfigError(source, f"cost.{exc.key}", exc.message) from None
    except PluginUnavailableError as exc:
        raise UserInputError(f"cost {choice.name!r} is not available: {exc}") from None
    except Exception as exc:
        detail = f"{exc_text(exc)} (building it for system {system.name!r})"
        raise _build_failure(
            "cost", choice.name, owner, plugin, options, source, "failed to build", detail
        ) from None
    try:
        return validate_cost(built, system)
    except PluginContractError as exc:
        raise _build_failure(
            "cost", choice.name, owner, plugin, options, source, "refused", str(exc)
        ) from None


def _finite(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(source, key, f"expected a finite number, got {brief(value)}")
    return float(value)


def _finite_list(source: str, key: str, value: Any, size: int) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != size:
        raise ConfigError(
            source, key, f"expected a list of {size} numbers (one per axis), got {brief(value)}"
        )
    return tuple(_finite(source, f"{key}[{i}]", v) for i, v in enumerate(value))


def _state_names(source: str, key: str, value: Any, state_names: tuple[str, ...]) -> None:
    if value not in state_names:
        raise ConfigError(source, key, f"unknown state {brief(value)}{suggest(str(value), state_names)}")


def build_region(
    source: str, name: str, raw: Any, state_names: tuple[str, ...], dt: float, horizon: int
) -> Region:
    """A region of ``evaluation.regions``, every value checked against the system and named by its key."""
    key = f"evaluation.regions.{name}"
    if not isinstance(raw, dict):
        raise ConfigError(source, key, "expected a mapping")
    for k in raw:
        if k not in REGION_KEYS:
            raise ConfigError(source, f"{key}.{k}", f"unknown key{suggest(str(k), REGION_KEYS)}")
    for k in ("axes", "low", "high", "mesh"):
        if k not in raw:
            raise ConfigError(source, f"{key}.{k}", "missing")
    axes = raw["axes"]
    if not isinstance(axes, list) or not 1 <= len(axes) <= 2:
        raise ConfigError(
            source, f"{key}.axes", f"expected a list of one or two state names, got {brief(axes)}"
        )
    for i, axis in enumerate(axes):
        _state_names(source, f"{key}.axes[{i}]", axis, state_names)
    low = _finite_list(source, f"{key}.low", raw["low"], len(axes))
    high = _finite_list(source, f"{key}.high", raw["high"], len(axes))
    for i, (lo, hi) in enumerate(zip(low, high, strict=True)):
        if lo > hi:
            raise ConfigError(source, f"{key}.high[{i}]", f"must be >= low[{i}] = {lo:g}, got {hi:g}")
    mesh = _finite(source, f"{key}.mesh", raw["mesh"])
    if mesh <= 0:
        raise ConfigError(source, f"{key}.mesh", f"must be > 0, got {mesh:g}")
    fixed_raw, sampled_raw = raw.get("fixed") or {}, raw.get("sampled") or {}
    for k, table in (("fixed", fixed_raw), ("sampled", sampled_raw)):
        if not isinstance(table, dict):
            raise ConfigError(source, f"{key}.{k}", f"expected a mapping of state names, got {brief(table)}")
        for state in table:
            _state_names(source, f"{key}.{k}", state, state_names)
    fixed = {str(s): _finite(source, f"{key}.fixed.{s}", v) for s, v in fixed_raw.items()}
    sampled = {}
    for state, pair in sampled_raw.items():
        lo, hi = _finite_list(source, f"{key}.sampled.{state}", pair, 2)
        if lo > hi:
            raise ConfigError(source, f"{key}.sampled.{state}", f"low {lo:g} > high {hi:g}")
        sampled[str(state)] = (lo, hi)
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ConfigError(source, f"{key}.seed", f"expected an integer in [0, 2**32), got {brief(seed)}")
    t0 = _finite(source, f"{key}.t0", raw.get("t0", 0.0))
    steps = t0 / dt
    if abs(steps - round(steps)) > 1e-6 or not 0 <= round(steps) <= horizon - 1:
        raise ConfigError(
            source,
            f"{key}.t0",
            f"must be a multiple of dt = {dt:g} in [0, {(horizon - 1) * dt:g}], got {t0:g}",
        )
    region = Region(name, tuple(axes), low, high, mesh, fixed, sampled, seed, t0)
    if region.point_count() > MAX_GRID_POINTS:
        raise ConfigError(
            source,
            f"{key}.mesh",
            f"{mesh:g} gives {region.point_count()} points, more than {MAX_GRID_POINTS}",
        )
    try:
        validate_region(region, state_names)
    except PluginContractError as exc:
        raise ConfigError(source, key, str(exc)) from None
    return region


def build_regions(system: System, configured: Mapping[str, Any], source: str) -> dict[str, Region]:
    """The system's own regions plus those the configuration adds."""
    regions = dict(system.regions)
    for name, raw in configured.items():
        regions[name] = build_region(source, str(name), raw, system.state_names, system.dt, system.horizon)
    return regions
