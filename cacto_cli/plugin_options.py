"""A plugin's options typed by a schema: a dataclass whose fields state type, default, rule and help.

A plugin may declare its options as a plain mapping of defaults (contract v1: each default's type is
the option's type, nested values are the plugin's to check) or as a dataclass (v2)::

    @dataclass(frozen=True)
    class Obstacle:
        center: tuple[float, float]
        a: float = option(1.0, "width", POSITIVE)

    @dataclass(frozen=True)
    class ReachAvoidOptions:
        goal: tuple[float, float] = option((-7.0, 0.0), "goal position")
        obstacles: list[Obstacle] = option([], "ellipse obstacles")

The framework then checks every value against the schema, nested ones included (every number also
within ±``task.MAX_MAGNITUDE``, whatever its rule), and reports one
line per problem with its key (``cost.obstacles[0].a: must be > 0, got -1.0``); ``build`` receives an
instance of the dataclass. Supported types: ``float``, ``int``, ``bool``, ``str``, ``Literal`` of
strings, ``tuple[T, ...]``/``list[T]`` (any length), ``tuple[T, T]`` (that length), a nested
dataclass, and ``T | None``.

The stored form (``config.yaml``, the configuration hash) is what the mapping declaration gave too:
the defaults filled in, top-level ``float`` options as floats, every other value as written.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from cacto_cli.errors import brief, suggest
from cacto_cli.settings import Rule
from cacto_cli.task import MAX_MAGNITUDE

__all__ = [
    "OptionError",
    "OptionSpec",
    "as_options",
    "describe",
    "is_schema",
    "option",
    "resolve",
    "schema_defaults",
    "typed",
]

NUMBER = (int, float)


class OptionError(ValueError):
    """A value the schema refuses; ``key`` is the path inside the section (``obstacles[0].a``)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


def option(default: Any = dataclasses.MISSING, help: str = "", rule: Rule | None = None) -> Any:
    """A schema field with its default (omit it for a required field of a nested item), help and rule."""
    metadata = {"help": help, "rule": rule}
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        value = default
        return dataclasses.field(default_factory=lambda: copy.deepcopy(value), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def is_schema(options: Any) -> bool:
    """Whether a plugin's ``options`` is a schema (a dataclass type) rather than a mapping."""
    return isinstance(options, type) and dataclasses.is_dataclass(options)


@dataclass(frozen=True)
class OptionSpec:
    """One option as ``cacto systems NAME`` and the README show it."""

    name: str
    type: str
    default: Any  # stored form
    help: str
    rule: str


def _hints(schema: type) -> dict[str, Any]:
    return typing.get_type_hints(schema)


def _fields(schema: type) -> tuple[dataclasses.Field[Any], ...]:
    return dataclasses.fields(schema)


def _has_default(f: dataclasses.Field[Any]) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return copy.deepcopy(f.default)
    factory = f.default_factory
    assert callable(factory)
    return factory()


def stored(value: Any) -> Any:
    """A typed value in stored form: dataclasses as mappings, tuples as lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: stored(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [stored(v) for v in value]
    if isinstance(value, Mapping):
        return {k: stored(v) for k, v in value.items()}
    return value


def schema_defaults(schema: type) -> dict[str, Any]:
    """Every option's default in stored form (a schema's options all have defaults)."""
    out = {}
    for f in _fields(schema):
        if not _has_default(f):
            raise TypeError(f"option {f.name!r} of {schema.__name__} needs a default")
        out[f.name] = stored(_default(f))
    return out


def type_text(annotation: Any) -> str:
    """An annotation as the option tables show it: ``float``, ``list of Obstacle``, ``(float, float)``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Literal:
        return " | ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(type_text(a) for a in args)
    if origin in (list, tuple) and (origin is list or (len(args) == 2 and args[1] is Ellipsis)):
        return f"list of {type_text(args[0])}"
    if origin is tuple:
        return "(" + ", ".join(type_text(a) for a in args) + ")"
    if annotation is type(None):
        return "null"
    return getattr(annotation, "__name__", str(annotation))


def describe(schema: type) -> list[OptionSpec]:
    """The options of a schema, in declaration order."""
    hints = _hints(schema)
    specs = []
    for f in _fields(schema):
        rule = f.metadata.get("rule")
        specs.append(
            OptionSpec(
                f.name,
                type_text(hints[f.name]),
                stored(_default(f)) if _has_default(f) else None,
                str(f.metadata.get("help", "")),
                rule.display if rule is not None else "",
            )
        )
    return specs


