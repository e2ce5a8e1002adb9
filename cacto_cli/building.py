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
    Region,
    System,
    SystemPlugin,
    validate_cost,
    validate_region,
    validate_system,
)
from cacto_cli.errors import ConfigError
from cacto_cli.plugins import suggest
from cacto_cli.settings import PluginSettings


class PluginLookup(Protocol):
    """Where plugins are found by name: the validated registry, or the plain index a worker uses."""

    def system(self, name: str) -> SystemPlugin: ...

    def cost(self, name: str) -> CostPlugin: ...


def build_system(choice: PluginSettings, plugins: PluginLookup, source: str) -> System:
    """The system of ``choice`` built with its options and checked against the contract."""
    plugin = plugins.system(choice.name)
    try:
        return validate_system(plugin.build(dict(choice.options)))
    except PluginOptionError as exc:
        raise ConfigError(source, f"system.{exc.key}", exc.message) from None
    except PluginContractError as exc:
        raise ConfigError(source, "system", str(exc)) from None


def build_cost(choice: PluginSettings, system: System, plugins: PluginLookup, source: str) -> Cost:
    """The cost of ``choice`` built for ``system`` and checked against the contract."""
    plugin = plugins.cost(choice.name)
    try:
        return validate_cost(plugin.build(system, dict(choice.options)), system)
    except PluginOptionError as exc:
        raise ConfigError(source, f"cost.{exc.key}", exc.message) from None
    except PluginContractError as exc:
        raise ConfigError(source, "cost", str(exc)) from None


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
