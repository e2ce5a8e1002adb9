"""Loading, validating and looking up system and cost plugins.

The plugin manager loads every module of the entry-point group ``cacto``; the built-ins are found
there too, through this project's own ``pyproject.toml``. ``CACTO_DISABLE_PLUGIN_AUTOLOAD=1`` keeps
third-party entry points out while the built-ins stay.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
import os
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import pluggy

from cacto_cli import hookimpl, hookspecs
from cacto_cli.contracts import (
    CostPlugin,
    PluginContractError,
    PluginOptionError,
    PluginUnavailableError,
    System,
    SystemPlugin,
    validate_cost,
    validate_system,
)
from cacto_cli.errors import UserInputError

__all__ = [
    "PluginIndex",
    "Registry",
    "build_registry",
    "create_plugin_manager",
    "get_registry",
    "hookimpl",
    "plugin_index",
]

ENTRY_POINT_GROUP = "cacto"
BUILTIN_DISTRIBUTION = "cacto"
BUILTIN_MODULES = ("cacto_plugins.systems", "cacto_plugins.costs")
# A cost is checked at load time against this built-in system (2-D position, 2-D control).
REFERENCE_SYSTEM = "single_integrator"


@dataclass(frozen=True)
class Registered:
    """A system or cost together with where it came from."""

    kind: str  # "system" | "cost"
    plugin: SystemPlugin | CostPlugin
    module: str
    distribution: str
    version: str
    # A system built with its default options while it was validated (None for costs).
    default_system: System | None = None
    # Why the plugin cannot be used here (a missing optional dependency); "" when it can.
    unavailable: str = ""


@dataclass
class Registry:
    """Every system and cost that loaded and passed validation."""

    systems: dict[str, Registered]
    costs: dict[str, Registered]

    def system(self, name: str) -> SystemPlugin:
        """The system plugin called ``name``; a UserInputError suggests the closest name or, for
        a system whose optional dependencies are missing, says what to install."""
        entry = self._lookup(self.systems, "system", name)
        if entry.unavailable:
            raise UserInputError(f"system {name!r} is not available: {entry.unavailable}")
        return entry.plugin  # type: ignore[return-value]

    def cost(self, name: str) -> CostPlugin:
        """The cost plugin called ``name``; a UserInputError suggests the closest name."""
        return self._lookup(self.costs, "cost", name).plugin  # type: ignore[return-value]

    @staticmethod
    def _lookup(table: dict[str, Registered], kind: str, name: str) -> Registered:
        if name in table:
            return table[name]
        raise UserInputError(f"unknown {kind} {name!r}{suggest(name, table)}")


@dataclass(frozen=True)
class Offered:
    """A system or cost as a plugin module offers it: neither built nor checked yet."""

    plugin: SystemPlugin | CostPlugin
    module: str


@dataclass
class PluginIndex:
    """Every system and cost the loaded plugin modules offer, by name, without building any.

    A TO worker looks its two plugins up here: the registry builds and checks every system and cost
    (a Pinocchio model among them), which the parent process has already done.
    """

    systems: dict[str, Offered]
    costs: dict[str, Offered]

    def system(self, name: str) -> SystemPlugin:
        """The system plugin called ``name``."""
        return self._lookup(self.systems, "system", name).plugin  # type: ignore[return-value]

    def cost(self, name: str) -> CostPlugin:
        """The cost plugin called ``name``."""
        return self._lookup(self.costs, "cost", name).plugin  # type: ignore[return-value]

    @staticmethod
    def _lookup(table: dict[str, Offered], kind: str, name: str) -> Offered:
        if name in table:
            return table[name]
        raise UserInputError(f"unknown {kind} {name!r}{suggest(name, table)}")


def index_plugins(pm: pluggy.PluginManager) -> PluginIndex:
    """The systems and costs of every registered plugin module (the first of a name wins)."""
    systems: dict[str, Offered] = {}
    costs: dict[str, Offered] = {}
    for hook, table, kind in (
        ("cacto_register_systems", systems, SystemPlugin),
        ("cacto_register_costs", costs, CostPlugin),
    ):
        for module, _label, item in _collect(pm, hook, hook.split("_")[-1][:-1]):
            if isinstance(item, kind):
                table.setdefault(item.name, Offered(item, module.__name__))
    return PluginIndex(systems, costs)


@lru_cache(maxsize=1)
def _cached_index(autoload_flag: str) -> PluginIndex:
    return index_plugins(create_plugin_manager())


def plugin_index() -> PluginIndex:
    """The process-wide :class:`PluginIndex` (plugin modules imported once, nothing built)."""
    return _cached_index(os.environ.get("CACTO_DISABLE_PLUGIN_AUTOLOAD", ""))


def suggest(name: str, candidates: Iterable[str]) -> str:
    """A ' (did you mean ...?)' suffix naming the closest candidate, or ''."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _distribution_of(module_name: str) -> tuple[str, str]:
    # The entry point knows its distribution; scanning every installed distribution's file list
    # (packages_distributions) takes about half a second, so it is only the fallback.
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.module == module_name and ep.dist is not None:
            return ep.dist.name, ep.dist.version
    top = module_name.split(".")[0]
    names = importlib.metadata.packages_distributions().get(top, [])
    for dist in names:
        try:
            return dist, importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return "-", "-"


