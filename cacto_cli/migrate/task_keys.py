"""Configurations written before the ``task:`` section: their task keys were ``system:`` options."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cacto_cli.contracts import SystemPlugin
from cacto_cli.errors import ConfigError
from cacto_cli.progress import log_line
from cacto_cli.settings import PluginSettings
from cacto_cli.task import TASK_KEYS, TaskSettings, resolve_task


def move_task_keys(
    system: Mapping[str, Any], task: Mapping[str, Any], plugin: SystemPlugin, source: str
) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """Move the task keys of a ``system:`` section written before the ``task:`` section into it.

    A key the plugin still takes as an option stays its own; the plugin's ``legacy_task_options``
    maps its old option names to task keys. An empty list (the robots' "derived") becomes ``null``.
    Returns the system section, the task section and the moved keys; a key given in both places is
    an error.
    """
    options, renames = plugin.defaults(), plugin.legacy_task_options
    system_out, task_out, moved = {}, dict(task), []
    for key, value in system.items():
        target = renames.get(key, key if key in TASK_KEYS else None)
        if key == "name" or key in options or target is None:
            system_out[key] = value
            continue
        if target in task:
            raise ConfigError(
                source, f"system.{key}", f"also given as task.{target}; keep only task.{target}"
            )
        task_out[target] = None if value == [] else value
        moved.append(f"system.{key}")
    return system_out, task_out, moved


def override_target(parts: list[str], data: Mapping[str, Any]) -> list[str]:
    """``--set system.KEY`` of a task key, on a configuration with a ``task:`` section: ``task.KEY``."""
    if len(parts) == 2 and parts[0] == "system" and parts[1] in TASK_KEYS and "task" in data:
        log_line(f"notice: --set {parts[0]}.{parts[1]}: a task key now, read as task.{parts[1]}")
        return ["task", parts[1]]
    return parts


def spec_task(
    system: PluginSettings, plugin: SystemPlugin, source: str
) -> tuple[PluginSettings, TaskSettings]:
    """The system settings and task of a TO job without a task, sent by a process of the code
    before the task section (a study started then spawns workers of this code): its task keys are
    still system options, read as the configuration loader reads them."""
    options, raw_task, _ = move_task_keys(system.options, {}, plugin, source)
    options.pop("name", None)
    resolved = TaskSettings.from_dict(resolve_task(raw_task, plugin.task_defaults, source))
    return PluginSettings(system.name, options), resolved
