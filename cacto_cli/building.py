"""Building a system and a cost from their settings, checked against the plugin contract.

Shared by the configuration loader (which also adds the configured evaluation regions) and the TO
workers, which build their two plugins and nothing else: a plugin's option or contract error becomes
one line naming the config key (``system.urdf``, ``task.dt``, ``cost.goal``). A system plugin builds
:class:`~cacto_cli.contracts.Dynamics`; :func:`cacto_cli.composing.compose_system` adds the task
(discretizing continuous dynamics with its integrator) into the resolved
:class:`~cacto_cli.contracts.System`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from cacto_cli.composing import build_region, compose_system, default_task
from cacto_cli.contract_checks import check_declared_names, validate_cost, validate_dynamics, validate_system
from cacto_cli.contracts import (
    Cost,
    CostPlugin,
    PluginContractError,
    PluginOptionError,
    PluginUnavailableError,
    Region,
    System,
    SystemPlugin,
)
from cacto_cli.errors import ConfigError, UserInputError
from cacto_cli.migrate.contract_v1 import adopt_whole_system
from cacto_cli.migrate.task_keys import spec_task
from cacto_cli.plugin_options import OptionError
from cacto_cli.plugins import one_line
from cacto_cli.settings import PluginSettings
from cacto_cli.task import TaskSettings, resolve_task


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


def spec_system_and_task(
    system: PluginSettings, task: TaskSettings | None, plugins: PluginLookup, source: str
) -> tuple[PluginSettings, TaskSettings]:
    """The system settings and task of a ProblemSpec (one without a task is migrated)."""
    if task is not None:
        return system, task
    return spec_task(system, plugins.system(system.name), source)


def build_system(
    choice: PluginSettings,
    plugins: PluginLookup,
    source: str,
    task: TaskSettings | None = None,
    notices: bool = True,
) -> System:
    """The system of ``choice`` built with its options, composed with ``task`` (default: the task the
    plugin suggests) and checked against the contract.

    Every failure is a one-line ConfigError (exit 2): a PluginOptionError under its option's key,
    a task value under ``task.KEY``, anything else naming the plugin and the options that differ
    from the defaults. ``notices``: print the one-line notice for a first-contract plugin.
    """
    plugin = plugins.system(choice.name)
    owner = plugins.owner("system", choice.name)
    options = dict(choice.options)
    task = default_task(plugin) if task is None else task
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

    def refused(exc: Exception) -> ConfigError:
        return _build_failure("system", choice.name, owner, plugin, options, source, "refused", str(exc))

    if isinstance(built, System):
        return adopt_whole_system(choice.name, owner, built, plugin, task, source, notices, refused)
    try:
        dynamics = validate_dynamics(built)
        check_declared_names(plugin, dynamics)
    except PluginContractError as exc:
        raise refused(exc) from None
    system = compose_system(choice.name, dynamics, task, source)
    try:
        return validate_system(system)
    except PluginContractError as exc:
        raise refused(exc) from None


class _OnePlugin:
    """A :class:`PluginLookup` of one system plugin, to build it outside a configuration."""

    def __init__(self, plugin: SystemPlugin) -> None:
        self.plugin = plugin

    def system(self, name: str) -> SystemPlugin:
        return self.plugin

    def cost(self, name: str) -> CostPlugin:
        raise KeyError(name)

    def owner(self, kind: str, name: str) -> str:
        return f"plugin {self.plugin.name!r}"


def system_from_plugin(
    plugin: SystemPlugin,
    options: Mapping[str, Any] | None = None,
    task: Mapping[str, Any] | None = None,
    source: str = "",
) -> System:
    """The System of ``plugin`` with its default options (``options`` over them) and the task it
    suggests (``task`` keys over it): what a configuration naming only this system resolves to.
    A problem is a one-line ConfigError, as for a configuration."""
    where = source or f"system {plugin.name!r}"
    resolved = TaskSettings.from_dict(resolve_task(dict(task or {}), plugin.task_defaults, where))
    choice = PluginSettings(plugin.name, {**plugin.defaults(), **dict(options or {})})
    return build_system(choice, _OnePlugin(plugin), where, resolved, notices=False)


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


def build_regions(system: System, configured: Mapping[str, Any], source: str) -> dict[str, Region]:
    """The system's own regions plus those the configuration adds."""
    regions = dict(system.regions)
    for name, raw in configured.items():
        regions[name] = build_region(source, str(name), raw, system.state_names, system.dt, system.horizon)
    return regions
