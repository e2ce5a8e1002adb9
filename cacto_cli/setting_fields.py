"""One framework option as the loader, the configuration reference and ``cacto config show`` see
it (:class:`FieldSpec`), and how a dataclass field's annotation and default become one."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from cacto_cli.errors import ConfigError, brief, suggest
from cacto_cli.setting_rules import Rule


@dataclass(frozen=True)
class FieldSpec:
    """One option as the loader, the README table and ``cacto config show`` see it."""

    section: str
    name: str
    kind: str  # "float" | "int" | "bool" | "str" | "choice" | "int_list" | "mapping"
    default: Any  # in the stored form (lists, not tuples)
    help: str
    rule: Rule | None = None
    choices: tuple[str, ...] = ()
    shown_default: str = ""
    # Words a number field takes besides numbers (``auto`` of ``to.max_iter``): kept as given.
    keywords: tuple[str, ...] = ()

    @property
    def takes_booleans(self) -> bool:
        """A choice among strings that include "true" and "false" also takes YAML's booleans."""
        return self.kind == "choice" and {"true", "false"} <= set(self.choices)

    @property
    def key(self) -> str:
        """``section.name``."""
        return f"{self.section}.{self.name}"

    @property
    def allowed(self) -> str:
        """What values are allowed, as the configuration table shows it."""
        if self.choices:
            return ", ".join(self.choices)
        if self.kind == "bool":
            return "true, false"
        if self.kind == "mapping":
            return "named regions, see below"
        if self.kind == "str":
            return "a string"
        shown = self.rule.display if self.rule is not None else ""
        return ", ".join([shown, *self.keywords]) if self.keywords else shown

    @property
    def default_text(self) -> str:
        """The default as the configuration table shows it."""
        if self.shown_default:
            return self.shown_default
        value = self.default
        if isinstance(value, bool):
            return "true" if value else "false"
        return str(value)

    def check(self, value: Any, source: str) -> Any:
        """The value in its stored form; a wrong type, choice or range is a :class:`ConfigError`."""
        key = self.key
        if isinstance(value, bool) and self.takes_booleans:  # YAML reads true/false as booleans
            value = "true" if value else "false"
        if isinstance(value, str) and value in self.keywords:
            return value
        if not type_ok(value, self.kind):
            expected = "a string or true or false" if self.takes_booleans else _TYPE_NAMES[self.kind]
            if self.keywords:
                expected = " or ".join([expected, *self.keywords])
            raise ConfigError(source, key, f"expected {expected}, got {brief(value)}")
        if self.choices and value not in self.choices:
            hint = suggest(str(value), self.choices)
            raise ConfigError(
                source, key, f"must be one of {', '.join(self.choices)}, got {brief(value)}{hint}"
            )
        if self.rule is not None and not self.rule.check(value):
            raise ConfigError(source, key, f"must be {self.rule.broken_by(value)}, got {brief(value)}")
        return float(value) if self.kind == "float" else value


_TYPE_NAMES = {
    "float": "a number",
    "int": "an integer",
    "bool": "true or false",
    "str": "a string",
    "choice": "a string",
    "int_list": "a list",
    "mapping": "a mapping",
}


def type_ok(value: Any, kind: str) -> bool:
    if isinstance(value, bool) and kind != "bool":
        return False
    if kind == "float":
        return isinstance(value, (int, float)) and math.isfinite(value)
    expected = {"int": int, "bool": bool, "str": str, "choice": str, "int_list": list, "mapping": dict}[kind]
    return isinstance(value, expected)


def keywords_of(annotation: Any) -> tuple[str, ...]:
    """The words of a number field that also takes some (``int | Literal["auto"]``)."""
    if typing.get_origin(annotation) not in (typing.Union, types.UnionType):
        return ()
    words: list[str] = []
    for arg in typing.get_args(annotation):
        if typing.get_origin(arg) is Literal:
            words.extend(str(a) for a in typing.get_args(arg))
    return tuple(words)


def kind_of(annotation: Any) -> tuple[str, tuple[str, ...]]:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):  # a number or some words: the number's kind
        numbers = [arg for arg in typing.get_args(annotation) if arg in (int, float)]
        if len(numbers) != 1:
            raise TypeError(f"unsupported settings type {annotation!r}")
        return kind_of(numbers[0])
    if origin is Literal:
        return "choice", tuple(str(a) for a in typing.get_args(annotation))
    if annotation is float:
        return "float", ()
    if annotation is bool:
        return "bool", ()
    if annotation is int:
        return "int", ()
    if annotation is str:
        return "str", ()
    if origin is tuple:
        return "int_list", ()
    if origin in (Mapping, dict) or annotation is dict:
        return "mapping", ()
    raise TypeError(f"unsupported settings type {annotation!r}")


def default_of(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    factory = f.default_factory
    assert callable(factory)
    return factory()
