"""The wheel holds what the source tree has: every module of cacto_cli/ and plugins/ (installed as
cacto_plugins), the shipped configs and URDFs, py.typed, and the LICENSE in its metadata."""

from __future__ import annotations

import email
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import cacto_cli

REPO = Path(__file__).resolve().parents[1]
# What a build reads: the project files and the two package folders.
BUILD_INPUTS = ("pyproject.toml", "setup.py", "README.md", "LICENSE")
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")


def _source_files(folder: str, package: str) -> set[str]:
    """Every module and data file under ``folder``, named as installed under ``package``."""
    root = REPO / folder
    found = set()
    for path in root.rglob("*"):
        if "__pycache__" in path.parts or not path.is_file():
            continue
        if path.suffix in (".py", ".yaml", ".urdf") or path.name == "py.typed":
            found.add(f"{package}/{path.relative_to(root).as_posix()}")
    return found


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    """The wheel built from a copy of the tree (no build/ of an earlier build can leak into it)."""
    pytest.importorskip("build", reason="the test extra's `build` builds the wheel")
    tree = tmp_path_factory.mktemp("tree")
    for name in BUILD_INPUTS:
        shutil.copy2(REPO / name, tree / name)
    for folder in ("cacto_cli", "plugins"):
        shutil.copytree(REPO / folder, tree / folder, ignore=IGNORED, symlinks=True)
    dist = tmp_path_factory.mktemp("dist")
    # No isolation: the installed setuptools builds it (no download).
    command = [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist), str(tree)]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (path,) = dist.glob("*.whl")
    return zipfile.ZipFile(path)


def test_the_wheel_holds_every_module_and_data_file_of_the_tree(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    info = f"cacto-{cacto_cli.__version__}.dist-info"
    expected = _source_files("cacto_cli", "cacto_cli") | _source_files("plugins", "cacto_plugins")
    # The tree's own count as a floor: the study package the hand-written list once missed is in.
    assert {"cacto_cli/study/runner.py", "cacto_cli/py.typed", "cacto_plugins/quickstart.yaml"} <= expected
    assert any(name.startswith("cacto_plugins/urdf/") for name in expected)
    packaged = {name for name in names if not name.startswith(info + "/")}
    assert sorted(expected - packaged) == [], "missing from the wheel"
    assert sorted(packaged - expected) == [], "in the wheel but not in the tree"
    assert f"{info}/licenses/LICENSE" in names
    assert wheel.read(f"{info}/licenses/LICENSE") == (REPO / "LICENSE").read_bytes()


def test_the_wheel_metadata_names_the_license_version_and_entry_points(wheel: zipfile.ZipFile) -> None:
    info = f"cacto-{cacto_cli.__version__}.dist-info"
    metadata = email.message_from_bytes(wheel.read(f"{info}/METADATA"))
    assert metadata["Name"] == "cacto" and metadata["Version"] == cacto_cli.__version__
    assert metadata["License-Expression"] == "BSD-3-Clause"
    assert metadata.get_all("License-File") == ["LICENSE"]
    assert "Typing :: Typed" in metadata.get_all("Classifier")
    assert "docs" in metadata.get_all("Provides-Extra")
    entry_points = wheel.read(f"{info}/entry_points.txt").decode()
    assert "cacto = cacto_cli.app:main" in entry_points
    assert "builtin_systems = cacto_plugins.systems" in entry_points


def test_the_tree_has_no_self_link_in_plugins() -> None:
    """plugins/plugins pointed at plugins/ itself: every module twice, and a loop for tree walkers."""
    assert not [p for p in (REPO / "plugins").iterdir() if p.is_symlink()]
