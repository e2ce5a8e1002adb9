"""YAML configuration: loading with ``yaml.safe_load``, ``--set`` overrides and schema validation.

A configuration has the sections ``system`` and ``cost`` (a plugin ``name`` plus that plugin's
options), and the framework's own sections ``to``, ``training``, ``networks``, ``executor`` and
``evaluation``. Every key has a default; a file only states what differs. Every problem is reported
as one line naming the file and the key, and becomes exit code 2 in the CLI.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cacto_cli import plugin_options
from cacto_cli.building import PluginLookup, build_cost, build_regions, build_system
from cacto_cli.contracts import Cost, Region, System
from cacto_cli.errors import ConfigError, UserInputError
from cacto_cli.plugins import get_registry, suggest
from cacto_cli.settings import (
    PLUGIN_SECTIONS,
    SCHEMA,
    SECTIONS,
    PluginSettings,
    ProblemSpec,
    Settings,
    resolve_section,
)

__all__ = [
    "PLUGIN_SECTIONS",
    "SCHEMA",
    "SECTIONS",
    "LoadedConfig",
    "apply_overrides",
    "build_problem_parts",
    "dump_config",
    "load_config",
    "load_resolved",
    "parse_override",
    "read_yaml",
    "resolve_config",
    "resolve_settings",
]

NUMBER = (int, float)


def _type_name(kind: type | tuple[type, ...]) -> str:
    if kind == NUMBER:
        return "a number"
    names: dict[Any, str] = {int: "an integer", str: "a string", bool: "true or false", list: "a list"}
    names[dict] = "a mapping"
    return names.get(kind, str(kind))


def _type_ok(value: Any, kind: type | tuple[type, ...]) -> bool:
    if isinstance(value, bool) and kind is not bool:
        return False
    if kind == NUMBER:
        return isinstance(value, (int, float)) and math.isfinite(value)
    return isinstance(value, kind)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads ``1e-3`` and ``1.0e5`` as numbers (YAML 1.2 floats).

    PyYAML follows YAML 1.1, where a float needs a dot and a signed exponent, so ``lr: 1e-3`` would
    silently be the string "1e-3". Nothing else differs from ``yaml.safe_load``.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _safe_load(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: constructs plain types only


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Parse a YAML mapping with safe_load; a missing file or invalid YAML is a UserInputError."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserInputError(f"{path}: file not found") from None
    except (IsADirectoryError, PermissionError) as exc:
        raise UserInputError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = _safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise UserInputError(f"{path}: invalid YAML{where}: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise UserInputError(f"{path}: the top level must be a mapping of sections")
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b=value`` into a key path and a YAML-parsed value."""
    if "=" not in text:
        raise UserInputError(f"--set {text!r}: expected KEY=VALUE, e.g. training.k_s=0")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise UserInputError(f"--set {text!r}: empty key")
    try:
        value = _safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``a.b=value`` override applied."""
    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        node = data
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise UserInputError(f"--set {text!r}: {part!r} is not a section")
            node = child
        node[parts[-1]] = value
    return data


def _validate_plugin_section(
    source: str, section: str, raw: Mapping[str, Any], options: Mapping[str, Any] | type
) -> dict[str, Any]:
    """A plugin's options: its defaults, overridden by the configured values, checked by its schema
    (or, for options declared as a mapping, against the type of each default)."""
    if plugin_options.is_schema(options):
        given = {k: v for k, v in raw.items() if k != "name"}
        try:
            return plugin_options.resolve(options, given)  # type: ignore[arg-type]
        except plugin_options.OptionError as exc:
            raise ConfigError(source, f"{section}.{exc.key}", exc.message) from None
    assert isinstance(options, Mapping)
    out = copy.deepcopy(dict(options))
    for key, value in raw.items():
        if key == "name":
            continue
        if key not in options:
            raise ConfigError(source, f"{section}.{key}", f"unknown key{suggest(key, options)}")
        default = options[key]
        kind: type | tuple[type, ...] = NUMBER if isinstance(default, float) else type(default)
        if isinstance(default, int) and not isinstance(default, bool):
            kind = int
        if not _type_ok(value, kind):
            raise ConfigError(source, f"{section}.{key}", f"expected {_type_name(kind)}, got {value!r}")
        out[key] = float(value) if kind == NUMBER else value
    return out


def resolve_settings(data: Mapping[str, Any], source: str, registry: Any = None) -> Settings:
    """Validate a raw configuration and fill in every default: the typed :class:`Settings`."""
    registry = registry or get_registry()
    for section in data:
        if section not in SECTIONS:
            raise ConfigError(source, str(section), f"unknown section{suggest(str(section), SECTIONS)}")
    plugins: dict[str, PluginSettings] = {}
    for section, table, getter in (
        ("system", registry.systems, registry.system),
        ("cost", registry.costs, registry.cost),
    ):
        raw = data.get(section)
        if not isinstance(raw, dict) or "name" not in raw:
            raise ConfigError(source, f"{section}.name", "missing (which plugin to use)")
        name = raw["name"]
        if not isinstance(name, str) or name not in table:
            raise ConfigError(
                source, f"{section}.name", f"unknown {section} {name!r}{suggest(str(name), table)}"
            )
        plugin = getter(name)
        plugins[section] = PluginSettings(
            name, _validate_plugin_section(source, section, raw, plugin.options)
        )
    sections: dict[str, dict[str, Any]] = {}
    for section in SCHEMA:
        raw = data.get(section) or {}
        if not isinstance(raw, dict):
            raise ConfigError(source, section, "expected a mapping")
        sections[section] = resolve_section(section, raw, source)
    return Settings.from_dict({"system": plugins["system"].to_dict(), "cost": plugins["cost"].to_dict(),
                               **sections}, source)  # fmt: skip


def resolve_config(data: Mapping[str, Any], source: str, registry: Any = None) -> dict[str, Any]:
    """Validate a raw configuration and fill in every default; returns the resolved mapping."""
    return resolve_settings(data, source, registry).to_dict()


@dataclass(frozen=True)
class LoadedConfig:
    """A resolved configuration with its built system, cost and evaluation regions."""

    path: str
    settings: Settings
    system: System
    cost: Cost
    regions: dict[str, Region]

    @property
    def data(self) -> dict[str, Any]:
        """The resolved configuration as plain data (what a run directory stores and hashes)."""
        return self.settings.to_dict()

    @property
    def problem_spec(self) -> ProblemSpec:
        """What a TO worker needs to build this problem."""
        return ProblemSpec(self.settings.system, self.settings.cost, self.settings.to)


def build_problem_parts(settings: Settings, source: str, plugins: PluginLookup | None = None) -> LoadedConfig:
    """Build and validate the system, cost and regions of resolved settings."""
    plugins = plugins or get_registry()
    system = build_system(settings.system, plugins, source)
    cost = build_cost(settings.cost, system, plugins, source)
    regions = build_regions(system, settings.evaluation.regions, source)
    return LoadedConfig(source, settings, system, cost, regions)


def load_config(path: str | Path, overrides: list[str] | None = None) -> LoadedConfig:
    """Read, override, validate and build a configuration file."""
    source = str(path)
    data = apply_overrides(read_yaml(path), overrides or [])
    return build_problem_parts(resolve_settings(data, source), source)


def load_resolved(resolved: Mapping[str, Any], source: str = "<resolved config>") -> LoadedConfig:
    """Rebuild a configuration already resolved (e.g. the copy stored in a run directory)."""
    return build_problem_parts(resolve_settings(resolved, source), source)


def dump_config(resolved: Mapping[str, Any], path: str | Path) -> None:
    """Write a resolved configuration as YAML (plain types only, readable by safe_load)."""
    Path(path).write_text(yaml.safe_dump(dict(resolved), sort_keys=False))
