"""``cacto grid-eval``: TO from every point of an evaluation region; table, CSV, JSON and heat map."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from cacto_cli.app import app, run_command
from cacto_cli.config import load_config
from cacto_cli.errors import UserInputError
from cacto_cli.evaluation.grid import GridResult, evaluate_grid, parse_fix, write_grid_outputs

WARM_STARTS = ("naive", "policy", "both")


def grid_eval_from_config(
    config: str | Path,
    region: str = "hard",
    warm_start: str = "naive",
    mesh: float | None = None,
    fix: list[str] | None = None,
    workers: int | None = None,
    overrides: list[str] | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
) -> tuple[GridResult, dict[str, Path]]:
    """Evaluate a region of a configuration with the naive warm start and write the outputs."""
    if warm_start not in WARM_STARTS:
        raise UserInputError(f"--warm-start: must be one of {', '.join(WARM_STARTS)}, got {warm_start!r}")
    path = Path(config)
    if path.is_dir():
        raise UserInputError(
            f"{path} is a directory: evaluating a run directory is not available in this version; "
            "pass a CONFIG.yaml (with --warm-start naive)"
        )
    if warm_start != "naive":
        raise UserInputError(
            f"--warm-start {warm_start} needs a run directory with a trained policy; "
            f"{path} is a configuration, which supports only --warm-start naive"
        )
    loaded = load_config(path, overrides)
    if workers is None:
        workers = int(loaded.data["executor"]["workers"])
    if workers < 1:
        raise UserInputError(f"--workers: must be >= 1, got {workers}")
    fixed = parse_fix(fix, loaded.system.state_names)
    result = evaluate_grid(loaded, region, None, mesh, fixed, workers, "naive", progress)
    target = Path(out_dir) if out_dir is not None else Path(f"grid_{path.stem}_{region}")
    return result, write_grid_outputs(result, target)


def summary_table(result: GridResult) -> Table:
    """Rich table of a grid summary."""
    s = result.summary
    table = Table(title=f"{result.system} / {result.region} grid, {result.warm_start} warm start")
    for column in ("points", "mean", "median", "q1", "q3", "min", "max", "failures", "solve time"):
        table.add_column(column, justify="right")

    def num(key: str) -> str:
        return "n/a" if s[key] is None else f"{s[key]:.5g}"

    time_s = s.get("mean_solve_time_s")
    table.add_row(
        str(s["points"]),
        *(num(k) for k in ("mean", "median", "q1", "q3", "min", "max")),
        str(s["failures"]),
        "n/a" if time_s is None else f"{time_s:.3f} s",
    )
    return table


def _json_summary(result: GridResult, paths: dict[str, Path]) -> dict[str, Any]:
    return {
        "config": result.config_path,
        "system": result.system,
        "region": result.region,
        "warm_start": result.warm_start,
        "shape": [len(v) for v in result.axis_values],
        "horizon": result.horizon,
        "workers": result.workers,
        "wall_time_s": result.wall_time,
        "summary": result.summary,
        "files": {k: str(v) for k, v in paths.items()},
    }


@app.command("grid-eval")
def grid_eval_command(
    config: Path = typer.Argument(..., help="Configuration YAML (run directories arrive with training)."),
    region: str = typer.Option("hard", "--region", help="Evaluation region (e.g. hard, full)."),
    warm_start: str = typer.Option(
        "naive", "--warm-start", help="naive (states x0, controls 0); policy|both need a run directory."
    ),
    mesh: float | None = typer.Option(None, "--mesh", help="Grid spacing (default: the region's mesh)."),
    fix: list[str] = typer.Option(None, "--fix", help="Fix a non-axis state: NAME=VALUE (repeatable)."),
    workers: int | None = typer.Option(
        None, "--workers", help="TO worker processes (default: executor.workers)."
    ),
    overrides: list[str] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE (repeatable)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary and file paths as JSON."),
    out: Path | None = typer.Option(
        None, "--out", help="Output directory (default grid_<config>_<region>/)."
    ),
) -> None:
    """Solve TO from every grid point of a region and report the cost distribution.

    Writes grid.csv (one row per point), grid.json (summary and points) and grid.png (heat map of the
    per-point cost with the obstacles) into the output directory.
    """
    result, paths = run_command(
        grid_eval_from_config,
        config,
        region,
        warm_start,
        mesh,
        list(fix or []),
        workers,
        list(overrides or []),
        out,
    )
    if as_json:
        typer.echo(json.dumps(_json_summary(result, paths), indent=2))
        return
    console = Console(width=max(120, Console().width))
    console.print(summary_table(result))
    console.print(f"wrote {paths['csv']}, {paths['json']}, {paths['png']}", highlight=False)
