"""The CACTO-SL training loop (SPEC §5), one iteration read top to bottom in
:meth:`TrainingLoop.run_iteration`: sample and solve the TO phase, store it in the replay buffer,
run the network updates, write the metrics row and the checkpoint, hand the row to the sinks.

Each stage is a call into the module that owns it: :mod:`~cacto_cli.learning.to_phase` (with the
phase kinds in :mod:`~cacto_cli.learning.phase_strategies`), :mod:`~cacto_cli.learning.updates`
(the rule itself in :mod:`~cacto_cli.learning.update_rule`), :mod:`~cacto_cli.learning.schedules`,
:mod:`~cacto_cli.learning.persistence`. Everything that defines where a run stands is in
:class:`~cacto_cli.learning.state.TrainingState`, which the checkpoint holds, so a resumed run
continues exactly where the interrupted one stopped.
"""

from __future__ import annotations

import signal
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from cacto_cli.errors import InternalFailure, Terminated
from cacto_cli.learning import persistence, to_log, to_phase
from cacto_cli.learning.metrics import MetricsLog, MetricsSink
from cacto_cli.learning.phase_checks import check_phase_stored
from cacto_cli.learning.phase_strategies import PhaseContext
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.retention import apply_retention
from cacto_cli.learning.schedules import learning_rate_fields, schedule_learning_rates, updates_for_iteration
from cacto_cli.learning.state import StopRequested, initial_state, select_device
from cacto_cli.learning.to_limits import PhaseExecutors, limit_fields, observe, phase_settings
from cacto_cli.learning.updates import NetworkUpdater, loss_summary, run_updates
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.progress import is_verbose
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import TOSettings
from cacto_cli.to.executor import Executor
from cacto_cli.to.tasks import WorkersLost


class TrainingLoop:
    """A training run bound to a run directory (``seed``: the run's ``training.seed`` by default);
    ``sinks`` receive every metrics row (more may be appended to :attr:`sinks`)."""

    def __init__(
        self, run: RunDir, reporter: Reporter, seed: int | None = None, sinks: Sequence[MetricsSink] = ()
    ) -> None:
        self.run = run
        self.loaded = loaded = run.loaded
        self.reporter = reporter
        self.settings = run.settings.training
        self.to_settings = run.settings.to
        self.problem = OptimalControlProblem(loaded.system, loaded.cost)
        self.device = select_device(self.settings.device)
        self.config_hash = run.config_hash
        seed = self.settings.seed if seed is None else seed
        self.state = initial_state(loaded.system, run.settings.networks, self.settings, self.device, seed)
        self.update = NetworkUpdater(self.state, self.problem, self.settings, self.device, reporter)
        schedule_learning_rates(self.state, self.settings)
        self.metrics = MetricsLog(run.metrics_path)
        self.sinks: list[MetricsSink] = list(sinks)
        self.stop_signal: int | None = None

    def phase_to_settings(self) -> TOSettings:
        """The TO settings of the next phase: ``auto`` limits as measured so far (to_limits.py)."""
        return phase_settings(self.to_settings, self.state.to_limits)

    def stop_requested(self) -> bool:
        """Whether Ctrl-C / SIGTERM asked the run to stop."""
        return self.stop_signal is not None

    # -- one iteration ---------------------------------------------------------------------------
    def run_iteration(self, pool: Executor) -> dict[str, Any]:
        """One CACTO-SL iteration: TO phase and buffer (unless already done), update phase, metrics
        row, end checkpoint, sinks."""
        state, counters = self.state, self.state.counters
        row: dict[str, Any] = {"type": "iteration", "iteration": counters.iteration + 1}
        if not counters.to_done:
            state.pending_row = self.run_to_phase(pool)
        row.update(state.pending_row)
        k_i = updates_for_iteration(self.settings.updates_per_iteration, counters.iteration)
        row.update(self.run_update_phase(k_i))
        row.update(loss_summary(state.losses))
        state.losses = []
        row.update(
            to_episodes=counters.to_episodes,
            to_failures=counters.to_failures,
            updates=counters.updates,
            buffer_size=state.buffer.size,
            **learning_rate_fields(state, self.settings),
        )
        counters.iteration += 1
        counters.to_done = 0
        counters.updates_in_iteration = 0
        state.pending_row = {}
        # The row goes first: a kill before the checkpoint resumes from the previous one, which drops
        # the row again (restore truncates the log to it); the other order could lose the row.
        self.metrics.append(row)
        self.save()
        self.emit(row)
        return row

    def run_to_phase(self, pool: Executor) -> dict[str, Any]:
        """Sample, warm-start and solve the iteration's problems, store the solutions in the buffer;
        returns the TO-phase fields of the metrics row; the phase's failures go to the TO log."""
        counters = self.state.counters
        label = f"TO phase {counters.iteration + 1}"
        # The warm starts of a later phase are the actor of the checkpoint the last iteration wrote.
        say = self.reporter.line if is_verbose() else None
        limits = self.phase_to_settings()
        log = to_log.PhaseLog(counters.iteration + 1, label, "naive", counters.updates, say)
        log.limits = (limits.iteration_limit, limits.seconds_limit)
        ctx = PhaseContext(
            self.state,
            self.problem,
            self.settings,
            self.reporter,
            pool,
            label,
            self.stop_requested,
            log,
        )
        solved = to_phase.solve_phase(ctx, fallback=self.to_settings.fallback == "naive")
        self.state.to_limits = observe(
            self.to_settings, self.state.to_limits, solved.pool_results, self.state.counters.iteration + 1
        )
        stored = to_phase.store_results(self.state, solved, self.settings, self.loaded.system.dt)
        # Right after the buffer took the phase: a phase that stored nothing into an empty buffer stops.
        check_phase_stored(solved.results, len(self.state.buffer), ctx.label, self.reporter.line)
        to_phase.count_phase(self.state, solved, stored)
        to_log.write_phase(self.run.to_log_path, log)
        summary = log.summary(self.run.to_log_path)
        if summary is not None:
            self.reporter.line(summary)
        return {**to_phase.phase_row(solved, stored), **limit_fields(self.to_settings, limits)}

    def run_update_phase(self, count: int) -> dict[str, float]:
        """The iteration's updates (from wherever they stopped, to ``count``) and their times."""
        seconds = run_updates(
            self.state,
            self.update,
            count,
            self.settings,
            self.device,
            self.reporter,
            self.stop_requested,
            self.save,
            self.run.latest_checkpoint,
        )
        fields = {"seconds_updates": seconds}
        compile_seconds = self.update.take_compile_seconds()
        if compile_seconds:
            fields["seconds_compile"] = compile_seconds  # inside seconds_updates, not in ms_per_update
            seconds -= compile_seconds
        fields["ms_per_update"] = 1000 * seconds / max(count, 1)
        return fields

    def emit(self, row: dict[str, Any]) -> None:
        """Hand a metrics row to every sink (the hook point for experiment tracking)."""
        for sink in self.sinks:
            sink(row)

    # -- persistence -----------------------------------------------------------------------------
    def save(self) -> Path:
        """Write the buffer and the checkpoint of the current state, then prune old checkpoints."""
        path = persistence.save_state(self.run, self.state, self.config_hash)
        apply_retention(self.run.path, self.settings.keep_checkpoints)
        return path

    def restore(self) -> Path:
        """Continue from the latest checkpoint and buffer of the run directory."""
        path = persistence.restore_state(self.run, self.state)
        schedule_learning_rates(self.state, self.settings)  # from the counter: max_updates may have changed
        counters = self.state.counters
        self.metrics.truncate_after(counters.updates, counters.to_episodes)
        # The phases the checkpoint holds: a phase logged after it is redone (and logged) again.
        to_log.truncate_to_checkpoint(self.run.to_log_path, counters.iteration + counters.to_done)
        return path

    def finished(self) -> bool:
        """True once max_updates is reached at the end of an iteration.

        An iteration always runs whole (its K_i updates), so the run ends with the first iteration
        that reaches max_updates, and a run resumed from inside that iteration completes it first,
        exactly as the uninterrupted run did.
        """
        counters = self.state.counters
        in_iteration = counters.to_done or counters.updates_in_iteration
        return counters.updates >= self.settings.max_updates and not in_iteration


