"""``cacto grid-eval``: TO from every point of an evaluation region; table, CSV, JSON and heat map.

A CONFIG is evaluated with the naive warm start; a run directory with its actor's rollouts
(``--warm-start policy|both``), over every checkpoint (``--all-checkpoints``, the learning curve), or
together with other runs (``--compare``, the paper's Fig. 5). See :mod:`cacto_cli.evaluation.policy`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.table import Table

from cacto_cli.app import app, run_command
from cacto_cli.config import load_config
from cacto_cli.errors import UserInputError
from cacto_cli.evaluation.grid import (
    WARM_STARTS,
    GridResult,
    evaluate_grid,
    is_run_dir,
    parse_fix,
    write_grid_outputs,
)
from cacto_cli.progress import set_verbose

if TYPE_CHECKING:
    from cacto_cli.evaluation.curves import CompareOutcome, CurvePoint
    from cacto_cli.evaluation.policy import RunGridOutcome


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
            f"{path} is a directory but not a cacto run directory (no config.yaml); "
            "pass a run directory or a CONFIG.yaml"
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


def failure_cell(summary: dict[str, Any]) -> str:
    """'3' or '3 (1 timeout, 2 diverged)': the failures of a grid summary and which were which."""
    kinds = [
        f"{summary[key]} {word}"
        for key, word in (("timeouts", "timeout"), ("diverged_warm_starts", "diverged"))
        if summary.get(key)
    ]
    failures = str(summary.get("failures"))
    return f"{failures} ({', '.join(kinds)})" if kinds else failures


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
        failure_cell(s),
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


def format_value(value: Any) -> str:
    """A table cell: 5 significant digits for floats, n/a for a missing value."""
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.5g}"
    return str(value)


def grid_eval_targets(
    targets: list[Path],
    region: str = "hard",
    warm_start: str | None = None,
    checkpoint: str | None = None,
    all_checkpoints: bool = False,
    compare: bool = False,
    labels: list[str] | None = None,
    mesh: float | None = None,
    fix: list[str] | None = None,
    workers: int | None = None,
    overrides: list[str] | None = None,
    out_dir: Path | None = None,
    progress: str = "auto",
) -> tuple[str, Any]:
    """Dispatch ``grid-eval`` on its paths: ('config', (GridResult, files)), ('run', RunGridOutcome),
    ('curve', (points, files)) or ('compare', CompareOutcome)."""
    # torch (networks, rollouts) loads only here, not when the CLI or a spawned TO worker starts.
    from cacto_cli.evaluation.curves import compare_runs, learning_curve_run, parse_labels
    from cacto_cli.evaluation.policy import grid_eval_run, open_run

    if warm_start is not None and warm_start not in WARM_STARTS:
        raise UserInputError(f"--warm-start: must be one of {', '.join(WARM_STARTS)}, got {warm_start!r}")
    if labels and not compare:
        raise UserInputError("--label names the groups of --compare; add --compare")
    if compare:
        if checkpoint is not None:
            raise UserInputError("--compare uses every checkpoint of each run; drop --checkpoint")
        if warm_start == "naive":
            raise UserInputError("--compare compares policies; --warm-start naive has no learning curve")
        if overrides:
            raise UserInputError("--set applies to a CONFIG; a run directory's configuration is fixed")
        first = targets[0] if targets else next((run for _name, run in parse_labels(labels)), None)
        fixed = parse_fix(fix, tuple(open_run(first).system.state_names)) if fix and first else {}
        return "compare", compare_runs(targets, labels, region, mesh, fixed, workers, out_dir, progress)
    if not targets:
        raise UserInputError("missing RUN_DIR or CONFIG")
    if len(targets) > 1:
        raise UserInputError(f"{len(targets)} paths given: several run directories need --compare")
    path = targets[0]
    if not is_run_dir(path):
        if checkpoint is not None or all_checkpoints:
            option = "--checkpoint" if checkpoint is not None else "--all-checkpoints"
            raise UserInputError(f"{option} needs a run directory; {path} is a configuration file")
        return "config", grid_eval_from_config(
            path, region, warm_start or "naive", mesh, fix, workers, overrides, out_dir, progress
        )
    if overrides:
        raise UserInputError("--set applies to a CONFIG; a run directory's configuration is fixed")
    fixed = parse_fix(fix, tuple(open_run(path).system.state_names))
    if all_checkpoints:
        if checkpoint is not None:
            raise UserInputError("--all-checkpoints evaluates every checkpoint; drop --checkpoint")
        if warm_start == "naive":
            raise UserInputError("--all-checkpoints evaluates the policies; use --warm-start policy or both")
        return "curve", learning_curve_run(path, region, mesh, fixed, workers, out_dir, progress)
    outcome = grid_eval_run(
        path, region, warm_start or "policy", checkpoint or "latest", mesh, fixed, workers, out_dir, progress
    )
    return "run", outcome


def _run_tables(outcome: RunGridOutcome) -> list[Table]:
    checkpoint = outcome.checkpoint
    where = (
        "" if checkpoint is None else f", checkpoint {checkpoint.name} ({checkpoint.to_episodes} TO episodes)"
    )
    table = Table(title=f"{outcome.run_dir.name} / {outcome.region} grid{where}")
    columns = ("warm start", "points", "mean", "median", "q1", "q3", "min", "max", "failures")
    for column in columns:
        table.add_column(column, justify="right")
    for label, result in (("naive", outcome.naive), ("policy", outcome.policy and outcome.policy.result)):
        if result is None:
            continue
        s = result.summary
        cells = [format_value(s[k]) for k in ("mean", "median", "q1", "q3", "min", "max")]
        table.add_row(label, str(s["points"]), *cells, failure_cell(s))
    tables = [table]
    gain = outcome.improvement
    if gain is not None:
        detail = Table(title="policy vs naive warm start, per point")
        for column in ("improved", "worse", "same", "policy failed", "naive failed", "mean Δ", "median Δ"):
            detail.add_column(column, justify="right")
        detail.add_row(
            f"{gain['improved']} / {gain['points']}",
            str(gain["worse"]),
            str(gain["same"]),
            str(gain["policy_failures"]),
            str(gain["naive_failures"]),
            format_value(gain["mean_difference"]),
            format_value(gain["median_difference"]),
        )
        tables.append(detail)
    return tables


def _curve_table(points: list[CurvePoint]) -> Table:
    table = Table(title="learning curve")
    for column in (
        "checkpoint",
        "updates",
        "TO episodes",
        "mean",
        "median",
        "failures",
        "improved",
        "cached",
    ):
        table.add_column(column, justify="right")
    for p in points:
        gain = p.improvement or {}
        table.add_row(
            p.checkpoint,
            str(p.updates),
            str(p.to_episodes),
            format_value(p.summary.get("mean")),
            format_value(p.summary.get("median")),
            failure_cell(p.summary),
            format_value(gain.get("improved")),
            "yes" if p.cached else "no",
        )
    return table


def _compare_table(outcome: CompareOutcome) -> Table:
    table = Table(title=f"{outcome.region} region mean cost across runs")
    for column in ("group", "TO episodes", "median", "q1", "q3", "runs"):
        table.add_column(column, justify="right")
    for row in outcome.rows:
        table.add_row(
            row["group"],
            str(row["to_episodes"]),
            *(format_value(row[k]) for k in ("median", "q1", "q3")),
            str(row["runs"]),
        )
    return table


@app.command("grid-eval")
def grid_eval_command(
    targets: list[Path] = typer.Argument(
        None,
        help="A CONFIG.yaml (naive warm start), a run directory, or several run directories with --compare.",
        metavar="RUN_DIR_OR_CONFIG...",
        show_default=False,
    ),
    region: str = typer.Option("hard", "--region", help="Evaluation region (e.g. hard, full)."),
    warm_start: str | None = typer.Option(
        None,
        "--warm-start",
        help="naive (states x0, controls 0), policy (the actor's rollouts) or both; "
        "default policy for a run directory, naive for a CONFIG.",
        show_default=False,
    ),
    checkpoint: str | None = typer.Option(
        None, "--checkpoint", help="Checkpoint of the run: its number of updates or 'latest' (default)."
    ),
    all_checkpoints: bool = typer.Option(
        False, "--all-checkpoints", help="Evaluate every checkpoint (cached): the learning curve."
    ),
    compare: bool = typer.Option(
        False, "--compare", help="Compare several runs: median and quartiles of their learning curves."
    ),
    labels: list[str] = typer.Option(
        None, "--label", help="With --compare: group runs by name, NAME=RUN[,NAME=RUN...] (repeatable)."
    ),
    mesh: float | None = typer.Option(None, "--mesh", help="Grid spacing (default: the region's mesh)."),
    fix: list[str] = typer.Option(None, "--fix", help="Fix a non-axis state: NAME=VALUE (repeatable)."),
    workers: int | None = typer.Option(
        None, "--workers", help="TO worker processes (default: executor.workers)."
    ),
    overrides: list[str] = typer.Option(
        None, "--set", help="Override a key of a CONFIG: KEY=VALUE (repeatable)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary and file paths as JSON."),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Output directory (default: grid_<config>_<region>/, RUN_DIR/eval/<checkpoint>/<region>/, "
        "RUN_DIR/eval/ for --all-checkpoints, compare_<region>/ for --compare).",
    ),
    verbose: bool = typer.Option(
        False, "--verbose", "-v", help="Print what the TO solvers print (otherwise counted per phase)."
    ),
) -> None:
    """Solve TO from every grid point of a region and report the cost distribution.

    On a CONFIG: the naive warm start; writes grid.csv, grid.json and grid.png (heat map). On a run
    directory: the warm start rolled out by the checkpoint's actor (policy), the naive one, or both with
    the per-point improvement; --all-checkpoints gives the learning curve (mean cost vs TO episodes,
    results cached in RUN_DIR/eval/cache/); --compare RUN_A RUN_B ... the median and quartiles across
    runs per group (default groups: the runs' training.k_s).
    """
    set_verbose(verbose)
    mode, result = run_command(
        grid_eval_targets,
        list(targets or []),
        region,
        warm_start,
        checkpoint,
        all_checkpoints,
        compare,
        list(labels or []),
        mesh,
        list(fix or []),
        workers,
        list(overrides or []),
        out,
    )
    console = Console(width=max(120, Console().width))
    if mode == "config":
        grid, paths = result
        if as_json:
            typer.echo(json.dumps(_json_summary(grid, paths), indent=2))
            return
        console.print(summary_table(grid))
        console.print(f"wrote {paths['csv']}, {paths['json']}, {paths['png']}", highlight=False)
        return
    if mode == "run":
        record = result.record()
        if as_json:
            typer.echo(json.dumps(record, indent=2))
            return
        for table in _run_tables(result):
            console.print(table)
        console.print(f"wrote {len(result.files)} files to {result.out_dir}", highlight=False)
        return
    if mode == "curve":
        points, paths = result
        if as_json:
            document = {"points": [p.row() for p in points], "files": {k: str(v) for k, v in paths.items()}}
            typer.echo(json.dumps(document, indent=2))
            return
        console.print(_curve_table(points))
        console.print(f"wrote {paths['csv']}, {paths['json']}, {paths['png']}", highlight=False)
        return
    if as_json:
        typer.echo(json.dumps(result.record(), indent=2))
        return
    console.print(_compare_table(result))
    console.print(f"wrote {result.files['csv']}, {result.files['png']}", highlight=False)
