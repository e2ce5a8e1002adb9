"""The documentation: a short README, every section of the old one kept in docs/, and a site that builds.

The site (mkdocs.yml, docs/) is built with ``mkdocs build --strict``: broken links and anchors fail it,
the command pages' options and the configuration tables are generated from the code (docs/hooks.py).
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from docs_site import DOCS, REPO, load_hooks
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.config import load_config

# The headings of the README before it was split by reader (1,097 lines): each section moved to a
# page of docs/, under the same heading.
OLD_README_HEADINGS = [
    "Set-up",
    "Usage",
    "`cacto systems`",
    "`cacto train`",
    "`cacto evaluate`",
    "`cacto grid-eval`",
    "`cacto study`",
    "`cacto export`",
    "`cacto config`",
    "`cacto solve`",
    "Robust TO",
    "TO on a cluster",
    "Biased initial states",
    "Learning-rate schedule",
    "The naive warm start as a challenger",
    "Configuration",
    "Robots from URDF",
    "Writing a plugin",
    "Development",
]


def docs_pages() -> dict[str, str]:
    """Every Markdown page of the site (the study summaries under figures/ are data, not pages)."""
    return {
        str(path.relative_to(DOCS)): path.read_text()
        for path in sorted(DOCS.rglob("*.md"))
        if "figures" not in path.relative_to(DOCS).parts
    }


def test_the_readme_is_short_and_keeps_its_test_command() -> None:
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    fenced = re.findall(r"```bash\n(.*?)```", text, re.S)
    assert any("python -m pytest -q" in block for block in fenced), "CI runs the README's test command"


def test_the_readmes_links_lead_to_files() -> None:
    """The README is read on the forge, not in the site: its relative links are paths of the repository."""
    text = (REPO / "README.md").read_text()
    links = [link.split("#")[0] for link in re.findall(r"\]\(([^)]+)\)", text) if "://" not in link]
    assert links and all((REPO / link).exists() for link in links), [
        link for link in links if not (REPO / link).exists()
    ]


def test_every_section_of_the_old_readme_is_a_heading_in_docs() -> None:
    hooks = load_hooks()
    found = {title.strip() for text in docs_pages().values() for title in hooks.headings(text)}
    missing = [title for title in OLD_README_HEADINGS if title not in found]
    assert not missing, f"sections of the old README with no heading under docs/: {missing}"


def test_a_command_page_lists_every_option_of_its_help() -> None:
    """The generated options are those ``cacto COMMAND --help`` prints, for every command."""
    hooks = load_hooks()
    runner = CliRunner()
    for name in hooks.command_names():
        help_text = runner.invoke(app, [name, "--help"], env={"COLUMNS": "200", "NO_COLOR": "1"}).output
        options = set(re.findall(r"(?<![\w-])--[a-z][\w-]*", help_text))
        assert "--help" in options, help_text
        rendered = hooks.render_command(name)
        first_cells = re.findall(r"^\| (`[^|]*`) \|", rendered, re.M)
        listed = {option for cell in first_cells for option in re.findall(r"--[a-z][\w-]*", cell)}
        assert options <= listed, f"cacto {name}: {sorted(options - listed)} not on its page"


def test_a_command_without_a_page_gets_one_from_its_help() -> None:
    hooks = load_hooks()
    page = hooks.expand(hooks.generated_command_page("export"), "commands/export.md")
    assert page.startswith("# `cacto export`") and "`--format <str>`" in page


def test_generated_links_point_at_the_page_with_the_heading() -> None:
    hooks = load_hooks()
    hooks._ANCHORS.update({"robust-to": "robust-to.md"})
    assert "](../robust-to.md#robust-to)" in hooks._resolve_anchors("see [it](#robust-to)", "commands/x.md")
    assert hooks._resolve_anchors("[it](#unknown)", "a.md") == "[it](#unknown)"


def mkdocs_build(config: Path, out: Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(out)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env={"PYTHONPATH": str(REPO), "NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"},
    )


def test_the_site_builds_strictly_with_the_generated_pages(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs", reason="needs mkdocs: pip install 'cacto[docs]'")
    pytest.importorskip("material", reason="needs mkdocs-material: pip install 'cacto[docs]'")
    pytest.importorskip("mkdocstrings", reason="needs mkdocstrings-python: pip install 'cacto[docs]'")
    site = tmp_path / "site"
    result = mkdocs_build(REPO / "mkdocs.yml", site, REPO)
    assert result.returncode == 0, result.stderr[-4000:]

    hooks = load_hooks()
    for name in hooks.command_names():
        page = (site / "commands" / name / "index.html").read_text()
        assert f"Usage: cacto {name}" in page
    configuration = (site / "configuration" / "index.html").read_text()
    from cacto_cli.settings import iter_fields

    missing = [spec.key for spec in iter_fields() if f"<code>{spec.key}</code>" not in configuration]
    assert not missing, f"configuration keys not in the generated reference: {missing}"
    # the tutorial shows the example plugin's tested code, included from its files
    tutorial = (site / "plugins" / "index.html").read_text()
    plugin_source = (REPO / "examples/plugin-pendulum/cacto_pendulum/plugin.py").read_text()
    for needle in ("def build_pendulum", "class PendulumOptions", "def cacto_register_costs"):
        assert needle in plugin_source and needle.split()[-1] in tutorial
    assert "--8&lt;--" not in tutorial and "[start:" not in tutorial
    assert "cacto_register_systems" in (site / "api" / "index.html").read_text()
    # the settings' links to sections go to the page that explains them (not Performance's namesake)
    assert 'href="../training/#biased-initial-states"' in configuration


def site_copy(tmp_path: Path) -> Path:
    """What the site build reads, copied: docs/, mkdocs.yml and the files the pages include."""
    for module in ("mkdocs", "material", "mkdocstrings"):
        pytest.importorskip(module, reason=f"needs {module}: pip install 'cacto[docs]'")
    copy = tmp_path / "repo"
    shutil.copytree(DOCS, copy / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    for example in ("plugin-pendulum", "urdf-robot"):  # the tutorial includes their files
        shutil.copytree(REPO / "examples" / example, copy / "examples" / example)
    for name in ("mkdocs.yml", "CHANGELOG.md"):
        shutil.copy(REPO / name, copy / name)
    return copy


def test_a_broken_link_fails_the_strict_build(tmp_path: Path) -> None:
    copy = site_copy(tmp_path)
    page = copy / "docs" / "robust-to.md"
    page.write_text(page.read_text() + "\nSee [the options](training.md#no-such-section).\n")
    result = mkdocs_build(copy / "mkdocs.yml", tmp_path / "site", copy)
    assert result.returncode != 0
    assert "no-such-section" in result.stderr


def test_a_command_without_a_page_gets_one_in_the_site_and_its_nav(tmp_path: Path) -> None:
    copy = site_copy(tmp_path)
    (copy / "docs" / "commands" / "solve.md").unlink()
    config = copy / "mkdocs.yml"
    config.write_text(config.read_text().replace("      - cacto solve: commands/solve.md\n", ""))
    assert "commands/solve.md" not in config.read_text()
    result = mkdocs_build(config, tmp_path / "site", copy)
    # a page left out of the nav is a warning (validation.omitted_files): passing means it was added
    assert result.returncode == 0, result.stderr[-4000:]
    page = (tmp_path / "site" / "commands" / "solve" / "index.html").read_text()
    assert "Usage: cacto solve" in page and "--x0" in page
    index = (tmp_path / "site" / "commands" / "index.html").read_text()
    assert 'href="solve/"' in index  # in the nav and in the list of commands


URDF_EXAMPLE = REPO / "examples" / "urdf-robot"


def test_the_tutorials_urdf_robot_builds_and_solves() -> None:
    """docs/plugins.md's URDF robot: the state, limits and tip position it describes, and its solve."""
    pytest.importorskip("adam.casadi", reason="needs the robots extra: pip install 'cacto[robots]'")

    urdf = f"system.urdf={URDF_EXAMPLE / 'two_link.urdf'}"
    loaded = load_config(URDF_EXAMPLE / "two_link.yaml", [urdf])
    system = loaded.system
    assert system.state_names == ("q_shoulder", "q_elbow", "v_shoulder", "v_elbow")
    assert np.asarray(system.control_max).tolist() == [10.0, 10.0]  # the URDF's effort limits

    def tip(q1: float, q2: float) -> list[float]:  # two 1 m rods
        return [math.cos(q1) + math.cos(q1 + q2), math.sin(q1) + math.sin(q1 + q2)]

    for q in ([0.0, 0.0], [math.pi / 2, 0.0], [0.3, 1.1]):
        position = np.asarray(system.end_effector(np.array([*q, 0.0, 0.0]))).ravel()[:2]
        assert np.allclose(position, tip(*q), atol=1e-9)

    result = CliRunner().invoke(
        app, ["solve", str(URDF_EXAMPLE / "two_link.yaml"), "--set", urdf, "--x0", "0,0,0,0", "--json"]
    )
    assert result.exit_code == 0, result.output
    solved = json.loads(result.stdout)
    assert solved["success"]
    q1, q2 = solved["states"][-1][:2]
    assert np.hypot(*(np.array(tip(q1, q2)) - [0.0, 1.5])) < 1e-3
