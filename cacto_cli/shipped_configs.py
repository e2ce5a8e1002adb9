"""The configurations shipped in the package (``plugins/*.yaml``, installed as ``cacto_plugins``).

A user who installed the wheel has no ``plugins/`` folder: :func:`list_shipped` says which
configurations there are, :func:`copy_shipped` writes one into ``plugins/NAME.yaml`` of a folder,
and :func:`packaged_fallback` lets a configuration argument that names a shipped configuration
(``dubins``, ``dubins.yaml`` or ``plugins/dubins.yaml``) and does not exist locally read the packaged
file. A file that exists locally always wins.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from importlib.abc import Traversable
from pathlib import Path, PurePath

import yaml

from cacto_cli.errors import UserInputError
from cacto_cli.files import atomic_write_text

PACKAGE = "cacto_plugins"
# The folder a checkout holds them in, and the one `cacto configs copy` writes them into.
FOLDER = "plugins"
# A description longer than this is cut at a word (the table folds, but one line reads better).
DESCRIPTION_LIMIT = 130


@dataclass(frozen=True)
class ShippedConfig:
    """One shipped configuration: its name (the file's stem), system and one-line description."""

    name: str
    system: str
    description: str
    resource: Traversable

    @property
    def file_name(self) -> str:
        """``NAME.yaml``."""
        return f"{self.name}.yaml"

    def text(self) -> str:
        """The file's text, as shipped."""
        return self.resource.read_text(encoding="utf-8")


def _folder() -> Traversable:
    return resources.files(PACKAGE)


def describe(text: str) -> str:
    """The first sentence of the file's leading comment block (cut at a word if long)."""
    lines = []
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped.startswith("#"):
            break
        lines.append(stripped.lstrip("#").strip())
    block = " ".join(part for part in lines if part)
    end = block.find(". ")
    sentence = block[: end + 1] if end >= 0 else block
    if len(sentence) <= DESCRIPTION_LIMIT:
        return sentence
    return sentence[: DESCRIPTION_LIMIT - 3].rsplit(" ", 1)[0] + "..."


def _system_of(text: str) -> str:
    # The shipped files are ours (plain mappings): no need for the checked loader of config.py.
    data = yaml.safe_load(text) or {}
    system = data.get("system") if isinstance(data, dict) else None
    name = system.get("name") if isinstance(system, dict) else None
    return str(name) if name is not None else "-"


def list_shipped() -> list[ShippedConfig]:
    """Every shipped configuration, by name."""
    found = []
    for entry in _folder().iterdir():
        if entry.is_file() and entry.name.endswith(".yaml"):
            text = entry.read_text(encoding="utf-8")
            found.append(ShippedConfig(entry.name[: -len(".yaml")], _system_of(text), describe(text), entry))
    return sorted(found, key=lambda config: config.name)


def shipped(name: str) -> ShippedConfig:
    """The shipped configuration called ``name`` (``NAME`` or ``NAME.yaml``); an unknown name is a
    UserInputError listing the names."""
    wanted = name[: -len(".yaml")] if name.endswith(".yaml") else name
    configs = list_shipped()
    for config in configs:
        if config.name == wanted:
            return config
    names = ", ".join(config.name for config in configs)
    raise UserInputError(f"unknown shipped config {name!r}; the shipped configs: {names}")


def copy_shipped(name: str, to: str | os.PathLike[str] = ".", force: bool = False) -> Path:
    """Write the shipped configuration ``name`` to ``TO/plugins/NAME.yaml``; an existing file is
    refused unless ``force``. Returns the path written."""
    config = shipped(name)
    target = Path(to) / FOLDER / config.file_name
    if target.is_dir():
        raise UserInputError(f"{target}: is a directory")
    if target.exists() and not force:
        raise UserInputError(f"{target} exists; pass --force to overwrite it")
    target.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(target, config.text())
    return target


def _shipped_name(path: str | os.PathLike[str]) -> str | None:
    """The shipped name a path spells: ``NAME``, ``NAME.yaml`` or ``plugins/NAME.yaml`` (relative)."""
    pure = PurePath(path)
    if pure.is_absolute():
        return None
    parts = [part for part in pure.parts if part != "."]
    if len(parts) == 2 and parts[0] == FOLDER and parts[1].endswith(".yaml"):
        return parts[1][: -len(".yaml")]
    if len(parts) == 1:
        return parts[0][: -len(".yaml")] if parts[0].endswith(".yaml") else parts[0]
    return None


def packaged_fallback(path: str | os.PathLike[str]) -> ShippedConfig | None:
    """The shipped configuration a missing local ``path`` names, or None (the path exists, or it
    names none)."""
    name = _shipped_name(path)
    if name is None or Path(path).exists():
        return None
    return next((config for config in list_shipped() if config.name == name), None)


def missing_hint() -> str:
    """What to add to "file not found" for a configuration: where the shipped ones are."""
    names = ", ".join(config.name for config in list_shipped())
    return f" (the shipped configs, by name: {names}; `cacto configs` lists them)"