def _plugin_label(plugin: Any) -> str:
    return getattr(plugin, "__name__", type(plugin).__name__)


def _load_entry_points(pm: pluggy.PluginManager, include_third_party: bool) -> None:
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        is_builtin = ep.value in BUILTIN_MODULES
        if not (is_builtin or include_third_party):
            continue
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        try:
            module = ep.load()
        except Exception as exc:  # a broken third-party plugin must not take the tool down
            raise UserInputError(f"plugin {ep.name!r} ({ep.value}) failed to import: {exc}") from exc
        pm.register(module, name=ep.name)


def create_plugin_manager(autoload: bool | None = None) -> pluggy.PluginManager:
    """A plugin manager with the built-ins and (unless disabled) every entry-point plugin."""
    if autoload is None:
        autoload = os.environ.get("CACTO_DISABLE_PLUGIN_AUTOLOAD", "") in ("", "0")
    pm = pluggy.PluginManager("cacto")
    pm.add_hookspecs(hookspecs)
    # The built-ins are registered first, so that they are collected first: a third party that
    # reuses one of their names is then the plugin refused, not the built-in.
    _load_entry_points(pm, include_third_party=False)
    # When the package is used from a source tree without being installed, the entry points of
    # this distribution are missing; register the built-ins directly so the tool still works.
    for module_name in BUILTIN_MODULES:
        module = importlib.import_module(module_name)
        if not pm.is_registered(module):
            pm.register(module, name=module_name)
    if autoload:
        _load_entry_points(pm, include_third_party=True)
    return pm


def _collect(pm: pluggy.PluginManager, hook_name: str, kind: str) -> list[tuple[Any, str, Any]]:
    """Call one hook per plugin so that each result is attributed to the module that gave it."""
    out = []
    for impl in getattr(pm.hook, hook_name).get_hookimpls():
        label = pm.get_name(impl.plugin) or _plugin_label(impl.plugin)
        try:
            items = impl.function()
        except Exception as exc:
            raise UserInputError(f"plugin {label!r}: {hook_name}() raised {exc!r}") from exc
        if not isinstance(items, (list, tuple)):
            raise UserInputError(f"plugin {label!r}: {hook_name}() must return a list of {kind} plugins")
        for item in items:
            out.append((impl.plugin, label, item))
    return out


def build_registry(pm: pluggy.PluginManager) -> Registry:
    """Collect, validate and index every system and cost; a bad plugin is refused with its name."""
    systems: dict[str, Registered] = {}
    costs: dict[str, Registered] = {}
    for module, label, item in _collect(pm, "cacto_register_systems", "system"):
        name = getattr(item, "name", repr(item))
        if not isinstance(item, SystemPlugin):
            raise UserInputError(f"plugin {label!r}: system {name!r} is not a SystemPlugin")
        if name in systems:
            raise UserInputError(
                f"plugin {label!r}: system {name!r} is already provided by {systems[name].module}"
            )
        try:
            default_system = validate_system(item.build(dict(item.options)))
        except PluginUnavailableError as exc:
            dist, version = _distribution_of(module.__name__)
            systems[name] = Registered("system", item, module.__name__, dist, version, None, str(exc))
            continue
        except (PluginContractError, PluginOptionError) as exc:
            raise UserInputError(f"plugin {label!r}: system {name!r} refused: {exc}") from exc
        except Exception as exc:
            raise UserInputError(f"plugin {label!r}: system {name!r} failed to build: {exc!r}") from exc
        dist, version = _distribution_of(module.__name__)
        systems[name] = Registered("system", item, module.__name__, dist, version, default_system)
    reference = systems.get(REFERENCE_SYSTEM)
    reference_system = reference.default_system if reference is not None else None
    for module, label, item in _collect(pm, "cacto_register_costs", "cost"):
        name = getattr(item, "name", repr(item))
        if not isinstance(item, CostPlugin):
            raise UserInputError(f"plugin {label!r}: cost {name!r} is not a CostPlugin")
        if name in costs:
            raise UserInputError(
                f"plugin {label!r}: cost {name!r} is already provided by {costs[name].module}"
            )
        if reference_system is not None:
            try:
                validate_cost(item.build(reference_system, dict(item.options)), reference_system)
            except (PluginContractError, PluginOptionError) as exc:
                raise UserInputError(f"plugin {label!r}: cost {name!r} refused: {exc}") from exc
            except Exception as exc:
                raise UserInputError(f"plugin {label!r}: cost {name!r} failed to build: {exc!r}") from exc
        dist, version = _distribution_of(module.__name__)
        costs[name] = Registered("cost", item, module.__name__, dist, version)
    return Registry(systems, costs)


@lru_cache(maxsize=1)
def _cached_registry(autoload_flag: str) -> Registry:
    return build_registry(create_plugin_manager())


def get_registry() -> Registry:
    """The process-wide registry (built once per value of CACTO_DISABLE_PLUGIN_AUTOLOAD)."""
    return _cached_registry(os.environ.get("CACTO_DISABLE_PLUGIN_AUTOLOAD", ""))


def clear_registry_cache() -> None:
    """Forget the cached registry and index (tests that add plugins at run time call this)."""
    _cached_registry.cache_clear()
    _cached_index.cache_clear()
