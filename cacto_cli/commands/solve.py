"""``cacto solve``: one TO problem from x0 with the naive warm start; cost, status, time, V_x(0)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import typer

from cacto_cli.app import app, err_console, run_command
from cacto_cli.config import LoadedConfig, load_config
from cacto_cli.errors import UserInputError
from cacto_cli.to.runner import OCPTask, TOPool


def parse_state(text: str | Any, names: tuple[str, ...], option: str = "--x0") -> np.ndarray:
    """'v1,v2,…' (or a sequence of numbers) -> a finite state vector of len(names)."""
    parts = [p.strip() for p in text.split(",")] if isinstance(text, str) else list(text)
    if isinstance(text, str) and parts == [""]:
        parts = []
    if len(parts) != len(names):
        raise UserInputError(
            f"{option}: expected {len(names)} comma-separated numbers ({', '.join(names)}), got {len(parts)}"
        )
    values = []
    for name, part in zip(names, parts, strict=True):
        try:
            value = float(part)
        except (TypeError, ValueError):
            raise UserInputError(f"{option}: {name} = {part!r} is not a number") from None
        if not math.isfinite(value):
            raise UserInputError(f"{option}: {name} must be finite, got {part!r}")
        values.append(value)
    return np.array(values)


def horizon_from_t0(loaded: LoadedConfig, t0: float, option: str = "--t0") -> int:
    """H = T − t0/dt, for t0 on the dt grid in [0, (T−1)·dt]."""
    system = loaded.system
    last = (system.horizon - 1) * system.dt
    if not math.isfinite(t0) or t0 < -1e-9 or t0 > last + 1e-9:
        raise UserInputError(f"{option}: must lie in [0, {last:g}] seconds ((T-1)·dt), got {t0:g}")
    steps = t0 / system.dt
    if abs(steps - round(steps)) > 1e-6:
        raise UserInputError(
            f"{option}: {t0:g} s is not on the time grid (a multiple of dt = {system.dt:g} s)"
        )
    return system.horizon - round(steps)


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
    loaded = load_config(config, overrides)
    system = loaded.system
    x_init = parse_state(x0, system.state_names)
    horizon = horizon_from_t0(loaded, float(t0))
    with TOPool(loaded.data, 1, progress="off") as pool:
        (result,) = pool.solve_all([OCPTask(x_init, horizon)], value_gradients=True, label="solve")
    v_x = result.value_gradient
    out: dict[str, Any] = {
        "config": str(config),
        "system": system.name,
        "cost": loaded.cost.name,
        "solver": loaded.data["to"]["solver"],
        "x0": x_init.tolist(),
        "t0": float(t0),
        "horizon": horizon,
        "total_cost": result.total_cost if math.isfinite(result.total_cost) else None,
        "success": result.success,
        "status": result.status,
        "iterations": result.iterations,
        "solve_time_s": result.wall_time,
        "build_time_s": result.build_time,
        "value_gradient_0": None if v_x is None else v_x[0].tolist(),
        "message": result.message,
        "diagnosis": result.diagnosis,
        "solver_output": result.solver_output,
        "state_names": list(system.state_names),
        "control_names": list(system.control_names),
        "states": result.states.tolist(),
        "controls": result.controls.tolist(),
        "node_costs": [c if math.isfinite(c) else None for c in result.node_costs.tolist()],
        "plot": None,
    }
    if plot is not None:
        from cacto_cli.evaluation.plots import plot_trajectory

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
