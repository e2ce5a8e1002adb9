"""``cacto simulate``: the learned policy in closed loop (alone, under TO once, or under MPC), with noise."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.table import Table

from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.commands.options import parse_state
from cacto_cli.commands.render import format_value
from cacto_cli.errors import InvalidArgument
from cacto_cli.progress import set_verbose
from cacto_cli.run_dir import RunDir

if TYPE_CHECKING:
    from cacto_cli.simulation.closed_loop import SimulationOptions
    from cacto_cli.simulation.runs import SimulateOutcome

# Steps shown per simulation in the table (every step is in simulate.json and simulate.csv).
TABLE_STEPS = 12


def _simulate(
    run_dir: Path | None,
    onnx: Path | None,
    config: Path | None,
    options: SimulationOptions,
    checkpoint: str,
    x0: list[str],
    region: str | None,
    out: Path | None,
    animate: bool,
) -> SimulateOutcome:
    from cacto_cli.config import load_config
    from cacto_cli.simulation.runs import simulate_from_onnx, simulate_from_run

    if (run_dir is None) == (onnx is None):
        raise InvalidArgument("onnx", "give a run directory or --onnx FILE with --config CONFIG")
    if onnx is not None:
        if config is None:
            raise InvalidArgument("onnx", "needs --config: the configuration the actor was trained with")
        names = tuple(load_config(config).system.state_names) if x0 else ()
        states = [parse_state(text, names) for text in x0] if x0 else None
        return simulate_from_onnx(onnx, config, options, states, region, out, animate)
    assert run_dir is not None
    run = RunDir.open(run_dir)
    names = tuple(run.loaded.system.state_names) if x0 else ()
    states = [parse_state(text, names) for text in x0] if x0 else None
    return simulate_from_run(run, options, checkpoint, states, region, out, animate)


def simulate_tables(outcome: SimulateOutcome) -> list[Table]:
    """A totals table, then for each simulation a table of some of its steps."""
    totals = Table(
        title=f"{outcome.system}: closed loop, mode {outcome.options.mode}, noise {outcome.options.noise:g}"
    )
    for column in ("x0", "total cost", "violating steps", "max violation", "ms/step", "solves (failed)"):
        totals.add_column(column, justify="right")
    tables = [totals]
    for sim in outcome.simulations:
        s = sim.summary()
        totals.add_row(
            "(" + ", ".join(f"{v:g}" for v in s["x0"]) + ")",
            format_value(s["total_cost"]),
            str(s["violating_steps"]),
            f"{s['max_violation']:.3g}",
            f"{1000 * s['mean_step_seconds']:.2f}",
            f"{s['solves']} ({s['failed_solves']})",
        )
    if len(outcome.simulations) == 1:
        (sim,) = outcome.simulations
        steps = Table(title="steps (all of them in simulate.csv)")
        for column in ("step", "t", "x", "u", "running cost", "violation", "ms"):
            steps.add_column(column, justify="right")
        rows = sim.rows(outcome.dt)
        shown = sorted({round(i * (len(rows) - 1) / max(TABLE_STEPS - 1, 1)) for i in range(TABLE_STEPS)})
        for k in shown if rows else []:
            row = rows[k]
            steps.add_row(
                str(row["step"]),
                f"{row['t']:.2f}",
                ", ".join(format_value(v) for v in row["x"]),
                ", ".join(format_value(v) for v in row["u"]),
                format_value(row["running_cost"]),
                f"{row['violation']:.3g}",
                f"{1000 * row['seconds']:.2f}",
            )
        tables.append(steps)
    return tables


@app.command("simulate")
def simulate_command(
    run_dir: Path | None = typer.Argument(None, help="Run directory (from cacto train); or --onnx."),
    onnx: Path | None = typer.Option(None, "--onnx", help="An actor exported by cacto export as ONNX."),
    config: Path | None = typer.Option(
        None, "--config", help="With --onnx: the configuration it was trained with."
    ),
    x0: list[str] = typer.Option(None, "--x0", help="Initial state v1,v2,... (repeatable)."),
    region: str | None = typer.Option(None, "--region", help="Or: every point of this region's grid."),
    mode: str = typer.Option("policy", "--mode", help="policy | to (TO from the policy once) | mpc."),
    steps: int = typer.Option(0, "--steps", help="Steps to simulate (default: the task's horizon)."),
    noise: float = typer.Option(
        0.0, "--noise", help="σ of the Gaussian noise added to each state component per step."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise."),
    horizon: int = typer.Option(
        0, "--horizon", help="mpc: steps of each TO window (default: the rest of the task)."
    ),
    max_iter: int = typer.Option(
        0, "--max-iter", help="to/mpc: iteration cap of each solve (default to.max_iter)."
    ),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="Checkpoint: its updates or 'latest'."),
    animate: bool = typer.Option(False, "--animate", help="Also write simulate.gif."),
    out: Path | None = typer.Option(
        None, "--out", help="Output directory (default RUN_DIR/eval/<checkpoint>/simulate/<mode>/)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the totals and file paths as JSON."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Print what the TO solvers print."),
) -> None:
    """Simulate the learned policy in closed loop, as deployed: alone, under TO, or under MPC.

    x_{k+1} = f(x_k, u_k) + noise. policy: u = π(x, t). to: TO warm-started by the policy's rollout
    once at x0, its controls applied. mpc: at every step TO from the current state warm-started by
    the policy, its first control applied. Prints the cost, the control-limit violations and the time
    per step; writes simulate.json (every step), simulate.csv and, with --animate, simulate.gif.
    """
    from cacto_cli.simulation.closed_loop import SimulationOptions

    set_verbose(verbose)
    options = SimulationOptions(mode, steps, noise, seed, horizon, max_iter)
    outcome = run_command(
        _simulate, run_dir, onnx, config, options, checkpoint, list(x0 or []), region, out, animate
    )
    if as_json:
        typer.echo(json.dumps(outcome.record(steps=False), indent=2))
        return
    console = table_console()
    for table in simulate_tables(outcome):
        console.print(table)
    for note in outcome.notes + [n for sim in outcome.simulations for n in sim.notes]:
        console.print(note, highlight=False)
    for path in outcome.files.values():
        console.print(f"wrote {path}", highlight=False)
