"""``cacto evaluate``: a checkpoint's policy from a few initial states: rollout, TO from it, naive TO."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.table import Table

from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.commands.options import RUN_SET_HELP, parse_state
from cacto_cli.commands.render import format_value, overrides_line
from cacto_cli.progress import set_verbose
from cacto_cli.run_dir import RunDir

if TYPE_CHECKING:
    from cacto_cli.evaluation.model import EvaluateOutcome


def _evaluate(
    run_dir: Path,
    checkpoint: str,
    x0: list[str],
    workers: int | None,
    out: Path | None,
    overrides: list[str] | None = None,
) -> EvaluateOutcome:
    """Open the run, parse ``--x0`` against its states and evaluate (torch loads only here)."""
    from cacto_cli.evaluation.evaluate import evaluate_run

    run = RunDir.open(run_dir)
    run.use_overrides(list(overrides or []))
    names = tuple(run.loaded.system.state_names) if x0 else ()
    states = [parse_state(text, names) for text in x0] if x0 else None
    return evaluate_run(run, checkpoint, states, workers, out)


def evaluate_table(outcome: EvaluateOutcome) -> Table:
    """Rich table: one row per initial state."""
    checkpoint = outcome.checkpoint
    table = Table(
        title=f"{outcome.system}: checkpoint {checkpoint.name} "
        f"({checkpoint.updates} updates, {checkpoint.to_episodes} TO episodes)"
    )
    for column in ("x0", "rollout cost", "TO from policy", "TO from naive", "policy − naive", "outcome"):
        table.add_column(column, justify="right")
    for row in outcome.rows():
        policy, naive = row["to_policy_cost"], row["to_naive_cost"]
        diff = None if policy is None or naive is None else policy - naive
        table.add_row(
            "(" + ", ".join(f"{v:g}" for v in row["x0"]) + ")",
            format_value(row["rollout_cost"]),
            format_value(policy) if policy is not None else f"failed ({row['to_policy_status']})",
            format_value(naive) if naive is not None else f"failed ({row['to_naive_status']})",
            format_value(diff),
            row["outcome"],
        )
    return table


@app.command("evaluate")
def evaluate_command(
    run_dir: Path = typer.Argument(..., help="Run directory (from cacto train)."),
    checkpoint: str = typer.Option(
        "latest", "--checkpoint", help="Checkpoint: its number of updates or 'latest'."
    ),
    x0: list[str] = typer.Option(
        None,
        "--x0",
        help="Initial state v1,v2,... (repeatable; default: the system's evaluation states).",
    ),
    workers: int | None = typer.Option(
        None, "--workers", help="TO worker processes (default: executor.workers)."
    ),
    overrides: list[str] = typer.Option(None, "--set", help=RUN_SET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the results and file paths as JSON."),
    out: Path | None = typer.Option(
        None, "--out", help="Output directory (default RUN_DIR/eval/<checkpoint>/evaluate/)."
    ),
    verbose: bool = typer.Option(
        False, "--verbose", "-v", help="Print what the TO solvers print (otherwise counted per phase)."
    ),
) -> None:
    """Evaluate a checkpoint's policy: rollout cost, TO from the rollout, TO from the naive guess.

    From each initial state (t = 0, full horizon): the cost of the pure policy rollout (running costs
    plus terminal cost), of TO warm-started by it, and of TO from the naive warm start.

    Writes evaluate.csv, evaluate.json and trajectories.png (over the cost landscape with the obstacles);
    for a 1-D system also value.png (critic V vs the TO cost-to-go), value_gradient.png (critic ∂V/∂x vs
    the DDP V_x(0)), policy.png (π(x, 0)) and toy.csv over a fine x grid.

    --set to.KEY=VALUE solves with other TO settings than the run's (a time or iteration limit, a
    tolerance, the solver; nothing the networks learned from): evaluate.json names them under
    to_overrides and the default folder becomes evaluate_to.KEY=VALUE/.
    """
    set_verbose(verbose)
    outcome = run_command(_evaluate, run_dir, checkpoint, list(x0 or []), workers, out, list(overrides or []))
    if as_json:
        typer.echo(json.dumps(outcome.record(), indent=2))
        return
    console = table_console()
    console.print(evaluate_table(outcome))
    note = overrides_line(outcome.to_overrides)
    if note is not None:
        console.print(note, highlight=False)
    console.print(f"wrote {len(outcome.files)} files to {outcome.out_dir}", highlight=False)
