"""``cacto grid-eval``: TO from every point of an evaluation region; table, CSV, JSON and heat map.

A CONFIG is evaluated with the naive warm start; a run directory with its actor's rollouts
(``--warm-start policy|both``), over every checkpoint (``--all-checkpoints``, the learning curve), or
together with other runs (``--compare``, the paper's Fig. 5). See :mod:`cacto_cli.evaluation.run_eval`
and :mod:`cacto_cli.evaluation.curves`; their outcomes are in :mod:`cacto_cli.evaluation.model`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.table import Table

from cacto_cli.commands._app import app, run_command, table_console
from cacto_cli.commands.options import parse_fix, parse_labels
from cacto_cli.commands.render import failure_cell, format_value, overrides_line, summary_table
from cacto_cli.config import load_config
from cacto_cli.errors import UserInputError
from cacto_cli.evaluation.grid import GridSpec, check_warm_start
from cacto_cli.progress import set_verbose
from cacto_cli.run_dir import EVALUATION_TO_KEYS, RunDir

GRID_SET_HELP = (
    "Override a key of a CONFIG: KEY=VALUE (repeatable); of a run directory only executor.* and "
    f"to.KEY, KEY one of {', '.join(EVALUATION_TO_KEYS)}."
)

if TYPE_CHECKING:
    from cacto_cli.evaluation.model import CompareOutcome, ConfigGridOutcome, CurveOutcome, RunGridOutcome

    GridEvalOutcome = ConfigGridOutcome | RunGridOutcome | CurveOutcome | CompareOutcome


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
) -> ConfigGridOutcome:
    """``grid-eval CONFIG``: the naive warm start on a configuration's region."""
    from cacto_cli.evaluation.config_eval import grid_eval_config

    check_warm_start(warm_start)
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
    grid = GridSpec(region, mesh, parse_fix(fix, loaded.system.state_names))
    return grid_eval_config(loaded, grid, workers, out_dir, progress)


def _compare_groups(targets: list[Path], labels: list[str] | None) -> dict[str, list[RunDir]]:
    """Labelled runs by their label, the others by their k_s value (first-seen order)."""
    from cacto_cli.evaluation.curves import default_group

    pairs = parse_labels(labels)
    labelled: dict[Path, str] = {}
    for name, run in pairs:
        previous = labelled.setdefault(run.resolve(), name)
        if previous != name:
            raise UserInputError(f"--label: {run} is given two labels ({previous!r} and {name!r})")
    given: dict[Path, Path] = {}  # resolved path -> the path as given, in first-seen order
    for run in [*targets, *(run for _name, run in pairs)]:
        given.setdefault(run.resolve(), run)
    if not given:
        raise UserInputError("--compare: give the run directories to compare")
    if len(given) < 2 and not pairs:
        raise UserInputError(
            "--compare needs at least two run directories (or --label NAME=RUN to name the groups)"
        )
    groups: dict[str, list[RunDir]] = {}
    for key, path in given.items():
        opened = RunDir.open(path)
        groups.setdefault(labelled.get(key) or default_group(opened.settings.training), []).append(opened)
    return groups


