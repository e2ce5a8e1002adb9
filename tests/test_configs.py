"""`cacto configs` and the shipped configurations: listed, copied out, and read by name where no
local file is, as a user who installed only the wheel has them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

import cacto_cli
from cacto_cli.app import app
from cacto_cli.config import read_yaml

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "plugins").glob("*.yaml"))
NAMES = [p.stem for p in SHIPPED]


def _first_comment_line(path: Path) -> str:
    return path.read_text().splitlines()[0].lstrip("#").strip()


def test_configs_lists_every_shipped_file_with_its_system_and_comment() -> None:
    result = CliRunner().invoke(app, ["configs", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [r["name"] for r in rows] == NAMES and len(NAMES) >= 6
    for row, path in zip(rows, SHIPPED, strict=True):
        assert row["system"] == yaml.safe_load(path.read_text())["system"]["name"]
        # The description is the start of the file's first comment (one sentence, maybe cut).
        description = row["description"].removesuffix("...")
        first = _first_comment_line(path)
        assert description and (first.startswith(description) or description.startswith(first))
    table = CliRunner().invoke(app, ["configs"])
    assert table.exit_code == 0 and all(name in table.stdout for name in NAMES)


def test_copy_writes_the_shipped_file_and_refuses_to_overwrite(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["configs", "copy", "dubins"])
    assert result.exit_code == 0, result.output
    target = tmp_path / "plugins" / "dubins.yaml"
    assert target.read_bytes() == (REPO / "plugins" / "dubins.yaml").read_bytes()
    target.write_text("# mine\n")
    again = CliRunner().invoke(app, ["configs", "copy", "dubins"])
    assert again.exit_code == 2
    assert again.stderr.strip() == "error: plugins/dubins.yaml exists; pass --force to overwrite it"
    assert target.read_text() == "# mine\n"
    forced = CliRunner().invoke(app, ["configs", "copy", "dubins.yaml", "--force"])
    assert forced.exit_code == 0, forced.output
    assert target.read_bytes() == (REPO / "plugins" / "dubins.yaml").read_bytes()
    elsewhere = CliRunner().invoke(app, ["configs", "copy", "quickstart", "--to", str(tmp_path / "a" / "b")])
    assert elsewhere.exit_code == 0, elsewhere.output
    assert (tmp_path / "a" / "b" / "plugins" / "quickstart.yaml").read_text() == (
        REPO / "plugins" / "quickstart.yaml"
    ).read_text()


def test_copy_of_an_unknown_name_lists_the_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["configs", "copy", "dubin"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: unknown shipped config 'dubin'")
    assert all(name in lines[0] for name in NAMES)
    assert not (tmp_path / "plugins").exists()


@pytest.mark.parametrize("spelling", ["plugins/quickstart.yaml", "quickstart", "./plugins/quickstart.yaml"])
def test_a_missing_config_that_names_a_shipped_one_reads_the_packaged_file(
    spelling: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["config", "show", spelling, "--json"])
    assert result.exit_code == 0, result.output
    assert "reading the shipped config 'quickstart'" in result.stderr
    monkeypatch.chdir(REPO)
    expected = CliRunner().invoke(app, ["config", "show", "plugins/quickstart.yaml", "--json"])
    assert json.loads(result.stdout) == json.loads(expected.stdout)


def test_a_local_file_wins_over_the_shipped_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "plugins").mkdir()
    local = yaml.safe_load((REPO / "plugins" / "quickstart.yaml").read_text())
    local["training"]["seed"] = 7
    (tmp_path / "plugins" / "quickstart.yaml").write_text(yaml.safe_dump(local))
    result = CliRunner().invoke(app, ["config", "show", "plugins/quickstart.yaml", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["training"]["seed"] == 7
    assert "shipped" not in result.stderr


def test_a_missing_config_that_names_none_says_where_the_shipped_ones_are(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["config", "show", "plugins/nothing.yaml"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: plugins/nothing.yaml: file not found")
    assert "cacto configs" in lines[0] and "quickstart" in lines[0]
    # Other readers (a study file, a run's config.yaml) never fall back to a shipped config.
    with pytest.raises(cacto_cli.errors.UserInputError, match=r"^dubins\.yaml: file not found$"):
        read_yaml("dubins.yaml")


def test_train_by_the_shipped_name_from_an_empty_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    overrides = [part for item in TINY_TOY for part in ("--set", item)]
    result = CliRunner().invoke(app, ["train", "single_integrator_1d", "--run-dir", "run", *overrides])
    assert result.exit_code == 0, result.output
    assert "reading the shipped config 'single_integrator_1d'" in result.stderr
    stored = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert stored["system"]["name"] == "single_integrator_1d" and stored["task"]["horizon"] == 20


def test_version_from_the_console_entry_point() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cacto_cli", "--version"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout == f"cacto {cacto_cli.__version__}\n"
    assert CliRunner().invoke(app, ["--version"]).stdout == result.stdout
