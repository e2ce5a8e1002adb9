"""Finding and looking up system and cost plugins; nothing is built until a command uses it.

The plugin manager loads every module of the entry-point group ``cacto``; the built-ins are found
there too, through this project's own ``pyproject.toml`` (or directly, from a source tree). Each
module's hooks are called on their own, so every system and cost is attributed to the module that
gave it, and a module that fails to import or to register is recorded as broken, with its reason,
instead of stopping commands that do not use it. Nothing is built here: a system is built (and
checked against the contract) by ``building.py`` when a configuration uses it, or by
:meth:`Registry.check` for ``cacto systems``. A robot system thus costs nothing (no adam-robotics
import) in a process that does not use it.

``CACTO_DISABLE_PLUGIN_AUTOLOAD=1`` (also ``true``, ``yes``, ``on``) keeps every third-party entry
point out while the built-ins stay; ``0``, ``false``, ``no``, ``off`` or unset loads them.
``CACTO_DISABLE_PLUGINS=a,b`` keeps out only the entry points named ``a`` and ``b``.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import pluggy

from cacto_cli import hookimpl, hookspecs
from cacto_cli.composing import system_from_built
from cacto_cli.contracts import (
    CostPlugin,
    PluginContext,
    PluginContractError,
    PluginOptionError,
    PluginUnavailableError,
    System,
    SystemPlugin,
)
from cacto_cli.errors import UserInputError, suggest

__all__ = [
    "BrokenModule",
    "Provider",
    "Registered",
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
AUTOLOAD_VARIABLE = "CACTO_DISABLE_PLUGIN_AUTOLOAD"
BLOCK_VARIABLE = "CACTO_DISABLE_PLUGINS"
_DISABLE_WORDS = ("1", "true", "yes", "on")
_ENABLE_WORDS = ("", "0", "false", "no", "off")


def autoload_disabled(environ: Mapping[str, str] | None = None) -> bool:
    """Whether ``CACTO_DISABLE_PLUGIN_AUTOLOAD`` keeps the third-party plugins out."""
    value = (os.environ if environ is None else environ).get(AUTOLOAD_VARIABLE, "").strip().lower()
    if value in _DISABLE_WORDS:
        return True
    if value in _ENABLE_WORDS:
        return False
    raise UserInputError(
        f"{AUTOLOAD_VARIABLE}={value!r}: expected 1 (only the built-in plugins) or 0 (every plugin)"
    )


def blocked_entry_points(environ: Mapping[str, str] | None = None) -> tuple[str, ...]:
    """The entry-point names that ``CACTO_DISABLE_PLUGINS`` keeps out."""
    value = (os.environ if environ is None else environ).get(BLOCK_VARIABLE, "")
    return tuple(name.strip() for name in value.split(",") if name.strip())


@dataclass(frozen=True)
class Provider:
    """Where a plugin came from: its entry-point name (the module name of a built-in), module and
    distribution."""

    label: str
    module: str
    distribution: str
    version: str
    builtin: bool = False

    def __str__(self) -> str:
        return f"{self.module} ({self.distribution} {self.version})"


@dataclass(frozen=True)
class Registered:
    """A system or cost offered by a plugin module; ``problem`` says why it cannot be used ("" if it can)."""

    kind: str  # "system" | "cost"
    name: str
    plugin: SystemPlugin | CostPlugin | None
    provider: Provider
    problem: str = ""

    @property
    def module(self) -> str:
        """The module that provides it."""
        return self.provider.module

    @property
    def distribution(self) -> str:
        """The distribution of that module ("-" when not installed as one)."""
        return self.provider.distribution

    @property
    def version(self) -> str:
        """The distribution's version."""
        return self.provider.version

    @property
    def description(self) -> str:
        """The plugin's one-line description."""
        return self.plugin.description if self.plugin is not None else ""

    @property
    def unavailable(self) -> str:
        """Why an optional dependency keeps it from being used here ("" when it can be); cheap."""
        check = getattr(self.plugin, "availability", None)
        return (check() or "") if check is not None else ""

    @property
    def status(self) -> str:
        """``ok``, ``broken: REASON`` or ``unavailable: REASON``."""
        if self.problem:
            return f"broken: {self.problem}"
        reason = self.unavailable
        return f"unavailable: {reason}" if reason else "ok"


@dataclass(frozen=True)
class BrokenModule:
    """A plugin module that could not be imported or whose registration hook failed."""

    provider: Provider
    reason: str


