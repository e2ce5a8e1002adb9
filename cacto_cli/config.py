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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cacto_cli.contracts import (
    PluginContractError,
    PluginOptionError,
    Region,
    validate_cost,
    validate_region,
    validate_system,
)
from cacto_cli.errors import UserInputError
from cacto_cli.plugins import Registry, get_registry, suggest


@dataclass(frozen=True)
class Field:
    """One framework option: its default, accepted type and an optional range check."""

    default: Any
    kind: type | tuple[type, ...]
    check: Callable[[Any], bool] | None = None
    rule: str = ""
    choices: tuple[str, ...] = ()


def _positive(v: Any) -> bool:
    return v > 0


def _non_negative(v: Any) -> bool:
    return v >= 0


def _unit(v: Any) -> bool:
    return 0 < v <= 1


def _fraction(v: Any) -> bool:
    return 0 <= v <= 1


def _positive_int_list(v: Any) -> bool:
    return len(v) > 0 and all(isinstance(k, int) and not isinstance(k, bool) and k > 0 for k in v)


NUMBER = (int, float)

SCHEMA: dict[str, dict[str, Field]] = {
    "to": {
        "solver": Field("fatrop", str, choices=("fatrop", "ipopt")),
        "tol": Field(1e-6, NUMBER, _positive, "> 0"),
        "max_iter": Field(1000, int, _positive, "> 0"),
        "print_level": Field(0, int, lambda v: 0 <= v <= 12, "in 0..12"),
        "control_bounds": Field("penalty", str, choices=("penalty", "hard")),
        "linear_solver": Field("mumps", str, choices=("mumps",)),
        "acceptable_tol": Field(1e-4, NUMBER, _positive, "> 0"),
        "max_seconds": Field(60.0, NUMBER, _positive, "> 0"),
        "solver_cache_mb": Field(768, int, _positive, "> 0"),
        "fallback": Field("naive", str, choices=("naive", "none")),
        "warm_start_limit": Field(10.0, NUMBER, lambda v: v >= 1, ">= 1"),
    },
    "training": {
        "e_update": Field(200, int, _positive, "> 0"),
        "full_horizon_fraction": Field(0.5, NUMBER, _fraction, "in [0, 1]"),
        "updates_per_iteration": Field(
            [1000, 4000, 7000, 10000, 13000, 16000],
            list,
            _positive_int_list,
            "a list of positive integers",
        ),
        "max_updates": Field(50000, int, _positive, "> 0"),
        "batch_size": Field(128, int, _positive, "> 0"),
        "buffer_size": Field(65536, int, _positive, "> 0"),
        "lr_critic": Field(5e-4, NUMBER, _positive, "> 0"),
        "lr_actor": Field(1e-3, NUMBER, _positive, "> 0"),
        "tau": Field(1e-3, NUMBER, _unit, "in (0, 1]"),
        "td_steps": Field(50, int, _non_negative, ">= 0"),
        "monte_carlo": Field(False, bool),
        "k_s": Field(1e3, NUMBER, _non_negative, ">= 0"),
        "reg_l1": Field(0.0, NUMBER, _non_negative, ">= 0"),
        "reg_l2": Field(0.0, NUMBER, _non_negative, ">= 0"),
        "prioritized": Field(False, bool),
        "prioritized_alpha": Field(0.6, NUMBER, _non_negative, ">= 0"),
        "prioritized_beta": Field(0.4, NUMBER, _non_negative, ">= 0"),
        "prioritized_epsilon": Field(1e-6, NUMBER, _positive, "> 0"),
        "checkpoint_every": Field(5000, int, _positive, "> 0"),
        "device": Field("cpu", str, choices=("cpu", "cuda", "auto")),
        "compile": Field("auto", (str, bool), choices=("auto", "true", "false")),
        "seed": Field(0, int, _non_negative, ">= 0"),
    },
    "networks": {
        "critic_type": Field("sine", str, choices=("sine", "elu", "relu", "sine-elu")),
        "critic_hidden": Field([64, 64, 128, 128], list, _positive_int_list, "a list of positive integers"),
        "omega0": Field(10.0, NUMBER, _positive, "> 0"),
        "actor_hidden": Field([256, 256], list, _positive_int_list, "a list of positive integers"),
        "actor_output": Field("linear", str, choices=("linear", "tanh")),
        "embed_angles": Field(True, bool),
    },
    "executor": {
        "workers": Field(2, int, _positive, "> 0"),
    },
    "evaluation": {
        "regions": Field({}, dict),
        "rollout_points": Field(6, int, _non_negative, ">= 0"),
    },
}

PLUGIN_SECTIONS = ("system", "cost")
SECTIONS = (*PLUGIN_SECTIONS, *SCHEMA)
REGION_KEYS = {"axes", "low", "high", "mesh", "fixed", "sampled", "seed", "t0"}


def _type_name(kind: type | tuple[type, ...]) -> str:
    if kind == NUMBER:
        return "a number"
    names = {
        int: "an integer",
        float: "a number",
        str: "a string",
        bool: "true or false",
        list: "a list",
        dict: "a mapping",
    }
    if isinstance(kind, tuple):
        return " or ".join(names.get(k, str(k)) for k in kind)
    return names.get(kind, str(kind))  # type: ignore[arg-type]


def _type_ok(value: Any, kind: type | tuple[type, ...]) -> bool:
    if isinstance(value, bool) and not (kind is bool or (isinstance(kind, tuple) and bool in kind)):
        return False
    if kind is float or kind == NUMBER:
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


