"""``cacto solve``: one TO problem from x0 with the naive warm start (or a problem of a run's TO log,
with the warm start it had); cost, status in words, time, V_x(0)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from cacto_cli.commands._app import app, err_console, run_command
from cacto_cli.commands.options import parse_state
from cacto_cli.config import LoadedConfig, load_config
from cacto_cli.errors import InvalidArgument, UserInputError
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import AUTO
from cacto_cli.to.single import solve_one
from cacto_cli.to.statuses import describe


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


def run_problem(run: RunDir, overrides: list[str]) -> LoadedConfig:
    """A run directory's system and cost, with the ``--set`` an evaluation accepts (``executor.*``
    and the ``to`` keys that change how a problem is solved, not which: RunDir.use_overrides)."""
    run.use_overrides(overrides)
    return run.loaded


def _loaded(config: str | Path, overrides: list[str]) -> LoadedConfig:
    if RunDir.is_run_dir(config):
        return run_problem(RunDir.open(config), overrides)
    return load_config(config, overrides)


def solve_from_config(
    config: str | Path,
    x0: str | Any,
    t0: float = 0.0,
    overrides: list[str] | None = None,
    plot: str | Path | None = None,
) -> dict[str, Any]:
    """Solve one OCP of the configuration (or a run directory's) from x0 at time t0 with the naive
    warm start.

    The solve runs in a worker process, so ``to.max_seconds`` holds whatever the solver does.
    """
    if plot is not None:
        check_plot_format(plot)  # before the solve, not after it
    loaded = _loaded(config, list(overrides or []))
    x_init = parse_state(x0, loaded.system.state_names)
    result, record = solve_one(loaded, x_init, float(t0))
    return _finish(loaded, str(config), result, record, plot)


def solve_from_log(
    spec: str,
    overrides: list[str] | None = None,
    plot: str | Path | None = None,
    naive: bool = False,
) -> dict[str, Any]:
    """Solve again the problem of line ``LINE`` of a run's TO log (``spec``: ``LOG:LINE``): its
    initial state and start step, the run's configuration, and its warm start (the actor of the
    checkpoint the phase rolled out, when that checkpoint is still there; else the naive one).
    ``naive``: from the naive warm start, as a fallback's second attempt was."""
    from cacto_cli.learning.to_log import read_entry

    if plot is not None:
        check_plot_format(plot)
    path, number, entry = read_entry(spec)
    folder = path.parent
    if not RunDir.is_run_dir(folder):
        raise UserInputError(f"--from-log {spec}: {folder} is not a run directory (no config.yaml)")
    run = RunDir.open(folder)
    loaded = run_problem(run, [*phase_limit_overrides(run, entry, overrides or []), *(overrides or [])])
    system = loaded.system
    x_init = parse_state(",".join(repr(float(v)) for v in entry["x0"]), system.state_names)
    if entry["horizon"] + entry["t0_step"] != system.horizon:
        raise UserInputError(
            f"--from-log {spec}: line {number} has t0_step + horizon = "
            f"{entry['t0_step'] + entry['horizon']}, the run's horizon is {system.horizon}"
        )
    warm, note = (None, "") if naive else _logged_warm_start(run, loaded, entry, x_init)
    t0 = entry["t0_step"] * system.dt
    result, record = solve_one(loaded, x_init, t0, warm)
    out = _finish(loaded, str(run.path), result, record, plot)
    # The attempt solved again is the logged warm start's: for a fallback, the first attempt.
    first = bool(entry.get("fallback")) and warm is not None
    out["from_log"] = {
        "file": str(path),
        "line": number,
        "phase": entry.get("phase"),
        "episode": entry.get("episode"),
        "warm_start": "naive" if warm is None else entry["warm_start"],
        "status": entry.get("first_status") if first else entry["status"],
        "cost": entry.get("first_cost") if first else entry.get("cost"),
        "note": note,
    }
    return out


def phase_limit_overrides(run: RunDir, entry: dict[str, Any], overrides: list[str]) -> list[str]:
    """``--set`` of the limits the logged phase ran with, for the run's ``auto`` limits that the
    command's own ``--set`` leaves alone (a measured limit changes from phase to phase)."""
    given = {text.split("=", 1)[0].strip() for text in overrides}
    to = run.built.settings.to
    limits = []
    for key, value in (("max_iter", to.max_iter), ("max_seconds", to.max_seconds)):
        logged = entry.get(key)
        if value == AUTO and f"to.{key}" not in given and isinstance(logged, (int, float)):
            limits.append(f"to.{key}={logged}")
    return limits


