"""YAML configuration: loading with ``yaml.safe_load``, ``--set`` overrides and schema validation.

A configuration has the sections ``system`` and ``cost`` (a plugin ``name`` plus that plugin's
options), the ``task`` of the system (time step, horizon, sampling box …, see :mod:`cacto_cli.task`)
and the framework's own sections ``to``, ``training``, ``networks``, ``executor`` and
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

from cacto_cli import plugin_options, shipped_configs
from cacto_cli.building import PluginLookup, build_cost, build_regions, build_system
from cacto_cli.contracts import Cost, Region, System
from cacto_cli.errors import ConfigError, UserInputError, brief
from cacto_cli.files import atomic_write_text
from cacto_cli.migrate.absent_keys import with_absent_keys
from cacto_cli.migrate.layout import StoredLayout
from cacto_cli.migrate.task_keys import move_task_keys, override_target
from cacto_cli.plugins import get_registry, suggest
from cacto_cli.progress import log_line
from cacto_cli.settings import (
    PLUGIN_SECTIONS,
    SCHEMA,
    SECTIONS,
    PluginSettings,
    ProblemSpec,
    Settings,
    resolve_section,
)
from cacto_cli.task import MAX_MAGNITUDE, resolve_task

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


# Bounds on what a configuration may expand to: a file nested deeper, or whose aliases repeat
# more values, is refused before anything is built from it (an alias bomb of a few lines would
# otherwise expand to billions of values).
MAX_DEPTH = 64
MAX_VALUES = 100_000


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads ``1e-3`` and ``1.0e5`` as numbers (YAML 1.2 floats).

    PyYAML follows YAML 1.1, where a float needs a dot and a signed exponent, so ``lr: 1e-3`` would
    silently be the string "1e-3". It refuses nesting deeper than ``MAX_DEPTH`` while composing
    (before Python's recursion limit is reached) and a key given twice in one mapping (PyYAML keeps
    the second silently); nothing else differs from ``yaml.safe_load``.
    """

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels", mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        """A mapping; a key given twice is a YAML error naming both lines (PyYAML keeps the last).

        Only the mapping's own keys count: what a ``<<`` merge brings may be overridden, as YAML says.
        """
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: the constructor reports it
                    continue
                line = key_node.start_mark.line + 1
                if first is not None:
                    problem = f"duplicate key {brief(key)} (first on line {first}, again on line {line})"
                    raise yaml.constructor.ConstructorError(None, None, problem, key_node.start_mark)
                seen[key] = line
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _expanded_size(node: yaml.Node, sizes: dict[int, int], active: set[int]) -> int:
    """How many values ``node`` stands for with every alias expanded (shared nodes counted once
    per use); a recursive alias or more than ``MAX_VALUES`` values is a YAML error."""
    key = id(node)
    if key in sizes:
        return sizes[key]
    if key in active:
        raise yaml.composer.ComposerError(None, None, "an alias refers to itself", node.start_mark)
    active.add(key)
    total = 1
    if isinstance(node, yaml.SequenceNode):
        total += sum(_expanded_size(child, sizes, active) for child in node.value)
    elif isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            total += _expanded_size(k, sizes, active) + _expanded_size(v, sizes, active)
            if total > MAX_VALUES:
                break
    active.discard(key)
    if total > MAX_VALUES:
        raise yaml.composer.ComposerError(
            None, None, f"expands to more than {MAX_VALUES} values (through aliases)", node.start_mark
        )
    sizes[key] = total
    return total


def _safe_load(text: str) -> Any:
    loader = _Loader(text)  # a SafeLoader subclass: constructs plain types only
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_size(node, {}, set())
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _decode(path: Path, raw: bytes) -> str:
    """The text of a configuration file: UTF-8 (with or without a byte-order mark), nothing else."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise UserInputError(f"{path}: UTF-16 text; save the file as UTF-8")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        byte = raw[exc.start]
        raise UserInputError(f"{path}: not UTF-8 text (byte 0x{byte:02x} at offset {exc.start})") from None


def read_yaml(path: str | Path, shipped: bool = False) -> dict[str, Any]:
    """Parse a YAML mapping with safe_load; a missing file or invalid YAML is a UserInputError.

    ``shipped``: ``path`` is a configuration, and one that does not exist here but names a shipped
    configuration (``NAME``, ``NAME.yaml``, ``plugins/NAME.yaml``) reads the packaged file, with a notice.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        fallback = shipped_configs.packaged_fallback(path) if shipped else None
        if fallback is None:
            # A relative path may be one written for a checkout: say where the shipped ones are.
            hint = shipped_configs.missing_hint() if shipped and not path.is_absolute() else ""
            raise UserInputError(f"{path}: file not found{hint}") from None
        log_line(
            f"notice: {path}: no such file here; reading the shipped config {fallback.name!r} "
            f"(`cacto configs copy {fallback.name}` writes a copy to edit)"
        )
        raw = fallback.resource.read_bytes()
    except OSError as exc:
        raise UserInputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    text = _decode(path, raw)
    try:
        data = _safe_load(text)
    except (ValueError, OverflowError) as exc:  # a scalar the constructor rejects, e.g. a bad date
        raise UserInputError(f"{path}: invalid YAML: {exc}") from None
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
    except (yaml.YAMLError, ValueError, OverflowError):
        value = raw
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``a.b=value`` override applied."""
    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        parts = override_target(parts, data)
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


