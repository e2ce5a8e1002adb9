"""``cacto systems [NAME]``: every registered system and cost with its provider and status, or one
of them in detail (options with defaults, state and control names, regions, time grid)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import typer
from rich.table import Table

from cacto_cli import plugin_options
from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.contracts import SystemPlugin
from cacto_cli.errors import UserInputError
from cacto_cli.plugins import Registered, Registry, get_registry, suggest

SWITCHES = "CACTO_DISABLE_PLUGIN_AUTOLOAD or CACTO_DISABLE_PLUGINS"
COLUMNS = ("name", "kind", "status", "dimensions", "module", "distribution")


def _checked(registry: Registry, entry: Registered, check: bool) -> tuple[Any, str]:
    """The system built with its defaults when it is checked (third-party always, built-ins on
    --check), and the status; a failure is the status ``broken: REASON``."""
    status = entry.status
    if entry.kind != "system" or status != "ok" or not (check or not entry.provider.builtin):
        return None, status
    try:
        return registry.check_system(entry.name), status
    except UserInputError as exc:
        return None, f"broken: {exc}"


def _dimensions(entry: Registered, system: Any) -> str:
    if entry.kind == "cost":
        return f"{len(entry.plugin.defaults())} options" if entry.plugin is not None else "-"
    if system is not None:
        return f"n={system.n} m={system.m} dt={system.dt:g} T={system.horizon}"
    plugin = entry.plugin
    if plugin is None:
        return "-"
    parts = []
    if plugin.state_names and plugin.control_names:  # type: ignore[union-attr]
        parts.append(f"n={len(plugin.state_names)} m={len(plugin.control_names)}")  # type: ignore[union-attr]
    # The task it suggests (a first-contract system: its own options of those names).
    suggested = {**plugin.defaults(), **getattr(plugin, "task_defaults", {})}
    if isinstance(suggested.get("dt"), (int, float)):
        parts.append(f"dt={suggested['dt']:g}")
    if isinstance(suggested.get("horizon"), int):
        parts.append(f"T={suggested['horizon']}")
    return " ".join(parts) or "-"


def list_plugins(registry: Registry | None = None, check: bool = False) -> list[dict[str, str]]:
    """One row per system, cost and broken plugin module: name, kind, status, dimensions, provider.

    Third-party systems are built with their defaults and checked against the contract (a failure
    is their status); the built-ins only with ``check`` (the test suite checks them).
    """
    registry = registry or get_registry()
    rows = []
    for entry in [*registry.systems.values(), *registry.costs.values(), *registry.refused]:
        system, status = _checked(registry, entry, check)
        rows.append(_row(entry.name, entry.kind, status, _dimensions(entry, system), entry))
    for broken in registry.broken:
        provider = broken.provider
        rows.append({
            "name": provider.label, "kind": "plugin", "status": f"broken: {broken.reason}", "dimensions": "-",
            "description": "", "module": provider.module,
            "distribution": f"{provider.distribution} {provider.version}",
        })  # fmt: skip
    for name in registry.skipped:
        rows.append({
            "name": name, "kind": "plugin", "status": f"not loaded ({SWITCHES})",
            "dimensions": "-", "description": "", "module": "-", "distribution": "-",
        })  # fmt: skip
    return rows


def _row(name: str, kind: str, status: str, dims: str, entry: Registered) -> dict[str, str]:
    return {
        "name": name,
        "kind": kind,
        "status": status,
        "dimensions": dims,
        "description": entry.description,
        "module": entry.module,
        "distribution": f"{entry.distribution} {entry.version}",
    }


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _options(plugin: Any) -> dict[str, dict[str, Any]]:
    """Each option: its default and, for options typed by a schema, its type, rule and help."""
    schema = plugin.schema
    if schema is None:
        return {key: {"default": _plain(value)} for key, value in plugin.defaults().items()}
    return {
        spec.name: {"default": spec.default, "type": spec.type, "rule": spec.rule, "help": spec.help}
        for spec in plugin_options.describe(schema)
    }


def describe_plugin(name: str, registry: Registry | None = None) -> dict[str, Any]:
    """One system or cost in detail: provider, options with defaults and, for a system built with
    them, its state and control names, angle states, time grid, sampling box, limits and regions."""
    registry = registry or get_registry()
    kinds = [k for k, table in (("system", registry.systems), ("cost", registry.costs)) if name in table]
    if not kinds:
        candidates = [*registry.systems, *registry.costs]
        raise UserInputError(f"unknown system or cost {name!r}{suggest(name, candidates)}")
    kind = kinds[0]
    entry = registry.entry(kind, name)
    plugin = entry.plugin
    assert plugin is not None
    out: dict[str, Any] = {
        "name": name,
        "kind": kind,
        "description": plugin.description,
        "provider": str(entry.provider),
        "options": _options(plugin),
    }
    if kind == "system":
        assert isinstance(plugin, SystemPlugin)
        system = registry.check_system(name)
        out.update(
            state_names=list(system.state_names),
            control_names=list(system.control_names),
            angle_states=list(system.angle_states),
            task_defaults={
                "dt": system.dt,
                **{k: v for k, v in plugin.task_defaults.items() if k in ("integrator", "substeps")},
                "horizon": system.horizon,
                "sampling_low": _plain(system.sampling_low),
                "sampling_high": _plain(system.sampling_high),
                "state_scale": _plain(system.state_scale),
                "control_max": _plain(system.control_max),
                "evaluation_states": 0 if system.evaluation_states is None else len(system.evaluation_states),
            },
            regions={
                r.name: {
                    "axes": list(r.axes),
                    "low": list(r.low),
                    "high": list(r.high),
                    "mesh": r.mesh,
                    "fixed": dict(r.fixed),
                    "sampled": {k: list(v) for k, v in r.sampled.items()},
                }
                for r in system.regions.values()
            },
        )
    return out


def _print_detail(detail: dict[str, Any]) -> None:
    console = table_console()
    console.print(f"{detail['name']} ({detail['kind']}): {detail['description']}")
    console.print(f"provided by {detail['provider']}")
    table = Table(title="options (section `" + detail["kind"] + ":`)")
    for column in ("option", "default", "type", "allowed", "meaning"):
        table.add_column(column, overflow="fold")
    for key, spec in detail["options"].items():
        table.add_row(
            key, json.dumps(spec["default"]), spec.get("type", ""), spec.get("rule", ""), spec.get("help", "")
        )
    console.print(table)
    if detail["kind"] != "system":
        return
    console.print(f"state:   {', '.join(detail['state_names'])}")
    console.print(f"control: {', '.join(detail['control_names'])}")
    if detail["angle_states"]:
        console.print(f"angles:  {', '.join(detail['angle_states'])}")
    task = Table(title="task defaults (built with the default options)")
    task.add_column("field")
    task.add_column("value")
    for key, value in detail["task_defaults"].items():
        task.add_row(key, json.dumps(value))
    console.print(task)
    regions = Table(title="regions (cacto grid-eval --region NAME)")
    for column in ("region", "axes", "low", "high", "mesh", "fixed / sampled"):
        regions.add_column(column)
    for region, spec in detail["regions"].items():
        rest = json.dumps({**spec["fixed"], **spec["sampled"]}) if spec["fixed"] or spec["sampled"] else ""
        regions.add_row(region, ", ".join(spec["axes"]), json.dumps(spec["low"]), json.dumps(spec["high"]),
                        f"{spec['mesh']:g}", rest)  # fmt: skip
    console.print(regions)


@app.command("systems")
def systems_command(
    name: str = typer.Argument(None, help="Show this system or cost in detail."),
    as_json: bool = typer.Option(False, "--json", help="Print as JSON."),
    check: bool = typer.Option(False, "--check", help="Also build and check the built-in systems."),
) -> None:
    """List every registered system and cost with its status and the plugin providing it.

    Third-party plugins are found through the entry-point group "cacto" and checked when listed;
    a plugin that fails is listed as broken with the reason and leaves every other plugin usable.
    Set CACTO_DISABLE_PLUGIN_AUTOLOAD=1 to load only the built-ins, CACTO_DISABLE_PLUGINS=a,b to
    leave out the entry points a and b.
    """
    if name is not None:
        detail = run_command(describe_plugin, name)
        if as_json:
            typer.echo(json.dumps(detail, indent=2))
        else:
            _print_detail(detail)
        return
    rows = run_command(list_plugins, None, check)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="cacto systems and costs")
    for column in COLUMNS:
        table.add_column(column, overflow="fold")
    for row in rows:
        table.add_row(*(row[c] for c in COLUMNS))
    table_console().print(table)