def _got(value: Any) -> str:
    return brief(value)


def convert(annotation: Any, value: Any, key: str, rule: Rule | None = None) -> Any:
    """``value`` checked against ``annotation`` (and ``rule``) and converted to it; OptionError if not."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return convert(rest[0], value, key, rule)
        raise TypeError(f"unsupported option type {annotation!r}")
    if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
        return typed_item(annotation, value, key)
    if origin is Literal:
        if value not in args:
            choices = ", ".join(str(a) for a in args)
            raise OptionError(key, f"must be one of {choices}, got {_got(value)}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise OptionError(key, f"expected a list, got {_got(value)}")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                what = "numbers" if all(a is float for a in args) else "values"
                raise OptionError(key, f"expected a list of {len(args)} {what}, got {_got(value)}")
            items = [convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))]
        else:
            items = [convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value)]
        converted: Any = tuple(items) if origin is tuple else items
    elif annotation is float:
        if isinstance(value, bool) or not isinstance(value, NUMBER) or not math.isfinite(value):
            raise OptionError(key, f"expected a number, got {_got(value)}")
        converted = float(value)
    elif annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise OptionError(key, f"expected an integer, got {_got(value)}")
        converted = value
    elif annotation is bool:
        if not isinstance(value, bool):
            raise OptionError(key, f"expected true or false, got {_got(value)}")
        converted = value
    elif annotation is str:
        if not isinstance(value, str):
            raise OptionError(key, f"expected a string, got {_got(value)}")
        converted = value
    else:
        raise TypeError(f"unsupported option type {annotation!r}")
    if isinstance(converted, NUMBER) and abs(converted) > MAX_MAGNITUDE:  # whatever the rule says
        raise OptionError(key, f"must be in [-{MAX_MAGNITUDE:g}, {MAX_MAGNITUDE:g}], got {_got(value)}")
    if rule is not None and not rule.check(converted):
        raise OptionError(key, f"must be {rule.broken_by(converted)}, got {_got(value)}")
    return converted


def typed_item(schema: type, value: Any, key: str) -> Any:
    """A nested item (a mapping) as an instance of ``schema``; every key checked."""
    if not isinstance(value, Mapping):
        raise OptionError(key, f"expected a mapping, got {_got(value)}")
    return _instance(schema, value, key + ".")


def _instance(schema: type, value: Mapping[str, Any], prefix: str) -> Any:
    hints = _hints(schema)
    names = [f.name for f in _fields(schema)]
    for name in value:
        if name not in names:
            raise OptionError(f"{prefix}{name}", f"unknown key{suggest(str(name), names)}")
    kwargs = {}
    for f in _fields(schema):
        if f.name in value:
            kwargs[f.name] = convert(hints[f.name], value[f.name], prefix + f.name, f.metadata.get("rule"))
        elif _has_default(f):
            kwargs[f.name] = convert(hints[f.name], stored(_default(f)), prefix + f.name)
        else:
            raise OptionError(prefix + f.name, "missing")
    return schema(**kwargs)


def typed(schema: type, options: Mapping[str, Any]) -> Any:
    """The section's options (stored form) as an instance of the schema, every value checked."""
    return _instance(schema, options, "")


def as_options(schema: type, options: Any) -> Any:
    """``options`` as an instance of ``schema``: as it is, or a mapping (defaults filled in) checked
    and converted, for a ``build`` called directly with a dict."""
    if isinstance(options, schema):
        return options
    return typed(schema, {**schema_defaults(schema), **dict(options)})


def resolve(schema: type, raw: Mapping[str, Any]) -> dict[str, Any]:
    """A section's options in stored form: defaults filled in, each value checked (OptionError).

    Top-level ``float`` options are stored as floats, every other value as written, exactly as the
    mapping declaration stored them, so that the configuration hash of an existing run holds.
    """
    hints = _hints(schema)
    typed(schema, raw)  # every check, nested values included
    out = schema_defaults(schema)
    for name, value in raw.items():
        out[name] = float(value) if hints[name] is float else copy.deepcopy(value)
    return out