@dataclass
class Registry:
    """Every system and cost the plugin modules offer, by name, none of them built.

    ``refused`` holds what a name clash kept out (a third party reusing a built-in's name),
    ``broken`` the modules that failed to load and ``skipped`` the entry points left out on purpose.
    """

    systems: dict[str, Registered]
    costs: dict[str, Registered]
    broken: list[BrokenModule] = field(default_factory=list)
    refused: list[Registered] = field(default_factory=list)
    skipped: tuple[str, ...] = ()
    _checked: dict[tuple[str, str], System] = field(default_factory=dict, repr=False)

    def system(self, name: str) -> SystemPlugin:
        """The system plugin called ``name``; a UserInputError says why it cannot be used."""
        return self.entry("system", name).plugin  # type: ignore[return-value]

    def cost(self, name: str) -> CostPlugin:
        """The cost plugin called ``name``; a UserInputError says why it cannot be used."""
        return self.entry("cost", name).plugin  # type: ignore[return-value]

    def owner(self, kind: str, name: str) -> str:
        """``plugin 'LABEL'``: who provides a system or cost, for error messages."""
        table = self.systems if kind == "system" else self.costs
        entry = table.get(name)
        return f"plugin {entry.provider.label!r}" if entry is not None else "plugin '?'"

    def entry(self, kind: str, name: str) -> Registered:
        """The usable entry of a name: unknown, broken or unavailable is a UserInputError."""
        table = self.systems if kind == "system" else self.costs
        if name not in table:
            raise UserInputError(f"unknown {kind} {name!r}{suggest(name, table)}{self._broken_hint()}")
        entry = table[name]
        if entry.problem:
            raise UserInputError(f"{kind} {name!r} cannot be used: {entry.problem}")
        reason = entry.unavailable
        if reason:
            raise UserInputError(f"{kind} {name!r} is not available: {reason}")
        return entry

    def _broken_hint(self) -> str:
        if not self.broken:
            return ""
        names = ", ".join(f"{b.provider.label!r}" for b in self.broken)
        return f" (plugins that failed to load, see `cacto systems`: {names})"

    def check_system(self, name: str) -> System:
        """The system built with its default options and checked against the contract (cached).

        A failure is a UserInputError naming the plugin: ``plugin 'LABEL': system 'NAME' refused: ...``.
        """
        key = ("system", name)
        if key not in self._checked:
            plugin = self.system(name)
            owner = self.owner("system", name)
            try:
                system = system_from_built(plugin, plugin.build(plugin.build_input(plugin.defaults())))
                self._checked[key] = system
            except PluginUnavailableError as exc:
                raise UserInputError(f"system {name!r} is not available: {exc}") from None
            except (PluginContractError, PluginOptionError) as exc:
                message = f"{exc.key}: {exc.message}" if isinstance(exc, PluginOptionError) else str(exc)
                raise UserInputError(f"{owner}: system {name!r} refused: {one_line(message)}") from None
            except Exception as exc:  # a plugin's own bug: reported, never a traceback
                raise UserInputError(
                    f"{owner}: system {name!r} failed to build: {type(exc).__name__}: {one_line(str(exc))}"
                ) from None
        return self._checked[key]


def one_line(text: str) -> str:
    """``text`` with its line breaks folded, for one-line error messages."""
    return " ".join(text.split())


def plugin_index() -> Registry:
    """What a TO worker looks its two plugins up in: the process-wide registry (nothing built)."""
    return get_registry()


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


def _context() -> PluginContext:
    import cacto_cli

    return PluginContext(cacto_cli.__version__)


def _builtin_provider(module_name: str) -> Provider:
    import cacto_cli

    return Provider(module_name, module_name, BUILTIN_DISTRIBUTION, cacto_cli.__version__, builtin=True)


@dataclass
class _Loaded:
    """The plugin manager with who registered what and what failed to load."""

    pm: pluggy.PluginManager
    providers: dict[int, Provider] = field(default_factory=dict)  # id(module) -> provider
    broken: list[BrokenModule] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


def _load_entry_points(loaded: _Loaded, builtins: bool, autoload: bool = True) -> None:
    """Register the built-in entry points, or the third-party ones (those not switched off)."""
    pm = loaded.pm
    blocked = blocked_entry_points()
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if (ep.value in BUILTIN_MODULES) != builtins:
            continue
        if not builtins and (not autoload or ep.name in blocked):
            loaded.skipped.append(ep.name)
            continue
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        if builtins:
            provider = _builtin_provider(ep.value)
        else:
            dist = (ep.dist.name, ep.dist.version) if ep.dist is not None else ("-", "-")
            provider = Provider(ep.name, ep.module, *dist)
        try:
            module = ep.load()
        except Exception as exc:  # a broken third-party plugin must not take the tool down
            loaded.broken.append(BrokenModule(provider, f"failed to import: {one_line(repr_error(exc))}"))
            continue
        if pm.is_registered(module):
            continue
        pm.register(module, name=ep.name)
        loaded.providers[id(module)] = provider


