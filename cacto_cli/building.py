"""Building a system and a cost from their settings, checked against the plugin contract.

Shared by the configuration loader (which also adds the configured evaluation regions) and the TO
workers, which build their two plugins and nothing else: a plugin's option or contract error becomes
one line naming the config key (``system.dt``, ``cost.goal``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from cacto_cli.contracts import (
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
from cacto_cli.errors import ConfigError, UserInputError
from cacto_cli.plugin_options import OptionError
from cacto_cli.plugins import one_line, suggest
from cacto_cli.settings import PluginSettings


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
        detail = f"{type(exc).__name__}: {exc}"
        raise _build_failure(
            "system", choice.name, owner, plugin, options, source, "failed to build", detail
        ) from None
    try:
        system = validate_system(built)
        check_declared_names(plugin, system)
        return system
    except PluginContractError as exc:
        raise _build_failure(
            "system", choice.name, owner, plugin, options, source, "refused", str(exc)
        ) from None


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
        detail = f"{type(exc).__name__}: {exc} (building it for system {system.name!r})"
        raise _build_failure(
            "cost", choice.name, owner, plugin, options, source, "failed to build", detail
        ) from None
    try:
        return validate_cost(built, system)
    except PluginContractError as exc:
        raise _build_failure(
            "cost", choice.name, owner, plugin, options, source, "refused", str(exc)
        ) from None


def build_region(source: str, name: str, raw: Any, state_names: tuple[str, ...]) -> Region:
    """A region of ``evaluation.regions`` checked against the system's state names."""
    key = f"evaluation.regions.{name}"
    if not isinstance(raw, dict):
        raise ConfigError(source, key, "expected a mapping")
    for k in raw:
        if k not in REGION_KEYS:
            raise ConfigError(source, f"{key}.{k}", f"unknown key{suggest(k, REGION_KEYS)}")
    for k in ("axes", "low", "high", "mesh"):
        if k not in raw:
            raise ConfigError(source, f"{key}.{k}", "missing")
    try:
        sampled = {s: (float(lo), float(hi)) for s, (lo, hi) in (raw.get("sampled") or {}).items()}
        region = Region(
            name=name,
            axes=tuple(str(a) for a in raw["axes"]),
            low=tuple(float(v) for v in raw["low"]),
            high=tuple(float(v) for v in raw["high"]),
            mesh=float(raw["mesh"]),
            fixed={k: float(v) for k, v in (raw.get("fixed") or {}).items()},
            sampled=sampled,
            seed=int(raw.get("seed", 0)),
            t0=float(raw.get("t0", 0.0)),
        )
    except (TypeError, ValueError, AttributeError) as exc:
        raise ConfigError(source, key, f"malformed region ({exc})") from None
    try:
        validate_region(region, state_names)
    except PluginContractError as exc:
        raise ConfigError(source, key, str(exc)) from None
    return region


def build_regions(system: System, configured: Mapping[str, Any], source: str) -> dict[str, Region]:
    """The system's own regions plus those the configuration adds."""
    regions = dict(system.regions)
    for name, raw in configured.items():
        regions[name] = build_region(source, str(name), raw, system.state_names)
    return regions
