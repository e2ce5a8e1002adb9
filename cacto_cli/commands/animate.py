"""``cacto animate``: a checkpoint's policy and the TO solution from it, animated side by side."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cacto_cli.commands._app import app, plain_console, run_command
from cacto_cli.commands.options import parse_state
from cacto_cli.progress import set_verbose
from cacto_cli.run_dir import RunDir

if TYPE_CHECKING:
    from cacto_cli.visuals.rollouts import AnimateOutcome


def _animate(
    run_dir: Path,
    checkpoint: str,
    x0: list[str],
    region: str | None,
    count: int,
    out: Path | None,
    fps: float,
    frames: int,
    fmt: str,
    workers: int | None,
) -> AnimateOutcome:
    from cacto_cli.visuals.rollouts import animate_run

    run = RunDir.open(run_dir)
    names = tuple(run.loaded.system.state_names) if x0 else ()
    states = [parse_state(text, names) for text in x0] if x0 else None
    return animate_run(run, checkpoint, states, region, count, out, fps, frames, fmt, workers)


@app.command("animate")
def animate_command(
    run_dir: Path = typer.Argument(..., help="Run directory (from cacto train)."),
    x0: list[str] = typer.Option(None, "--x0", help="Initial state v1,v2,... (repeatable)."),
    region: str | None = typer.Option(None, "--region", help="Or: initial states spread over this region."),
    count: int = typer.Option(4, "--count", help="With --region: how many of its grid points."),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="Checkpoint: its updates or 'latest'."),
    fmt: str = typer.Option(
        "auto",
        "--format",
        help="gif (and mp4 where ffmpeg exists), html (3-D), auto: html for spatial robots.",
    ),
    fps: float = typer.Option(20.0, "--fps", help="Frames per second of the GIF/MP4."),
    frames: int = typer.Option(
        80, "--frames", help="At most this many frames (time steps are skipped evenly)."
    ),
    workers: int | None = typer.Option(
        None, "--workers", help="TO worker processes (default: executor.workers)."
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Output directory (default RUN_DIR/eval/<checkpoint>/animate/)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the results and file paths as JSON."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Print what the TO solvers print."),
) -> None:
    """Animate the policy's rollout and TO warm-started by it, side by side.

    The system is drawn from its state (the plugin's drawing hook, else its end effector) over the
    cost's obstacles and goal, with the time and the running cost so far. Writes animation.gif (and
    animation.mp4 where ffmpeg exists) or, for a robot that leaves the plane, a self-contained 3-D
    animation.html; and animate.json.
    """
    set_verbose(verbose)
    outcome = run_command(
        _animate, run_dir, checkpoint, list(x0 or []), region, count, out, fps, frames, fmt, workers
    )
    if as_json:
        typer.echo(json.dumps(outcome.record(), indent=2))
        return
    console = plain_console()
    for i, state in enumerate(outcome.initial_states):
        rollout, solved = outcome.rollout_costs[i], outcome.to_costs[i]
        to_text = f"{solved:.4g}" if solved is not None else f"failed ({outcome.to_status[i]})"
        rollout_text = f"{rollout:.4g}" if rollout is not None else "diverged"
        start = "(" + ", ".join(f"{v:g}" for v in state) + ")"
        console.print(f"x0 {start}: policy rollout cost {rollout_text}, TO from it {to_text}")
    for note in outcome.notes:
        console.print(note)
    for path in outcome.files.values():
        console.print(f"wrote {path}")
