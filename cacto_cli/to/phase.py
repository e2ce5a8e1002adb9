"""The bookkeeping of one TO phase, whatever the executor: :class:`PhaseBook` (the queue, the results
by input index, the counts, the solvers' output) and the lines a phase leaves on the terminal."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from cacto_cli.progress import PhaseProgress, format_rate, log_line
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.retry import fallback_job, wants_fallback
from cacto_cli.to.tasks import TIMEOUT_STATUS, Job, OCPTask, PhaseStats

#: Called with (input index, result, final) as each attempt finishes; ``final`` is False for a
#: failed warm-started attempt whose fallback from the naive warm start is queued.
ResultCallback = Callable[[int, SolveResult, bool], None]


class PhaseBook:
    """What one phase keeps whatever the executor: the queue, the results by input index, the counts,
    the solvers' output; :meth:`finish` takes a job's result (a failed warm start may queue its
    fallback), advances ``bar`` and tells ``on_result``."""

    def __init__(
        self,
        tasks: Sequence[OCPTask],
        fallback: bool,
        bar: PhaseProgress,
        on_result: ResultCallback | None = None,
    ) -> None:
        self.tasks = tasks
        self.fallback = fallback
        self.bar = bar
        self.on_result = on_result
        self.stats = PhaseStats(problems=len(tasks))
        self.results: list[SolveResult | None] = [None] * len(tasks)
        self.pending: deque[Job] = deque(Job(i, task) for i, task in enumerate(tasks))
        self.outputs: list[tuple[int, str]] = []

    @property
    def done(self) -> bool:
        """Every task has its result."""
        return self.stats.solved + self.stats.failed >= self.stats.problems

    @property
    def stopped_text(self) -> str:
        """The phase line of a phase that ended early."""
        return f"stopped after {self.stats.solved + self.stats.failed} of {self.stats.problems} problems"

    def requeue(self, jobs: Sequence[Job]) -> None:
        """Put jobs back at the head of the queue, in their order."""
        for job in reversed(jobs):
            self.pending.appendleft(job)

    def finish(self, job: Job, result: SolveResult) -> None:
        """Record a job's result (or queue its fallback from the naive warm start)."""
        stats = self.stats
        if result.status == TIMEOUT_STATUS:
            stats.timeouts += 1
        if result.diverged_warm_start:
            stats.diverged_warm_starts += 1
        if result.solver_output.strip():
            stats.with_solver_output += 1
            self.outputs.append((job.index, result.solver_output))
        if result.diagnosis:
            # One line per plugin function, whatever the state: the first case stands for all.
            kind = result.diagnosis.split(" is not finite")[0]
            entry = stats.non_finite.setdefault(kind, [0, job.index, result.diagnosis])
            entry[0] += 1
        if wants_fallback(job, result, self.fallback):
            stats.fallbacks += 1
            self.pending.appendleft(fallback_job(job, result))
            if self.on_result is not None:
                self.on_result(job.index, result, False)
            return
        if job.first is not None:
            result.fallback = True
            result.first_status = job.first.status
            result.diverged_warm_start = job.first.diverged_warm_start
        self.results[job.index] = result
        if result.stationary_retry:
            stats.stationary_retries += 1
        if result.rollout_retry:
            stats.rollout_retries += 1
        if result.success:
            stats.solved += 1
            stats.iterations += result.iterations
        else:
            stats.failed += 1
        self.bar.advance(1, phase_info(stats, self.bar.elapsed))
        if self.on_result is not None:
            self.on_result(job.index, result, True)

    def ordered(self) -> list[SolveResult]:
        """The results in input order."""
        return [r for r in self.results if r is not None]


def phase_info(stats: PhaseStats, elapsed: float) -> str:
    """The progress bar's text while a phase runs."""
    parts = [f"solved {stats.solved} failed {stats.failed}"]
    if stats.fallbacks:
        parts.append(f"fallbacks {stats.fallbacks}")
    if stats.timeouts:
        parts.append(f"timeouts {stats.timeouts}")
    parts.append(f"{stats.mean_iterations:.1f} it")
    parts.append(format_rate(stats.solved + stats.failed, elapsed))
    return " | ".join(parts)


def phase_summary(stats: PhaseStats, workers: int, lost: str = "lost and replaced") -> str:
    """The line a finished phase leaves; ``lost`` says what became of workers that died."""
    parts = [f"{stats.problems} problems, {stats.solved} solved, {stats.failed} failed"]
    if stats.fallbacks:
        parts.append(f"{stats.fallbacks} solved again from the naive warm start")
    if stats.diverged_warm_starts:
        parts.append(plural(stats.diverged_warm_starts, "diverged warm start"))
    if stats.timeouts:
        parts.append(f"{stats.timeouts} timed out")
    if stats.worker_deaths:
        parts.append(f"{plural(stats.worker_deaths, 'worker')} {lost}")
    parts.append(f"mean {stats.mean_iterations:.1f} iterations")
    parts.append(format_rate(stats.problems, stats.seconds, "problems"))
    parts.append(f"{stats.seconds:.1f} s, {plural(workers, 'worker')}")
    return ", ".join(parts)


def report_phase(label: str, book: PhaseBook, progress: str, verbose: bool) -> None:
    """One line per distinct non-finite diagnosis and one about solver output (or the output)."""
    if progress == "off":
        return
    stats = book.stats
    for count, index, message in stats.non_finite.values():
        x0 = ", ".join(f"{v:.4g}" for v in np.asarray(book.tasks[index].x_init).reshape(-1))
        log_line(
            f"{label}: non-finite values in {plural(count, 'solve')} (first from x0 = [{x0}]): {message}"
        )
    if not stats.with_solver_output:
        return
    if verbose:
        for index, text in book.outputs:
            log_line(f"--- {label}: solver output of problem {index} ---")
            log_line(text.rstrip())
    else:
        solves = plural(stats.with_solver_output, "solve")
        log_line(f"{label}: {solves} printed solver warnings; rerun with --verbose to see them")


def plural(count: int, noun: str) -> str:
    """``count`` and ``noun``, with an s unless there is one."""
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"