def repr_error(exc: BaseException) -> str:
    """``Type: message`` of an exception, or its message alone for the usual import errors."""
    if isinstance(exc, ImportError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def _create(autoload: bool | None = None) -> _Loaded:
    if autoload is None:
        autoload = not autoload_disabled()
    pm = pluggy.PluginManager("cacto")
    pm.add_hookspecs(hookspecs)
    loaded = _Loaded(pm)
    # The built-ins are registered first, so that they are collected first: a third party that
    # reuses one of their names is then the plugin refused, not the built-in.
    _load_entry_points(loaded, builtins=True)
    # When the package is used from a source tree without being installed, the entry points of
    # this distribution are missing; register the built-ins directly so the tool still works.
    for module_name in BUILTIN_MODULES:
        module = importlib.import_module(module_name)
        if not pm.is_registered(module):
            pm.register(module, name=module_name)
        loaded.providers.setdefault(id(module), _builtin_provider(module_name))
    _load_entry_points(loaded, builtins=False, autoload=autoload)
    return loaded


def create_plugin_manager(autoload: bool | None = None) -> pluggy.PluginManager:
    """A plugin manager with the built-ins and (unless disabled) every entry-point plugin."""
    return _create(autoload).pm


def _provider_of(loaded: _Loaded, module: Any) -> Provider:
    provider = loaded.providers.get(id(module))
    if provider is not None:
        return provider
    name = str(loaded.pm.get_name(module) or getattr(module, "__name__", type(module).__name__))
    module_name = str(getattr(module, "__name__", name))
    if module_name in BUILTIN_MODULES:
        return _builtin_provider(module_name)
    return Provider(name, module_name, *_distribution_of(module_name))


def _register_items(
    loaded: _Loaded,
    hook_name: str,
    kind: str,
    expected: type,
    table: dict[str, Registered],
    refused: list[Registered],
) -> None:
    """Call one hook through ``pm.hook``, module by module (a subset caller holding one module), so
    that each item is attributed to its module and a failure stays local to it."""
    pm = loaded.pm
    for impl in getattr(pm.hook, hook_name).get_hookimpls():
        provider = _provider_of(loaded, impl.plugin)
        others = [p for p in pm.get_plugins() if p is not impl.plugin]
        try:
            results = pm.subset_hook_caller(hook_name, remove_plugins=others)(context=_context())
        except Exception as exc:
            reason = f"{hook_name}() raised {one_line(repr_error(exc))}"
            loaded.broken.append(BrokenModule(provider, reason))
            continue
        items = results[0] if results else []
        if not isinstance(items, (list, tuple)):
            loaded.broken.append(
                BrokenModule(provider, f"{hook_name}() must return a list of {kind} plugins")
            )
            continue
        for item in items:
            name = getattr(item, "name", None)
            if not isinstance(name, str):
                loaded.broken.append(
                    BrokenModule(provider, f"{hook_name}() returned {item!r}, not a {kind} plugin")
                )
                continue
            if not isinstance(item, expected):
                problem = f"plugin {provider.label!r}: {kind} {name!r} is not a {expected.__name__}"
                _add(table, refused, Registered(kind, name, None, provider, problem))
                continue
            _add(table, refused, Registered(kind, name, item, provider))  # type: ignore[arg-type]


def _add(table: dict[str, Registered], refused: list[Registered], entry: Registered) -> None:
    """Add an entry; a name clash names both providers (a built-in keeps its name)."""
    existing = table.get(entry.name)
    if existing is None:
        table[entry.name] = entry
        return
    both = f"{entry.kind} {entry.name!r} is provided by both {existing.provider} and {entry.provider}"
    if existing.provider.builtin and not entry.provider.builtin:
        problem = f"{both}; the built-in is used, this one is ignored"
        refused.append(Registered(entry.kind, entry.name, entry.plugin, entry.provider, problem))
        return
    hint = f"; uninstall one, or leave one out with {BLOCK_VARIABLE}=<entry-point name>"
    problem = f"{both}{hint}"
    table[entry.name] = Registered(entry.kind, entry.name, None, existing.provider, problem)
    refused.append(Registered(entry.kind, entry.name, entry.plugin, entry.provider, problem))


def _registry_from(loaded: _Loaded) -> Registry:
    systems: dict[str, Registered] = {}
    costs: dict[str, Registered] = {}
    refused: list[Registered] = []
    _register_items(loaded, "cacto_register_systems", "system", SystemPlugin, systems, refused)
    _register_items(loaded, "cacto_register_costs", "cost", CostPlugin, costs, refused)
    return Registry(systems, costs, loaded.broken, refused, tuple(loaded.skipped))


def build_registry(pm: pluggy.PluginManager | None = None, autoload: bool | None = None) -> Registry:
    """Index every system and cost of the plugin modules (a new plugin manager unless ``pm``)."""
    if pm is None:
        return _registry_from(_create(autoload))
    loaded = _Loaded(pm)
    return _registry_from(loaded)


@lru_cache(maxsize=4)
def _cached_registry(autoload_disabled_now: bool, blocked: tuple[str, ...]) -> Registry:
    return build_registry(autoload=not autoload_disabled_now)


def get_registry() -> Registry:
    """The process-wide registry (one per value of the two environment switches)."""
    return _cached_registry(autoload_disabled(), blocked_entry_points())


def clear_registry_cache() -> None:
    """Forget the cached registry (tests that add plugins at run time call this)."""
    _cached_registry.cache_clear()
