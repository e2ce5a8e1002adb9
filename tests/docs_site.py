"""The documentation site's hooks (docs/hooks.py), imported for the tests that check what they generate."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def load_hooks() -> ModuleType:
    """docs/hooks.py as a module (it is not a package of the project; mkdocs loads it by path)."""
    spec = importlib.util.spec_from_file_location("cacto_docs_hooks", DOCS / "hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def expanded(page: str) -> str:
    """A docs page's Markdown with its generated blocks filled in, as the site build does."""
    return load_hooks().expand((DOCS / page).read_text(), page)
