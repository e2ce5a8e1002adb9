"""``cacto solve``: one TO problem from x0 with the naive warm start; cost, status, time, V_x(0)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from cacto_cli.commands._app import app, err_console, run_command
from cacto_cli.commands.options import parse_state
from cacto_cli.config import load_config
from cacto_cli.errors import InvalidArgument, UserInputError
from cacto_cli.to.single import solve_one


def check_plot_format(plot: str | Path) -> None:
    """Refuse a figure file name whose suffix matplotlib cannot write (``InvalidArgument`` ``plot``)."""
    from matplotlib.backend_bases import FigureCanvasBase

    supported = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(plot).suffix.lower().lstrip(".")
    if suffix and suffix not in supported:
        formats = ", ".join(sorted(supported))
        raise InvalidArgument(
            "plot", f"cannot write a .{suffix} figure; supported formats: {formats}", item=str(plot)
        )


def solve_from_config(
    config: str | Path,
    x0: str | Any,
    t0: float = 0.0,
    overrides: list[str] | None = None,
    plot: str | Path | None = None,
) -> dict[str, Any]:
    """Solve one OCP of the configuration from x0 at time t0 with the naive warm start.

    The solve runs in a worker process, so ``to.max_seconds`` holds whatever the solver does.
    """
    if plot is not None:
        check_plot_format(plot)  # before the solve, not after it
    loaded = load_config(config, overrides)
    system = loaded.system
    x_init = parse_state(x0, system.state_names)
    result, record = solve_one(loaded, x_init, float(t0))
    out: dict[str, Any] = {"config": str(config), **record, "plot": None}
    if plot is not None:
        from cacto_cli.evaluation.figures import plot_trajectory

        title = f"{system.name}: cost {result.total_cost:.4g} ({result.status})"
        try:
            out["plot"] = str(plot_trajectory(loaded, result.states, plot, title))
        except OSError as exc:
            raise UserInputError(f"--plot {plot}: cannot write ({exc.strerror or exc})") from None
    return out


def _vector(values: list[float] | None) -> str:
    return "n/a" if values is None else "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


@app.command("solve")
def solve_command(
    config: Path = typer.Argument(..., help="Configuration YAML (system, cost, to: settings)."),
    x0: str = typer.Option(..., "--x0", help="Initial state as comma-separated numbers, e.g. 10,0,0,0."),
    t0: float = typer.Option(0.0, "--t0", help="Initial time in seconds (on the dt grid); H = T - t0/dt."),
    overrides: list[str] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE (repeatable)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result (with the trajectory) as JSON."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw the trajectory on the cost landscape (PNG)."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Print what the solver printed."),
) -> None:
    """Solve one trajectory optimization problem from X0 with the naive warm start.

    Prints the optimal cost, the solver status, iterations, solve time and the value gradient V_x(0)
    from the DDP backward pass.
    """
    out = run_command(solve_from_config, config, x0, t0, list(overrides or []), plot)
    if as_json:
        typer.echo(json.dumps(out, indent=2))
    else:
        cost = "n/a" if out["total_cost"] is None else f"{out['total_cost']:.8g}"
        lines = [
            f"system      {out['system']} / {out['cost']}  (H = {out['horizon']}, solver {out['solver']})",
            f"total cost  {cost}",
            f"status      {out['status']}",
            f"iterations  {out['iterations']}",
            f"time        {out['solve_time_s']:.3f} s (+ {out['build_time_s']:.3f} s building the solver)",
            f"V_x(0)      {_vector(out['value_gradient_0'])}",
        ]
        if out["plot"]:
            lines.append(f"plot        {out['plot']}")
        typer.echo("\n".join(lines))
    if out["diagnosis"]:
        err_console.print(f"warning: non-finite values: {out['diagnosis']}", markup=False)
    if out["solver_output"].strip():
        if verbose:
            err_console.print(out["solver_output"].rstrip(), markup=False, highlight=False)
        else:
            err_console.print("note: the solver printed warnings; rerun with --verbose to see them")
    if not out["success"]:
        why = f"{out['status']}: {out['message']}" if out["message"] else out["status"]
        err_console.print(
            f"warning: TO did not converge ({why}); the cost is of the last iterate", markup=False
        )