def _logged_warm_start(
    run: RunDir, loaded: LoadedConfig, entry: dict[str, Any], x_init: Any
) -> tuple[tuple[Any, Any] | None, str]:
    """The warm start a logged problem had (None: naive) and a note when it cannot be rebuilt."""
    checkpoint = entry.get("checkpoint")
    if entry["warm_start"] == "naive":
        return None, ""
    if entry["warm_start"] != "policy" or not isinstance(checkpoint, int):
        return None, f"warm start {entry['warm_start']!r} cannot be rebuilt; solved from the naive one"
    path = run.checkpoint_path(checkpoint)
    if not path.is_file():
        return None, (
            f"checkpoint {path.name} (the policy of that phase) is gone, e.g. pruned by "
            "training.keep_checkpoints; solved from the naive warm start"
        )
    import numpy as np

    from cacto_cli.learning.rollout import policy_rollout
    from cacto_cli.problem import OptimalControlProblem

    policy = run.load_policy(path)
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    ((states, controls),) = policy_rollout(
        policy.actor,
        problem,
        np.asarray(x_init, dtype=float).reshape(1, -1),
        np.array([entry["t0_step"]]),
        np.array([entry["horizon"]]),
    )
    return (states, controls), ""


def _finish(
    loaded: LoadedConfig, config: str, result: Any, record: dict[str, Any], plot: str | Path | None
) -> dict[str, Any]:
    """The command's record: the solve's, the status in words, the figure when asked for."""
    system = loaded.system
    out: dict[str, Any] = {
        "config": config,
        **record,
        "status_text": describe(record["status"]),
        "plot": None,
    }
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


def solve_problem(
    config: Path | None,
    x0: str | None,
    t0: float | None,
    from_log: str | None,
    overrides: list[str],
    plot: Path | None,
    naive: bool = False,
) -> dict[str, Any]:
    """``cacto solve``'s arguments checked, then :func:`solve_from_config` or :func:`solve_from_log`."""
    if naive and from_log is None:
        raise UserInputError(
            "--naive goes with --from-log (a solve from --x0 starts from the naive warm start)"
        )
    if from_log is not None:
        if config is not None or x0 is not None or t0 is not None:
            raise UserInputError(
                "--from-log takes the run, x0 and t0 from the log's line; drop CONFIG, --x0 and --t0"
            )
        return solve_from_log(from_log, overrides, plot, naive)
    if config is None or x0 is None:
        raise UserInputError(
            "missing CONFIG (a YAML file or a run directory) and --x0, or --from-log LOG:LINE"
        )
    return solve_from_config(config, x0, 0.0 if t0 is None else t0, overrides, plot)


@app.command("solve")
def solve_command(
    config: Path | None = typer.Argument(
        None, help="Configuration YAML or run directory (omit with --from-log).", show_default=False
    ),
    x0: str | None = typer.Option(
        None, "--x0", help="Initial state as comma-separated numbers, e.g. 10,0,0,0.", show_default=False
    ),
    t0: float | None = typer.Option(
        None, "--t0", help="Initial time in seconds (on the dt grid); H = T - t0/dt (default 0)."
    ),
    from_log: str | None = typer.Option(
        None,
        "--from-log",
        help="Solve again line LINE of a run's TO log: RUN/to_problems.jsonl:LINE.",
        show_default=False,
    ),
    naive: bool = typer.Option(
        False, "--naive", help="With --from-log: from the naive warm start, as the fallback was solved."
    ),
    overrides: list[str] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE (repeatable)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result (with the trajectory) as JSON."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw the trajectory on the cost landscape (PNG)."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Print what the solver printed."),
) -> None:
    """Solve one trajectory optimization problem from X0 with the naive warm start,
    or a problem of a run's TO log (--from-log) with the warm start it had.

    Prints the optimal cost, the solver status (and what it means), iterations,
    solve time and the value gradient V_x(0) from the DDP backward pass.
    """
    out = run_command(solve_problem, config, x0, t0, from_log, list(overrides or []), plot, naive)
    if as_json:
        typer.echo(json.dumps(out, indent=2))
    else:
        cost = "n/a" if out["total_cost"] is None else f"{out['total_cost']:.8g}"
        lines = [
            f"system      {out['system']} / {out['cost']}  (H = {out['horizon']}, solver {out['solver']})",
            f"total cost  {cost}",
            f"status      {out['status']}" + ("" if out["success"] else f": {out['status_text']}"),
            f"iterations  {out['iterations']}",
            f"time        {out['solve_time_s']:.3f} s (+ {out['build_time_s']:.3f} s building the solver)",
            f"V_x(0)      {_vector(out['value_gradient_0'])}",
        ]
        if out["plot"]:
            lines.append(f"plot        {out['plot']}")
        logged = out.get("from_log")
        if logged:
            cost = "n/a" if logged["cost"] is None else f"{logged['cost']:.8g}"
            lines.append(
                f"logged      {logged['status']}, cost {cost} ({logged['phase']}, episode "
                f"{logged['episode']}, {logged['warm_start']} warm start)"
            )
        typer.echo("\n".join(lines))
        if logged and logged["note"]:
            err_console.print(f"note: {logged['note']}", markup=False)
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