def _curve_checkpoints(every_episodes: int | None) -> Callable[[RunDir], list[int]] | None:
    """The checkpoints a thinned learning curve evaluates: iteration ends at each multiple of N episodes."""
    if every_episodes is None:
        return None
    from cacto_cli.study.evaluate import select_checkpoints
    from cacto_cli.study.spec import CheckpointChoice

    choice = CheckpointChoice("every_episodes", every_episodes)
    return lambda run: select_checkpoints(run, choice)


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
    every_episodes: int | None = None,
    time_plots: bool = False,
) -> GridEvalOutcome:
    """What ``grid-eval`` does with its paths and options: one of the four typed outcomes."""
    # torch (networks, rollouts) loads only here, not when the CLI or a spawned TO worker starts.
    from cacto_cli.evaluation.curves import compare_runs, learning_curve_run
    from cacto_cli.evaluation.run_eval import grid_eval_run

    if warm_start is not None:
        check_warm_start(warm_start)
    if labels and not compare:
        raise UserInputError("--label names the groups of --compare; add --compare")
    if every_episodes is not None:
        if not (compare or all_checkpoints):
            raise UserInputError(
                "--every-episodes thins a learning curve; add --all-checkpoints or --compare"
            )
        if every_episodes < 1:
            raise UserInputError(
                f"--every-episodes must be a positive number of TO episodes, got {every_episodes}"
            )
    curve_checkpoints = _curve_checkpoints(every_episodes)
    if time_plots and (compare or all_checkpoints or warm_start == "naive"):
        raise UserInputError("--time-plots draws one checkpoint's policy on a run directory: drop it here")
    if compare:
        if checkpoint is not None:
            raise UserInputError("--compare uses every checkpoint of each run; drop --checkpoint")
        if warm_start == "naive":
            raise UserInputError("--compare compares policies; --warm-start naive has no learning curve")
        groups = _compare_groups(targets, labels)
        for members in groups.values():
            for member in members:
                member.use_overrides(list(overrides or []))
        first = next(iter(groups.values()))[0]
        fixed = parse_fix(fix, tuple(first.loaded.system.state_names)) if fix else {}
        return compare_runs(
            groups, GridSpec(region, mesh, fixed), workers, out_dir, progress, curve_checkpoints
        )
    if not targets:
        raise UserInputError("missing RUN_DIR or CONFIG")
    if len(targets) > 1:
        raise UserInputError(f"{len(targets)} paths given: several run directories need --compare")
    path = targets[0]
    if not RunDir.is_run_dir(path):
        if time_plots:
            raise UserInputError(f"--time-plots needs a run directory; {path} is a configuration file")
        if checkpoint is not None or all_checkpoints:
            option = "--checkpoint" if checkpoint is not None else "--all-checkpoints"
            raise UserInputError(f"{option} needs a run directory; {path} is a configuration file")
        return grid_eval_from_config(
            path, region, warm_start or "naive", mesh, fix, workers, overrides, out_dir, progress
        )
    run = RunDir.open(path)
    run.use_overrides(list(overrides or []))
    grid = GridSpec(region, mesh, parse_fix(fix, tuple(run.loaded.system.state_names)))
    if all_checkpoints:
        if checkpoint is not None:
            raise UserInputError("--all-checkpoints evaluates every checkpoint; drop --checkpoint")
        if warm_start == "naive":
            raise UserInputError("--all-checkpoints evaluates the policies; use --warm-start policy or both")
        updates = None if curve_checkpoints is None else curve_checkpoints(run)
        return learning_curve_run(run, grid, workers, out_dir, progress, updates)
    return grid_eval_run(
        run,
        grid,
        warm_start or "policy",
        checkpoint or "latest",
        workers,
        out_dir,
        progress,
        time_plots=time_plots,
    )


def _run_tables(outcome: RunGridOutcome) -> list[Table]:
    checkpoint = outcome.checkpoint
    where = (
        "" if checkpoint is None else f", checkpoint {checkpoint.name} ({checkpoint.to_episodes} TO episodes)"
    )
    table = Table(title=f"{outcome.run_dir.name} / {outcome.region} grid{where}")
    columns = ("warm start", "points", "mean", "median", "q1", "q3", "min", "max", "failures")
    for column in columns:
        table.add_column(column, justify="right")
    policy = outcome.policy.result if outcome.policy is not None else None
    for label, result in (("naive", outcome.naive), ("policy", policy)):
        if result is None:
            continue
        s = result.summary
        cells = [format_value(s[k]) for k in ("mean", "median", "q1", "q3", "min", "max")]
        table.add_row(label, str(s["points"]), *cells, failure_cell(s))
    fallback = outcome.fallback
    if fallback is not None:
        # The policy where it solved, the naive solution elsewhere: what training's fallback gives.
        cells = [format_value(fallback[k]) for k in ("mean", "median", "q1", "q3", "min", "max")]
        note = f"{fallback['unsolved']} ({fallback['fallbacks']} from naive)"
        table.add_row("policy, naive fallback", str(fallback["points"]), *cells, note)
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


