"""``cacto runs prune``: remove the checkpoints of a run directory that retention does not keep."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from cacto_cli.commands._app import app, run_command
from cacto_cli.errors import InvalidArgument
from cacto_cli.learning.retention import plan_retention
from cacto_cli.run_dir import RunDir

runs_app = typer.Typer(help="Manage run directories (checkpoint retention).", no_args_is_help=True)
app.add_typer(runs_app, name="runs")


def prune_run(run_path: Path, keep: int | None, dry_run: bool) -> dict[str, Any]:
    """Remove (or with ``dry_run`` only list) the checkpoints that ``keep`` recent ones leave out;
    ``keep`` defaults to the run's ``training.keep_checkpoints``."""
    if keep is not None and keep < 0:
        raise InvalidArgument("--keep", f"must be >= 0 (0 keeps every checkpoint), got {keep}")
    run = RunDir.open(run_path)
    if keep is None:
        keep = run.settings.training.keep_checkpoints
    run.lock("cacto runs prune")  # a training process of this run would be pruning as well
    try:
        plan = plan_retention(run.path, keep)
        freed = 0
        for _, path in plan.removed:
            freed += path.stat().st_size
            if not dry_run:
                path.unlink()
    finally:
        run.release()
    return {
        "run": str(run.path),
        "keep": keep,
        "dry_run": dry_run,
        "kept": [{"updates": u, "file": str(p), "why": why} for u, p, why in plan.kept],
        "removed": [{"updates": u, "file": str(p)} for u, p in plan.removed],
        "bytes_freed": freed,
    }


@runs_app.command("prune")
def prune_command(
    run_dir: Path = typer.Argument(..., help="The run directory.", show_default=False),
    keep: int | None = typer.Option(
        None,
        "--keep",
        help="Recent checkpoints to keep (0: all; default: the run's training.keep_checkpoints). "
        "The latest and every one an evaluation refers to are always kept.",
        show_default=False,
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Only list what would be removed."),
    as_json: bool = typer.Option(False, "--json", help="Print what was kept and removed as JSON."),
) -> None:
    """Remove the checkpoints of RUN_DIR that retention does not keep (see docs/run-directories.md)."""
    result = run_command(prune_run, run_dir, keep, dry_run)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    verb = "would remove" if dry_run else "removed"
    for entry in result["kept"]:
        typer.echo(f"keep   {Path(entry['file']).name}  ({entry['why']})")
    for entry in result["removed"]:
        typer.echo(f"{'remove' if dry_run else 'removed'} {Path(entry['file']).name}")
    count = len(result["removed"])
    typer.echo(f"{verb} {count} checkpoint{'s' * (count != 1)} ({result['bytes_freed'] / 1e6:.1f} MB)")
