"""``cacto configs``: the configurations shipped in the package, listed or copied out to edit."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.shipped_configs import FOLDER, copy_shipped, list_shipped

configs_app = typer.Typer(
    help=(
        "The configurations shipped with cacto: list them, or copy one to edit. A CONFIG argument "
        f"that names one (NAME or {FOLDER}/NAME.yaml) and does not exist here reads the shipped file."
    ),
    invoke_without_command=True,
)
app.add_typer(configs_app, name="configs")


@configs_app.callback()
def list_command(
    ctx: typer.Context,
    as_json: bool = typer.Option(False, "--json", help="Print the list as JSON."),
) -> None:
    """List the shipped configurations: name, system and what the file says it is."""
    if ctx.invoked_subcommand is not None:
        return
    configs = run_command(list_shipped)
    rows = [{"name": c.name, "system": c.system, "description": c.description} for c in configs]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title=f"shipped configs (cacto configs copy NAME writes {FOLDER}/NAME.yaml)")
    for column in ("name", "system", "description"):
        table.add_column(column, overflow="fold")
    for row in rows:
        table.add_row(row["name"], row["system"], row["description"])
    table_console().print(table)


@configs_app.command("copy")
def copy_command(
    name: str = typer.Argument(..., help="The shipped config (see `cacto configs`).", show_default=False),
    to: Path = typer.Option(Path("."), "--to", help=f"Write DIR/{FOLDER}/NAME.yaml (default: here)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Write a shipped configuration to plugins/NAME.yaml, to edit and train from."""
    target = run_command(copy_shipped, name, to, force)
    typer.echo(f"wrote {target}")