def _curve_table(outcome: CurveOutcome) -> Table:
    table = Table(title="learning curve")
    for column in (
        "checkpoint",
        "updates",
        "TO episodes",
        "mean with fallback",
        "mean (solved)",
        "median (solved)",
        "failures",
        "improved",
        "cached",
    ):
        table.add_column(column, justify="right")
    for p in outcome.points:
        gain = p.improvement or {}
        table.add_row(
            p.checkpoint,
            str(p.updates),
            str(p.to_episodes),
            format_value((p.fallback or {}).get("mean")),
            format_value(p.summary.get("mean")),
            format_value(p.summary.get("median")),
            failure_cell(p.summary),
            format_value(gain.get("improved")),
            "yes" if p.cached else "no",
        )
    return table


def _compare_table(outcome: CompareOutcome) -> Table:
    table = Table(title=f"{outcome.region} region mean cost across runs")
    columns = (
        "group",
        "TO episodes",
        "median with fallback",
        "q1",
        "q3",
        "median (solved)",
        "failures",
        "runs",
    )
    for column in columns:
        table.add_column(column, justify="right")
    for row in outcome.rows:
        table.add_row(
            row["group"],
            str(row["to_episodes"]),
            *(format_value(row[k]) for k in ("fallback_median", "fallback_q1", "fallback_q3", "median")),
            f"{format_value(row['failures_median'])} (max {format_value(row['failures_max'])})",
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
        None,
        "--set",
        help=GRID_SET_HELP,
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary and file paths as JSON."),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Output directory (default: grid_<config>_<region>/, RUN_DIR/eval/<checkpoint>/<region>/, "
        "RUN_DIR/eval/ for --all-checkpoints, compare_<region>/ for --compare).",
    ),
    every_episodes: int | None = typer.Option(
        None,
        "--every-episodes",
        help="With --all-checkpoints or --compare: only the iteration-end checkpoint at each multiple of "
        "N TO episodes, and the last one (curves cost a grid per checkpoint).",
    ),
    time_plots: bool = typer.Option(
        False, "--time-plots", help="On a run directory: a time plot per grid point (time/point_<i>.png)."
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

    On a run directory, --set to.KEY=VALUE solves with other TO settings than the run's (a time or
    iteration limit, a tolerance, the solver; nothing the networks learned from): the results are
    cached apart from the run's own, summary.json and the JSON files name them under to_overrides, and
    the default output names end in _to.KEY=VALUE.
    """
    set_verbose(verbose)
    outcome = run_command(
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
        "auto",
        every_episodes,
        time_plots,
    )
    if as_json:
        typer.echo(json.dumps(outcome.record(), indent=2))
        return
    console = table_console()
    for table in _tables(outcome):
        console.print(table)
    note = _overrides_note(outcome)
    if note is not None:
        console.print(note, highlight=False)
    console.print(_written(outcome), highlight=False)


def _overrides_note(outcome: GridEvalOutcome) -> str | None:
    """The line naming a run's TO overrides (on a CONFIG, --set is the configuration's own)."""
    from cacto_cli.evaluation.model import ConfigGridOutcome

    return None if isinstance(outcome, ConfigGridOutcome) else overrides_line(outcome.to_overrides)


def _tables(outcome: GridEvalOutcome) -> list[Table]:
    from cacto_cli.evaluation.model import ConfigGridOutcome, CurveOutcome, RunGridOutcome

    if isinstance(outcome, ConfigGridOutcome):
        return [summary_table(outcome.result)]
    if isinstance(outcome, RunGridOutcome):
        return _run_tables(outcome)
    if isinstance(outcome, CurveOutcome):
        return [_curve_table(outcome)]
    return [_compare_table(outcome)]


def _written(outcome: GridEvalOutcome) -> str:
    from cacto_cli.evaluation.model import RunGridOutcome

    if isinstance(outcome, RunGridOutcome):
        return f"wrote {len(outcome.files)} files to {outcome.out_dir}"
    return "wrote " + ", ".join(str(path) for path in outcome.files.values())
