"""``cacto systems``: list every registered system and cost with the plugin that provides it."""

from __future__ import annotations

import json

import typer
from rich.table import Table

from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.plugins import Registered, Registry, get_registry


def list_plugins(registry: Registry | None = None) -> list[dict[str, str]]:
    """One row per system and cost: name, kind, dimensions, module, distribution and version."""
    registry = registry or get_registry()
    rows = []
    for name, entry in registry.systems.items():
        system = entry.default_system
        if system is None:
            dims = f"unavailable: {entry.unavailable}"
        else:
            dims = f"n={system.n} m={system.m} dt={system.dt:g} T={system.horizon}"
        rows.append(_row(name, "system", dims, entry))
    for name, entry in registry.costs.items():
        rows.append(_row(name, "cost", f"{len(entry.plugin.options)} options", entry))
    return rows


def _row(name: str, kind: str, dims: str, entry: Registered) -> dict[str, str]:
    return {
        "name": name,
        "kind": kind,
        "dimensions": dims,
        "description": entry.plugin.description,
        "module": entry.module,
        "distribution": f"{entry.distribution} {entry.version}",
    }


@app.command("systems")
def systems_command(
    as_json: bool = typer.Option(False, "--json", help="Print the list as JSON."),
) -> None:
    """List every registered system and cost with the plugin module and distribution providing it.

    Third-party plugins are found through the entry-point group "cacto";
    set CACTO_DISABLE_PLUGIN_AUTOLOAD=1 to load only the built-ins.
    """
    rows = run_command(list_plugins)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="cacto systems and costs")
    for column in ("name", "kind", "dimensions", "module", "distribution"):
        table.add_column(column)
    for row in rows:
        table.add_row(*(row[c] for c in ("name", "kind", "dimensions", "module", "distribution")))
    table_console().print(table)
