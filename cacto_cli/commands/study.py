"""``cacto study STUDY.yaml``: train, resume, evaluate and summarize many runs (variants × seeds).

See :mod:`cacto_cli.study` for the study file and what each step does.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.table import Table

from cacto_cli.commands._app import app, run_command
from cacto_cli.errors import Terminated
from cacto_cli.progress import set_verbose

if TYPE_CHECKING:
    from cacto_cli.study.runner import StudyOutcome


def study(
    path: Path,
    only: list[str] | None = None,
    workers: int | None = None,
    dry_run: bool = False,
    out: Path | None = None,
    train: bool = True,
) -> StudyOutcome:
    """Read and check the study file, then run it (or, with ``dry_run``, plan it)."""
    # The study package pulls in training and evaluation (torch): load it only when a study runs,
    # not whenever the CLI starts.
    from cacto_cli.study.runner import run_study
    from cacto_cli.study.spec import load_study

    return run_study(load_study(path, out), only, workers, dry_run, train=train)


def _plan_table(outcome: StudyOutcome) -> Table:
    table = Table(title=f"study {outcome.spec.path} → {outcome.spec.out}")
    for column in ("variant", "seed", "run directory", "training"):
        table.add_column(column)
    for planned in outcome.plans:
        table.add_row(planned.variant, str(planned.seed), str(planned.path), outcome.action_of(planned))
    return table


def _summary_table(outcome: StudyOutcome) -> Table:
    from cacto_cli.study.summary import MARKDOWN_COLUMNS, markdown_rows

    table = Table(title=f"{outcome.spec.evaluation.region} region, medians over seeds")
    for column in MARKDOWN_COLUMNS:
        table.add_column(column, justify="left" if column == "variant" else "right")
    for cells in markdown_rows(outcome.variants):
        table.add_row(*cells)
    return table


@app.command("study")
def study_command(
    path: Path = typer.Argument(..., help="The study file (YAML).", metavar="STUDY.yaml", show_default=False),
    only: list[str] = typer.Option(
        None,
        "--only",
        help="Train only this variant's runs (repeatable); the summary covers every finished run.",
    ),
    workers: int | None = typer.Option(
        None, "--workers", help="TO worker processes of each run (default: its executor.workers)."
    ),
    dry_run: bool = typer.Option(
        False, "--dry-run", help="List what would be trained and evaluated; run nothing."
    ),
    no_train: bool = typer.Option(
        False,
        "--no-train",
        help="Train nothing (an unfinished run stays as it is): evaluate and summarize the finished runs.",
    ),
    out: Path | None = typer.Option(None, "--out", help="Study directory (default: the file's out)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary (or the plan) as JSON."),
    verbose: bool = typer.Option(
        False, "--verbose", "-v", help="Print what the TO solvers print (otherwise counted per phase)."
    ),
) -> None:
    """Run a study: every (variant, seed) run of a base configuration, trained and evaluated.

    Finished runs are skipped, interrupted ones resumed from their latest checkpoint, and grid results
    come from each run's cache, so a rerun after Ctrl-C only does what is left. Writes compare.csv,
    compare.png (median and quartiles over seeds against TO episodes), summary.md and summary.json
    into the study directory, their paths relative to it (--json prints them as given).
    """
    set_verbose(verbose)
    again = f"cacto study {path}" + (f" --out {out}" if out is not None else "")
    try:
        outcome = run_command(study, path, list(only or []), workers, dry_run, out, not no_train)
    except KeyboardInterrupt as exc:  # outside training (an evaluation): what was solved is cached
        typer.echo(f"study stopped; continue with: {again}", err=True)
        raise typer.Exit(143 if isinstance(exc, Terminated) else 130) from None
    console = Console(width=max(170, Console().width))
    if outcome.stopped_by_signal is not None:
        typer.echo(
            f"study stopped while training {outcome.stopped_in} (its checkpoint is written); "
            f"continue with: {again}",
            err=True,
        )
        raise typer.Exit(130 if outcome.stopped_by_signal == signal.SIGINT else 143)
    if as_json:
        typer.echo(json.dumps(outcome.record(), indent=2))
        return
    if dry_run:
        console.print(_plan_table(outcome))
        console.print(
            "evaluation of every finished run: grid on the final checkpoint, learning curve over "
            f"checkpoints {outcome.spec.evaluation.checkpoints.describe()} (cached results reused)",
            highlight=False,
        )
        return
    console.print(_summary_table(outcome))
    trained = len(outcome.trained)
    console.print(
        f"trained {trained} run{'s' * (trained != 1)}, solved {outcome.solved_grids} grids; wrote "
        + ", ".join(str(p) for p in outcome.files.values()),
        highlight=False,
    )