def _is_number_list(default: Any) -> bool:
    """A plugin option whose default is a non-empty list of numbers takes only finite numbers."""
    return (
        isinstance(default, list)
        and len(default) > 0
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in default)
    )


def _check_magnitudes(source: str, key: str, value: Any) -> None:
    """Every number in an option declared as a mapping (nested lists and mappings included) is
    finite and within ±MAX_MAGNITUDE, as a schema's options are; the plugin checks the rest."""
    if isinstance(value, bool):
        return
    if isinstance(value, NUMBER):
        if not math.isfinite(value) or abs(value) > MAX_MAGNITUDE:
            raise ConfigError(
                source,
                key,
                f"must be a number in [-{MAX_MAGNITUDE:g}, {MAX_MAGNITUDE:g}], got {brief(value)}",
            )
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_magnitudes(source, f"{key}[{i}]", item)
    elif isinstance(value, dict):
        for name, item in value.items():
            _check_magnitudes(source, f"{key}.{name}", item)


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
            raise ConfigError(source, f"{section}.{key}", f"expected {_type_name(kind)}, got {brief(value)}")
        if _is_number_list(default):
            for i, item in enumerate(value):
                if not _type_ok(item, NUMBER):
                    raise ConfigError(
                        source, f"{section}.{key}[{i}]", f"expected a finite number, got {brief(item)}"
                    )
        _check_magnitudes(source, f"{section}.{key}", value)
        out[key] = float(value) if kind == NUMBER else value
    return out


def resolve_settings(
    data: Mapping[str, Any], source: str, registry: Any = None, notices: bool = True
) -> Settings:
    """Validate a raw configuration and fill in every default: the typed :class:`Settings`.

    An earlier layout is read as today's (:mod:`cacto_cli.migrate.task_keys`), with a one-line
    notice naming the keys it moved (``notices``).
    """
    registry = registry or get_registry()
    for section in data:
        if section not in SECTIONS:
            raise ConfigError(source, str(section), f"unknown section{suggest(str(section), SECTIONS)}")
    raw_task = data.get("task") or {}
    if not isinstance(raw_task, dict):
        raise ConfigError(source, "task", "expected a mapping")
    plugins: dict[str, PluginSettings] = {}
    task: dict[str, Any] = {}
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
        if section == "system":
            raw, raw_task, moved = move_task_keys(raw, raw_task, plugin, source)
            if moved and notices:
                are = "is a task key" if len(moved) == 1 else "are task keys"
                log_line(f"notice: {source}: {', '.join(moved)} {are} now (read as such; move under task:)")
            task = resolve_task(raw_task, plugin.task_defaults, source)
        plugins[section] = PluginSettings(
            name, _validate_plugin_section(source, section, raw, plugin.options)
        )
    sections: dict[str, dict[str, Any]] = {}
    for section in SCHEMA:
        raw = data.get(section) or {}
        if not isinstance(raw, dict):
            raise ConfigError(source, section, "expected a mapping")
        sections[section] = resolve_section(section, raw, source)
    hessian, solver = sections["to"]["hessian"], sections["to"]["solver"]
    if hessian != "exact" and solver != "ipopt":
        # CasADi's fatrop interface derives the exact Hessian itself and accepts no other.
        raise ConfigError(source, "to.hessian", f"{hessian} needs to.solver: ipopt (got {solver})")
    return Settings.from_dict({"system": plugins["system"].to_dict(), "cost": plugins["cost"].to_dict(),
                               "task": task, **sections}, source)  # fmt: skip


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
    # The layout of the run directory it was read from (its evaluation cache is keyed by it).
    layout: StoredLayout | None = None

    @property
    def data(self) -> dict[str, Any]:
        """The resolved configuration as plain data (what a run directory stores and hashes)."""
        return self.settings.to_dict()

    @property
    def problem_spec(self) -> ProblemSpec:
        """What a TO worker needs to build this problem."""
        return ProblemSpec(self.settings.system, self.settings.cost, self.settings.to, self.settings.task)


def build_problem_parts(
    settings: Settings,
    source: str,
    plugins: PluginLookup | None = None,
    layout: StoredLayout | None = None,
) -> LoadedConfig:
    """Build and validate the system, cost and regions of resolved settings."""
    plugins = plugins or get_registry()
    system = build_system(settings.system, plugins, source, settings.task)
    cost = build_cost(settings.cost, system, plugins, source)
    regions = build_regions(system, settings.evaluation.regions, source)
    return LoadedConfig(source, settings, system, cost, regions, layout)


def load_config(path: str | Path, overrides: list[str] | None = None) -> LoadedConfig:
    """Read, override, validate and build a configuration file."""
    source = str(path)
    data = apply_overrides(read_yaml(path, shipped=True), overrides or [])
    return build_problem_parts(resolve_settings(data, source), source)


def load_resolved(
    resolved: Mapping[str, Any],
    source: str = "<resolved config>",
    layout: StoredLayout | None = None,
) -> LoadedConfig:
    """Rebuild a configuration already resolved (e.g. the copy stored in a run directory); keys it
    lacks, written before they existed, read as what that run did (:mod:`cacto_cli.migrate.absent_keys`)."""
    settings = resolve_settings(with_absent_keys(resolved), source, notices=False)
    return build_problem_parts(settings, source, None, layout)


def dump_config(resolved: Mapping[str, Any], path: str | Path) -> None:
    """Write a resolved configuration as YAML (plain types only, readable by safe_load), atomically."""
    atomic_write_text(path, yaml.safe_dump(dict(resolved), sort_keys=False))