def _fail(source: str, key: str, message: str) -> UserInputError:
    return UserInputError(f"{source}: {key}: {message}")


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
    source: str, section: str, raw: Any, options: Mapping[str, Any], registry_names: list[str]
) -> dict[str, Any]:
    out = copy.deepcopy(dict(options))
    for key, value in raw.items():
        if key == "name":
            continue
        if key not in options:
            raise _fail(source, f"{section}.{key}", f"unknown key{suggest(key, options)}")
        default = options[key]
        kind: type | tuple[type, ...] = NUMBER if isinstance(default, float) else type(default)
        if isinstance(default, int) and not isinstance(default, bool):
            kind = int
        if not _type_ok(value, kind):
            raise _fail(source, f"{section}.{key}", f"expected {_type_name(kind)}, got {value!r}")
        out[key] = float(value) if kind == NUMBER else value
    return out


def _validate_region(source: str, name: str, raw: Any, state_names: tuple[str, ...]) -> Region:
    key = f"evaluation.regions.{name}"
    if not isinstance(raw, dict):
        raise _fail(source, key, "expected a mapping")
    for k in raw:
        if k not in REGION_KEYS:
            raise _fail(source, f"{key}.{k}", f"unknown key{suggest(k, REGION_KEYS)}")
    for k in ("axes", "low", "high", "mesh"):
        if k not in raw:
            raise _fail(source, f"{key}.{k}", "missing")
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
        raise _fail(source, key, f"malformed region ({exc})") from None
    try:
        validate_region(region, state_names)
    except PluginContractError as exc:
        raise _fail(source, key, str(exc)) from None
    return region


def resolve_config(data: dict[str, Any], source: str, registry: Registry | None = None) -> dict[str, Any]:
    """Validate a raw configuration and fill in every default; returns the resolved mapping."""
    registry = registry or get_registry()
    for section in data:
        if section not in SECTIONS:
            raise _fail(source, str(section), f"unknown section{suggest(str(section), SECTIONS)}")
    resolved: dict[str, Any] = {}
    for section, table, getter in (
        ("system", registry.systems, registry.system),
        ("cost", registry.costs, registry.cost),
    ):
        raw = data.get(section)
        if not isinstance(raw, dict) or "name" not in raw:
            raise _fail(source, f"{section}.name", "missing (which plugin to use)")
        name = raw["name"]
        if not isinstance(name, str) or name not in table:
            raise _fail(source, f"{section}.name", f"unknown {section} {name!r}{suggest(str(name), table)}")
        plugin = getter(name)
        options = _validate_plugin_section(source, section, raw, plugin.options, list(table))
        resolved[section] = {"name": name, **options}
    for section, fields in SCHEMA.items():
        raw = data.get(section) or {}
        if not isinstance(raw, dict):
            raise _fail(source, section, "expected a mapping")
        out: dict[str, Any] = {}
        for key in raw:
            if key not in fields:
                raise _fail(source, f"{section}.{key}", f"unknown key{suggest(str(key), fields)}")
        for key, spec in fields.items():
            value = raw.get(key, copy.deepcopy(spec.default))
            full = f"{section}.{key}"
            if not _type_ok(value, spec.kind):
                raise _fail(source, full, f"expected {_type_name(spec.kind)}, got {value!r}")
            if isinstance(value, bool) and spec.choices:  # YAML reads true/false as booleans
                value = "true" if value else "false"
            if spec.choices and value not in spec.choices:
                hint = suggest(str(value), spec.choices)
                raise _fail(source, full, f"must be one of {', '.join(spec.choices)}, got {value!r}{hint}")
            if spec.check is not None and not spec.check(value):
                raise _fail(source, full, f"must be {spec.rule}, got {value!r}")
            out[key] = float(value) if spec.kind == NUMBER else value
        resolved[section] = out
    return resolved


@dataclass(frozen=True)
class LoadedConfig:
    """A resolved configuration with its built system and cost."""

    path: str
    data: dict[str, Any]
    system: Any
    cost: Any
    regions: dict[str, Region]


def build_problem_parts(
    resolved: dict[str, Any], source: str, registry: Registry | None = None
) -> LoadedConfig:
    """Build and validate the system, cost and regions of a resolved configuration."""
    registry = registry or get_registry()
    sys_section = dict(resolved["system"])
    cost_section = dict(resolved["cost"])
    sys_plugin = registry.system(sys_section.pop("name"))
    cost_plugin = registry.cost(cost_section.pop("name"))
    try:
        system = validate_system(sys_plugin.build(sys_section))
    except PluginOptionError as exc:
        raise _fail(source, f"system.{exc.key}", exc.message) from None
    except PluginContractError as exc:
        raise _fail(source, "system", str(exc)) from None
    try:
        cost = validate_cost(cost_plugin.build(system, cost_section), system)
    except PluginOptionError as exc:
        raise _fail(source, f"cost.{exc.key}", exc.message) from None
    except PluginContractError as exc:
        raise _fail(source, "cost", str(exc)) from None
    regions = dict(system.regions)
    for name, raw in resolved["evaluation"]["regions"].items():
        regions[name] = _validate_region(source, str(name), raw, system.state_names)
    return LoadedConfig(source, resolved, system, cost, regions)


def load_config(path: str | Path, overrides: list[str] | None = None) -> LoadedConfig:
    """Read, override, validate and build a configuration file."""
    source = str(path)
    data = apply_overrides(read_yaml(path), overrides or [])
    resolved = resolve_config(data, source)
    return build_problem_parts(resolved, source)


def load_resolved(resolved: dict[str, Any], source: str = "<resolved config>") -> LoadedConfig:
    """Rebuild a configuration already resolved (e.g. the copy stored in a run directory)."""
    return build_problem_parts(resolve_config(resolved, source), source)


def dump_config(resolved: dict[str, Any], path: str | Path) -> None:
    """Write a resolved configuration as YAML (plain types only, readable by safe_load)."""
    Path(path).write_text(yaml.safe_dump(resolved, sort_keys=False))
