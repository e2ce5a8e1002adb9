"""``cacto config``: the resolved settings of a configuration or run, and the schema they follow."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.table import Table

from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.config import apply_overrides, read_yaml, resolve_settings
from cacto_cli.errors import UserInputError
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import SCHEMA, Settings, markdown_table
from cacto_cli.task import TASK_HELP, task_markdown_table

config_app = typer.Typer(
    help="Show the resolved settings of a configuration or run, or the schema of the settings.",
    no_args_is_help=True,
)
app.add_typer(config_app, name="config")


def resolved_settings(target: Path, overrides: list[str] | None = None) -> Settings:
    """The settings of a CONFIG.yaml (with ``--set`` overrides) or of a run directory."""
    if RunDir.is_run_dir(target):
        if overrides:
            raise UserInputError("--set applies to a CONFIG; a run directory's configuration is fixed")
        return RunDir.open(target).settings
    if target.is_dir():
        raise UserInputError(f"{target}: not a cacto run directory (no config.yaml) nor a CONFIG.yaml")
    return resolve_settings(apply_overrides(read_yaml(target, shipped=True), overrides or []), str(target))


def settings_rows(settings: Settings) -> list[dict[str, Any]]:
    """One row per option: key, resolved value and its help (plugin options have none)."""
    resolved = settings.to_dict()
    rows: list[dict[str, Any]] = []
    for section in ("system", "cost"):
        for key, value in resolved[section].items():
            help_text = (
                f"the {section} plugin"
                if key == "name"
                else f"an option of {section} {settings_name(settings, section)!r}"
            )
            rows.append({"key": f"{section}.{key}", "value": value, "help": help_text})
    for key, value in resolved["task"].items():
        suggested = "" if value is not None else " (null: what the system suggests)"
        rows.append({"key": f"task.{key}", "value": value, "help": TASK_HELP[key] + suggested})
    for section, specs in SCHEMA.items():
        for key, spec in specs.items():
            rows.append({"key": spec.key, "value": resolved[section][key], "help": spec.help})
    return rows


def settings_name(settings: Settings, section: str) -> str:
    """The plugin named by a ``system`` or ``cost`` section."""
    return settings.system.name if section == "system" else settings.cost.name


@config_app.command("show")
def show_command(
    target: Path = typer.Argument(..., help="A CONFIG.yaml or a run directory.", show_default=False),
    overrides: list[str] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE (repeatable)."),
    as_json: bool = typer.Option(False, "--json", help="Print the resolved configuration as JSON."),
) -> None:
    """Print the resolved settings (every default filled in) with the help of each option."""
    settings = run_command(resolved_settings, target, list(overrides or []))
    if as_json:
        typer.echo(json.dumps(settings.to_dict(), indent=2))
        return
    table = Table(title=f"{target}: resolved settings")
    for column in ("key", "value", "help"):
        table.add_column(column)
    for row in settings_rows(settings):
        table.add_row(row["key"], json.dumps(row["value"]), row["help"])
    table_console().print(table)


@config_app.command("schema")
def schema_command() -> None:
    """Print the configuration tables of the framework's sections and of the task (Markdown, as in
    the documentation's configuration reference)."""
    typer.echo(markdown_table())
    typer.echo()
    typer.echo(task_markdown_table())