@dataclass
class TrainOutcome:
    """What a call of :func:`train` did."""

    run_dir: Path
    iterations: int
    updates: int
    to_episodes: int
    to_failures: int
    finished: bool
    stopped_by_signal: int | None
    checkpoint: Path | None


def train(
    run: RunDir,
    workers: int,
    resume: bool,
    max_iterations: int | None = None,
    reporter: Reporter | None = None,
    sinks: Sequence[MetricsSink] = (),
) -> TrainOutcome:
    """Run (or, with ``resume``, continue from its latest checkpoint) training in ``run`` until
    max_updates, a signal or ``max_iterations``."""
    reporter = reporter or Reporter()
    torch.set_num_threads(1)  # small networks: threads cost more than they give, and TO uses the cores
    loop = TrainingLoop(run, reporter, sinks=sinks)
    if resume:
        restored = loop.restore()
        reporter.line(f"resumed from {restored} (update {loop.state.counters.updates})")
    previous_handlers = {}

    def request_stop(signum: int, _frame: Any) -> None:
        if loop.stop_signal is not None:  # second signal: stop now, the last checkpoint stays
            raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt
        loop.stop_signal = signum
        reporter.line("stopping: finishing the current step, then writing a checkpoint ...")

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous_handlers[sig] = signal.signal(sig, request_stop)
    iterations = 0
    last_checkpoint: Path | None = None
    try:
        with PhaseExecutors(run.loaded.problem_spec, run.settings.executor, workers) as pools:
            while not loop.finished() and (max_iterations is None or iterations < max_iterations):
                if loop.stop_requested():
                    raise StopRequested
                # A new executor only when the phase's limits changed (measured `auto` limits).
                row = loop.run_iteration(pools.get(loop.phase_to_settings()))
                reporter.iteration_row(row)
                iterations += 1
                last_checkpoint = run.checkpoint_path(loop.state.counters.updates)
    except StopRequested:
        last_checkpoint = loop.save()
    except WorkersLost as exc:
        saved = loop.save()
        raise InternalFailure(
            f"{exc}; checkpoint {saved}; resume with: cacto train --resume {run.path}"
        ) from None
    finally:
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
    c = loop.state.counters
    return TrainOutcome(
        run.path,
        iterations,
        c.updates,
        c.to_episodes,
        c.to_failures,
        loop.finished(),
        loop.stop_signal,
        last_checkpoint,
    )
