"""Typed settings: they are the schema (the docs' table, ``cacto config``), and resolving keeps old hashes."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest
from docs_site import expanded
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.config import load_config, load_resolved, read_yaml, resolve_settings
from cacto_cli.errors import UserInputError
from cacto_cli.migrate.absent_keys import changed_defaults
from cacto_cli.run_dir import RunDir, run_config_hash
from cacto_cli.settings import (
    SCHEMA,
    ExecutorSettings,
    Settings,
    TOSettings,
    TrainingSettings,
    iter_fields,
    markdown_table,
    resolve_workers,
    to_settings,
)
from cacto_cli.task import task_markdown_table

REPO = Path(__file__).resolve().parents[1]
RESOLVED_V1 = REPO / "tests" / "data" / "resolved_v1"
SETTINGS_MARKER = "<!-- cacto:settings-table -->"


def test_the_docs_configuration_table_is_the_schema() -> None:
    text = (REPO / "docs" / "configuration.md").read_text()
    assert SETTINGS_MARKER in text
    assert markdown_table() in expanded("configuration.md"), (
        "the site's configuration table is not generated from cacto_cli/settings.py"
    )


def test_the_table_has_one_row_per_field_with_its_default() -> None:
    rows = markdown_table().splitlines()[2:]
    assert len(rows) == sum(len(fields) for fields in SCHEMA.values())
    by_key = {re.match(r"\| `([^`]+)` \| `([^`]*)` \|", row).groups() for row in rows}  # type: ignore[union-attr]
    assert ("to.max_seconds", "60.0") in by_key and ("training.tau", "1e-03") in by_key
    assert ("training.updates_per_iteration", "[1000, 4000, 7000, 10000, 13000, 16000]") in by_key


def test_every_field_has_help_and_a_default_that_passes_its_own_check() -> None:
    for spec in iter_fields():
        assert spec.help, spec.key
        assert spec.check(spec.default, "x") == spec.default, spec.key


def test_typed_sections_match_the_stored_form() -> None:
    loaded = load_config(REPO / "plugins" / "dubins.yaml", ["training.k_s=0", "networks.actor_hidden=[8, 4]"])
    settings = loaded.settings
    assert isinstance(settings.training, TrainingSettings) and settings.training.k_s == 0.0
    assert settings.networks.actor_hidden == (8, 4)  # a tuple in memory ...
    assert loaded.data["networks"]["actor_hidden"] == [8, 4]  # ... a list when stored
    assert settings.to == TOSettings(watchdog=True)  # the shipped configs pin fatrop's watchdog on
    assert Settings.from_dict(loaded.data) == settings
    assert settings.system.name == "dubins" and settings.task.horizon == 500
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.training.k_s = 1.0  # type: ignore[misc]


def test_partial_to_options_are_checked_like_a_config() -> None:
    assert to_settings({"solver": "ipopt"}).solver == "ipopt"
    assert to_settings(None) == TOSettings()
    with pytest.raises(UserInputError, match=r"to\.tol: must be > 0, got -1"):
        to_settings({"tol": -1})
    with pytest.raises(UserInputError, match=r"to\.tols: unknown key \(did you mean 'tol'\?\)"):
        to_settings({"tols": 1e-3})


def test_workers_default_and_check() -> None:
    assert resolve_workers(ExecutorSettings(workers=3)) == 3
    assert resolve_workers(ExecutorSettings(workers=3), 1) == 1
    with pytest.raises(UserInputError, match=r"workers: must be in 1..1024, got 0"):
        resolve_workers(ExecutorSettings(), 0)


# --- the configuration hash of existing runs ---------------------------------------------------------

HASHES = json.loads((RESOLVED_V1 / "hashes.json").read_text())


def v1_run_dir(tmp_path: Path, name: str) -> Path:
    """A run directory whose config.yaml is the stored v1 resolution of ``name`` (task keys in system:)."""
    folder = tmp_path / name
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "config.yaml").write_text((RESOLVED_V1 / f"{name}.yaml").read_text())
    return folder


@pytest.mark.parametrize("name", sorted(HASHES))
def test_a_stored_config_accepts_the_hash_its_checkpoints_carry(tmp_path: Path, name: str) -> None:
    """config.yaml files written before the typed settings and before the task section
    (tests/data/resolved_v1) accept the hash their checkpoints carry, as ``cacto train --resume``
    checks it, and resolve to the same configuration as their new layout."""
    run = RunDir.open(v1_run_dir(tmp_path, name))
    assert run.layout.system is not None and "dt" in run.layout.system
    assert run.accepts_hash(HASHES[name]) and run.accepts_hash(run.config_hash)
    assert not run.accepts_hash("0" * 64)
    stored = read_yaml(RESOLVED_V1 / f"{name}.yaml")
    assert run.settings.task.dt == stored["system"]["dt"]
    assert run.settings.task.horizon == stored["system"]["horizon"]
    assert "dt" not in run.settings.system.options


# dubins.yaml's schedule and buffer changed after the typed settings (the car's defaults); the
# double integrator's k_s after issue 16's sweep: with the old value set back, the rest must match.
CHANGED_SINCE_V1 = {"double_integrator": {"training": {"k_s": 1000.0, "compare_naive": 0.0}}}


@pytest.mark.parametrize("name", ["double_integrator", "single_integrator_1d", "quickstart"])
def test_a_shipped_config_resolves_as_before(name: str) -> None:
    """A new run of a shipped config (task: section now) is the run its stored v1 resolution
    describes: the same settings, the same hash (with the defaults changed since set back)."""
    resolved = load_config(REPO / "plugins" / f"{name}.yaml").data
    for section, values in CHANGED_SINCE_V1.get(name, {}).items():
        assert all(resolved[section][key] != value for key, value in values.items())
        resolved[section].update(values)
    # Keys added since with a default that is not what the stored run did: it reads them so.
    for (section, key), baseline in changed_defaults().items():
        resolved[section][key] = baseline
    stored = read_yaml(RESOLVED_V1 / f"{name}.yaml")
    assert resolved == load_resolved(stored).data
    assert run_config_hash(resolved) == run_config_hash(load_resolved(stored).data)
    for section in stored:
        if section == "system":  # its task keys are under task: now
            for key, value in stored["system"].items():
                where = "system" if key in resolved["system"] else "task"
                assert resolved[where][key] == value, key
            continue
        assert {k: v for k, v in resolved[section].items() if k in stored[section]} == stored[section]


def test_a_run_dir_hash_survives_a_resumable_override(tmp_path: Path) -> None:
    loaded = load_config(REPO / "plugins" / "quickstart.yaml")
    run = RunDir.create(tmp_path / "run", loaded.settings)
    before = RunDir.open(run.path).config_hash
    changed = resolve_settings({**run.resolved, "executor": {"workers": 7}}, "x")
    run.write_config(changed)
    again = RunDir.open(run.path)
    assert again.settings.executor.workers == 7 and again.config_hash == before
    assert again.layout.system is None and "task" in read_yaml(run.config_path)


def test_a_v1_run_dir_keeps_its_layout_when_rewritten(tmp_path: Path) -> None:
    """Resuming with another number of workers rewrites config.yaml: a run made before the task
    section keeps its layout, so its old checkpoints stay valid."""
    run = RunDir.open(v1_run_dir(tmp_path, "quickstart"))
    changed = resolve_settings({**run.resolved, "executor": {"workers": 7}}, "x")
    run.write_config(changed)
    stored = read_yaml(run.config_path)
    assert "task" not in stored and stored["system"]["horizon"] == 60
    again = RunDir.open(run.path)
    assert again.settings.executor.workers == 7 and again.accepts_hash(HASHES["quickstart"])


# --- cacto config ------------------------------------------------------------------------------------


def test_config_show_prints_the_resolved_settings_with_help() -> None:
    config = REPO / "plugins" / "double_integrator.yaml"
    shown = CliRunner().invoke(app, ["config", "show", str(config), "--set", "training.k_s=0", "--json"])
    assert shown.exit_code == 0, shown.output
    assert json.loads(shown.stdout) == load_config(config, ["training.k_s=0"]).data
    table = CliRunner().invoke(app, ["config", "show", str(config)], terminal_width=200)
    assert table.exit_code == 0, table.output
    assert "training.tau" in table.stdout and "target critic soft update" in table.stdout


def test_config_show_of_a_run_and_bad_input(tmp_path: Path) -> None:
    loaded = load_config(REPO / "plugins" / "quickstart.yaml")
    run = RunDir.create(tmp_path / "run", loaded.settings)
    shown = CliRunner().invoke(app, ["config", "show", str(run.path), "--json"])
    assert shown.exit_code == 0 and json.loads(shown.stdout) == loaded.data
    refused = CliRunner().invoke(app, ["config", "show", str(run.path), "--set", "training.k_s=0"])
    assert refused.exit_code == 2 and "--set applies to a CONFIG" in refused.stderr
    missing = CliRunner().invoke(app, ["config", "show", str(tmp_path / "nope.yaml")])
    assert missing.exit_code == 2 and "file not found" in missing.stderr


def test_config_schema_prints_the_table() -> None:
    printed = CliRunner().invoke(app, ["config", "schema"])
    assert printed.exit_code == 0
    assert printed.stdout.strip() == markdown_table() + "\n\n" + task_markdown_table()
