"""``cacto train``: run CACTO-SL on a configuration, or continue a run with ``--resume``."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cacto_cli.commands._app import app, run_command
from cacto_cli.config import apply_overrides, build_problem_parts, read_yaml, resolve_settings
from cacto_cli.errors import ConfigError, RunDirExistsError, UserInputError
from cacto_cli.progress import set_verbose
from cacto_cli.run_dir import TO_LOG_FILE, RunDir
from cacto_cli.settings import RESUMABLE_KEYS, check_workers, resolve_workers
from cacto_cli.to.executor import check_executor

if TYPE_CHECKING:
    from cacto_cli.learning.loop import TrainOutcome
    from cacto_cli.learning.reporting import Reporter

RESUME_OVERRIDABLE = {f"{section}.{key}" for section, key in RESUMABLE_KEYS}


def start_training(
    config: Path | None,
    run_dir: Path | None = None,
    seed: int | None = None,
    resume: Path | None = None,
    workers: int | None = None,
    overrides: list[str] | None = None,
    iterations: int | None = None,
    reporter: Reporter | None = None,
) -> TrainOutcome:
    """Create (or reopen) the run directory and train; the plain function behind ``cacto train``."""
    # torch and the trainer load only when training actually starts (not for other commands).
    from cacto_cli.learning import loop
    from cacto_cli.learning.compiled_update import compile_decision
    from cacto_cli.learning.replay_buffer import check_buffer_fits
    from cacto_cli.learning.reporting import Reporter
    from cacto_cli.learning.start import start_or_resume
    from cacto_cli.learning.state import select_device

    overrides = overrides or []
    reporter = reporter or Reporter()
    if iterations is not None and iterations <= 0:
        raise UserInputError(f"--iterations must be > 0, got {iterations}")
    if workers is not None:
        check_workers(workers)  # before a run directory is created
    if resume is not None:
        if config is not None or run_dir is not None or seed is not None:
            raise UserInputError(
                "--resume takes the config, seed and directory of the run; drop CONFIG/--run-dir/--seed"
            )
        run = RunDir.open(resume)
        for text in overrides:
            key = text.split("=", 1)[0].strip()
            if key not in RESUME_OVERRIDABLE:
                allowed = ", ".join(sorted(RESUME_OVERRIDABLE))
                raise UserInputError(f"--set {key}: cannot change when resuming (allowed: {allowed})")
        settings = resolve_settings(apply_overrides(run.resolved, overrides), str(run.config_path))
        check_executor(settings.executor, str(run.config_path))
        # Refused before the stored config is rewritten: cuda without a GPU, compile without a compiler.
        compile_decision(settings.training.compile, select_device(settings.training.device))
        with start_or_resume(
            run.path, settings, existing=True, writer="cacto train --resume", reporter=reporter
        ) as started:
            n_workers = resolve_workers(started.run.settings.executor, workers)
            reporter.line(f"run directory: {started.run.path}")
            return loop.train(started.run, n_workers, started.resume, iterations, reporter)
    else:
        if config is None:
            raise UserInputError(
                "missing CONFIG (a YAML file such as plugins/double_integrator.yaml) or --resume RUN_DIR"
            )
        source = str(config)
        data = apply_overrides(read_yaml(config, shipped=True), overrides)
        if seed is not None:
            if not 0 <= seed < 2**32:
                raise UserInputError(f"--seed must be in [0, 2**32), got {seed}")
            data.setdefault("training", {})
            if not isinstance(data["training"], dict):
                raise UserInputError(f"{source}: training: expected a mapping")
            data["training"]["seed"] = seed
        settings = resolve_settings(data, source)
        check_executor(settings.executor, source)
        loaded = build_problem_parts(settings, source)  # a plugin option error before anything is written
        try:
            check_buffer_fits(settings.training.buffer_size, loaded.system.n)
        except ValueError as exc:
            raise ConfigError(source, "training.buffer_size", str(exc)) from None
        target = run_dir or RunDir.default_path(config, settings.training.seed)
        # Refused before anything is written: cuda without a GPU, compile without a C++ compiler.
        compile_decision(settings.training.compile, select_device(settings.training.device))
        n_workers = resolve_workers(settings.executor, workers)
        try:
            with start_or_resume(target, settings, loaded=loaded, existing=False) as started:
                reporter.line(f"run directory: {started.run.path}")
                return loop.train(started.run, n_workers, False, iterations, reporter)
        except RunDirExistsError as exc:
            raise UserInputError(
                f"{exc}; pass --resume {target} to continue it or choose another --run-dir"
            ) from None


@app.command("train")
def train_command(
    config: Path | None = typer.Argument(
        None, help="YAML configuration (omit with --resume).", show_default=False
    ),
    run_dir: Path | None = typer.Option(
        None, "--run-dir", help="Run directory to create (must not hold files)."
    ),
    seed: int | None = typer.Option(
        None, "--seed", help="Seed of Python, NumPy, torch and the state sampler."
    ),
    resume: Path | None = typer.Option(
        None, "--resume", help="Continue this run from its latest checkpoint."
    ),
    workers: int | None = typer.Option(
        None, "--workers", help="TO worker processes (default executor.workers)."
    ),
    overrides: list[str] = typer.Option([], "--set", help="Override a config key: --set training.k_s=0."),
    iterations: int | None = typer.Option(
        None, "--iterations", help="Stop after this many iterations (resume later with --resume)."
    ),
    verbose: bool = typer.Option(
        False,
        "--verbose",
        "-v",
        help="Print each failed TO solve as it happens, and what the solvers print (otherwise counted).",
    ),
) -> None:
    """Train CACTO-SL: TO phases fill the replay buffer, then critic and actor updates, until max_updates.

    The run directory gets config.yaml, metrics.jsonl, buffer.h5 and checkpoints/NNNNNNN.h5.
    Ctrl-C or SIGTERM writes a checkpoint and prints how to resume.
    """
    set_verbose(verbose)
    outcome = run_command(start_training, config, run_dir, seed, resume, workers, overrides, iterations)
    if outcome.stopped_by_signal is not None:
        typer.echo(
            f"stopped at update {outcome.updates}; checkpoint {outcome.checkpoint}; "
            f"resume with: cacto train --resume {outcome.run_dir}",
            err=True,
        )
        raise typer.Exit(130 if outcome.stopped_by_signal == signal.SIGINT else 143)
    state = "finished" if outcome.finished else "paused"
    log = outcome.run_dir / TO_LOG_FILE
    failed = f"{outcome.to_failures} failed" + (
        f", listed in {log}" if outcome.to_failures and log.is_file() else ""
    )
    typer.echo(
        f"{state}: {outcome.updates} updates, {outcome.to_episodes} TO episodes "
        f"({failed}); run directory {outcome.run_dir}"
    )
    if not outcome.finished:
        typer.echo(f"continue with: cacto train --resume {outcome.run_dir}")
