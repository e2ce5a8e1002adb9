"""The TO phase: many OCPs solved on worker processes, results back in input order.

Every solve runs in a spawned worker process, even with one worker, because a solver stuck inside
its C code (fatrop started from a NaN cost never returned) can only be stopped by ending its
process. The parent hands each worker one task at a time plus one queued (to hide the round trip)
and keeps the clock:

- a solve that runs past ``to.max_seconds`` ends its worker (SIGKILL), counts as failed with status
  ``timeout``, and a fresh worker takes the worker's place;
- with ``fallback=True`` a task whose warm start failed (diverged rollout, failed solve, timeout) is
  solved again from the naive warm start, and that result is the task's;
- a worker that dies (killed, out of memory) has its task resubmitted once;
- ``should_stop`` is polled a few times a second, so Ctrl-C and SIGTERM end a phase within a second
  whatever the solvers are doing (the workers are killed, :class:`PhaseInterrupted` is raised).

Each worker gets a :class:`~cacto_cli.settings.ProblemSpec` (the system and cost plugins with their
options, and the TO settings: plain data), builds those two plugins and nothing else, and keeps its
own :class:`TrajectoryOptimizer` with its byte-budgeted solver cache for the life of the pool. Workers
die with the parent (``PR_SET_PDEATHSIG`` on Linux; elsewhere when their pipe closes). The 'spawn'
start method keeps them clean of the parent's threads (torch, BLAS), which 'fork' would copy in an
undefined state.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import multiprocessing
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from types import TracebackType
from typing import Any

import numpy as np

from cacto_cli.building import build_cost, build_system, spec_system_and_task
from cacto_cli.errors import CactoError, InternalFailure, UserInputError, WarmStartError
from cacto_cli.plugins import plugin_index
from cacto_cli.problem import OptimalControlProblem, rollout_naive
from cacto_cli.progress import PhaseProgress, format_rate, is_verbose, log_line
from cacto_cli.settings import ProblemSpec, check_workers
from cacto_cli.to.diagnostics import NativeOutputCapture, non_finite_location, reported_non_finite
from cacto_cli.to.engine import SolveResult, TrajectoryOptimizer
from cacto_cli.to.value_gradient import value_gradient
from cacto_cli.to.warm_start import warm_start_divergence

TIMEOUT_STATUS = "timeout"
DIVERGED_STATUS = "Diverged_Warm_Start"
NON_FINITE_STATUS = "Non_Finite_Warm_Start"
WORKER_DIED_STATUS = "Worker_Died"
# Tasks a worker holds at once: the one it solves and the next, so it never waits for the parent.
_DEPTH = 2
# Seconds between checks of the clock and of ``should_stop`` while no result arrives.
_POLL_SECONDS = 0.25


@dataclass
class OCPTask:
    """One problem: initial state, horizon, optional warm start.

    ``t0_step`` is the step of the horizon the problem starts at (its time is ``t0_step``·dt; the
    solve itself does not depend on it, the records of training do), ``point`` an id the caller gives
    (e.g. a grid point's index) that comes back on the result.
    """

    x_init: np.ndarray
    horizon: int
    warm_states: np.ndarray | None = None
    warm_controls: np.ndarray | None = None
    t0_step: int = 0
    point: int | None = None

    @property
    def has_warm_start(self) -> bool:
        """Whether the task brings its own warm start (the naive one otherwise)."""
        return self.warm_states is not None or self.warm_controls is not None

    def naive(self) -> OCPTask:
        """The same problem with the naive warm start."""
        return OCPTask(self.x_init, self.horizon, t0_step=self.t0_step, point=self.point)


class PhaseInterrupted(Exception):
    """``should_stop`` asked to end a phase; its workers were killed and its results dropped."""


class WorkersLost(InternalFailure):
    """The workers of a phase are gone (killed, out of memory, their nodes lost) and no replacement
    can take over: the phase cannot finish; training writes a checkpoint and says how to resume."""


@dataclass
class PhaseStats:
    """What happened in one :meth:`TOPool.solve_all` call besides the results themselves."""

    problems: int = 0
    solved: int = 0
    failed: int = 0
    fallbacks: int = 0  # tasks solved again from the naive warm start
    timeouts: int = 0  # solves ended at to.max_seconds (first attempts and fallbacks)
    diverged_warm_starts: int = 0
    worker_deaths: int = 0
    with_solver_output: int = 0  # solves that printed something (warnings, NaN reports)
    # plugin function -> [solves, first task, its diagnosis]
    non_finite: dict[str, list[Any]] = field(default_factory=dict)
    iterations: int = 0
    seconds: float = 0.0

    @property
    def mean_iterations(self) -> float:
        """Mean solver iterations of the solved problems."""
        return self.iterations / self.solved if self.solved else 0.0


# --------------------------------------------------------------------------------------------------
# The worker process


def _failed_result(task: OCPTask, n: int, m: int, status: str, message: str) -> SolveResult:
    horizon = int(task.horizon)
    return SolveResult(
        x_init=np.asarray(task.x_init, dtype=float).reshape(-1),
        horizon=horizon,
        states=np.full((horizon + 1, n), np.nan),
        controls=np.full((horizon, m), np.nan),
        node_costs=np.full(horizon + 1, np.nan),
        total_cost=math.nan,
        success=False,
        status=status,
        iterations=0,
        wall_time=0.0,
        message=message,
        point=task.point,
    )


class _Worker:
    """What one process keeps between tasks: the problem and its optimizer with cached solvers."""

    def __init__(self, spec: ProblemSpec, source: str = "<resolved config>") -> None:
        # Only the two plugins of the problem are built (the parent has checked every plugin).
        plugins = plugin_index()
        choice, task = spec_system_and_task(spec.system, getattr(spec, "task", None), plugins, source)
        system = build_system(choice, plugins, source, task, notices=False)
        cost = build_cost(spec.cost, system, plugins, source)
        self.problem = OptimalControlProblem(system, cost)
        to = spec.to
        self.optimizer = TrajectoryOptimizer(self.problem, to)
        self.warm_start_limit = to.warm_start_limit
        # With print_level > 0 the user asked for the solver's own output: leave it alone.
        self.capture = NativeOutputCapture() if to.print_level == 0 else None
        self.owners = {
            "system": f"system {system.name!r} ({plugins.systems[spec.system.name].module})",
            "cost": f"cost {cost.name!r} ({plugins.costs[spec.cost.name].module})",
        }

    def run(self, task: OCPTask, with_value_gradient: bool) -> SolveResult:
        """Solve one task (value gradient on success); every failure comes back as a result.

        Before the solver starts, a given warm start is checked for divergence and every warm start
        for non-finite plugin values along it: fatrop started from a NaN cost never returned.
        """
        problem = self.problem
        horizon = int(task.horizon)
        naive_states, naive_controls = rollout_naive(task.x_init, horizon, problem.m)
        states = naive_states if task.warm_states is None else np.asarray(task.warm_states, dtype=float)
        controls = (
            naive_controls if task.warm_controls is None else np.asarray(task.warm_controls, dtype=float)
        )
        shapes_ok = states.shape == (horizon + 1, problem.n) and controls.shape == (horizon, problem.m)
        if task.has_warm_start and shapes_ok:
            reason = warm_start_divergence(problem.system, states, controls, self.warm_start_limit)
            if reason is not None:
                result = _failed_result(task, problem.n, problem.m, DIVERGED_STATUS, reason)
                result.diverged_warm_start = True
                return result
        if shapes_ok:
            found = non_finite_location(problem, states, controls, derivatives=False)
            if found is not None:
                result = _failed_result(task, problem.n, problem.m, NON_FINITE_STATUS, found[1])
                result.diagnosis = f"{self.owners[found[0]]}: {found[1]} (the warm start)"
                return result
        capture = self.capture.capture() if self.capture is not None else contextlib.nullcontext()
        with capture:
            try:
                result = self.optimizer.solve(task.x_init, horizon, task.warm_states, task.warm_controls)
                if with_value_gradient and result.success:
                    started = time.perf_counter()
                    result.value_gradient = value_gradient(problem, result.states, result.controls)
                    result.value_gradient_time = time.perf_counter() - started
            except WarmStartError as exc:  # a malformed warm start fails this task only
                result = _failed_result(task, problem.n, problem.m, "Invalid_Warm_Start", str(exc))
        if self.capture is not None:
            result.solver_output = self.capture.text
        result.point = task.point
        if not result.success or "NaN" in result.solver_output or "Inf" in result.solver_output:
            result.diagnosis = self._diagnose(result)
        return result

    def _diagnose(self, result: SolveResult) -> str:
        """Where the plugin's functions (values or derivatives) are not finite at the returned
        iterate, or else what CasADi reported; '' when neither says anything."""
        found = non_finite_location(self.problem, result.states, result.controls)
        found = found or reported_non_finite(result.solver_output)
        if found is None:
            return ""
        owner, words = found
        return f"{self.owners[owner]}: {words}"


def _die_with_parent(parent_pid: int) -> None:
    """Have the kernel kill this process when the parent dies, even inside a solve (Linux)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            pr_set_pdeathsig = 1
            ctypes.CDLL("libc.so.6").prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the line above took effect
        os._exit(0)


def _keep_freed_memory() -> None:
    """Let glibc keep freed blocks: MUMPS allocates and frees its workspace at every factorization,
    which by default goes back to the kernel and is page-faulted in again each time."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc (e.g. musl): leave the allocator alone
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024)
    libc.mallopt(m_trim_threshold, 256 * 1024 * 1024)


def _worker_main(conn: Connection, spec: ProblemSpec, parent_pid: int) -> None:
    """A worker process: build, say ready, then solve (index, task, with_vx) messages until None."""
    # Ctrl-C reaches the whole process group; the parent decides how to stop, so a worker must not
    # die of it mid-task.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    _keep_freed_memory()
    try:
        worker = _Worker(spec)
    except CactoError as exc:
        conn.send(("error", exc.exit_code, str(exc)))
        return
    except Exception as exc:
        conn.send(("error", 1, f"a TO worker failed to build the problem: {exc!r}"))
        return
    conn.send(("ready", worker.problem.n, worker.problem.m))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message is None:
            return
        index, task, with_vx = message
        try:
            result = worker.run(task, with_vx)
        except Exception as exc:  # a bug, not a solver failure: report it on the task, keep serving
            result = _failed_result(task, worker.problem.n, worker.problem.m, "Worker_Error", repr(exc))
        conn.send(("result", index, result))


# --------------------------------------------------------------------------------------------------
# The parent side

# One BLAS/OpenMP thread per worker: the workers already fill the cores, and MUMPS' fronts are far too
# small for threads to pay off (idle BLAS threads spin and steal the other workers' cores).
_WORKER_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextmanager
def _worker_environment() -> Iterator[None]:
    """Thread limits in the environment the spawned workers inherit (user settings win)."""
    saved: dict[str, str | None] = {key: os.environ.get(key) for key in _WORKER_THREADS}
    for key, value in _WORKER_THREADS.items():
        os.environ.setdefault(key, value)
    try:
        yield
    finally:
        for key, previous in saved.items():
            if previous is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = previous


@dataclass
class _Job:
    """A task in flight: which input it answers and which attempt this is."""

    index: int
    task: OCPTask
    first: SolveResult | None = None  # the failed warm-started attempt, when this is the fallback
    deaths: int = 0  # how often a worker died while solving it


class PhaseBook:
    """What one phase keeps whatever the executor: the queue, the results by input index, the counts,
    the solvers' output; :meth:`finish` takes a job's result (a failed warm start may queue its
    fallback) and advances ``bar``."""

    def __init__(self, tasks: Sequence[OCPTask], fallback: bool, bar: PhaseProgress) -> None:
        self.tasks = tasks
        self.fallback = fallback
        self.bar = bar
        self.stats = PhaseStats(problems=len(tasks))
        self.results: list[SolveResult | None] = [None] * len(tasks)
        self.pending: deque[_Job] = deque(_Job(i, task) for i, task in enumerate(tasks))
        self.outputs: list[tuple[int, str]] = []

    @property
    def done(self) -> bool:
        """Every task has its result."""
        return self.stats.solved + self.stats.failed >= self.stats.problems

    @property
    def stopped_text(self) -> str:
        """The phase line of a phase that ended early."""
        return f"stopped after {self.stats.solved + self.stats.failed} of {self.stats.problems} problems"

    def finish(self, job: _Job, result: SolveResult) -> None:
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
        if not result.success and self.fallback and job.first is None and job.task.has_warm_start:
            stats.fallbacks += 1
            self.pending.appendleft(_Job(job.index, job.task.naive(), first=result))
            return
        if job.first is not None:
            result.fallback = True
            result.first_status = job.first.status
            result.diverged_warm_start = job.first.diverged_warm_start
        self.results[job.index] = result
        if result.success:
            stats.solved += 1
            stats.iterations += result.iterations
        else:
            stats.failed += 1
        self.bar.advance(1, phase_info(stats, self.bar.elapsed))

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
        parts.append(_plural(stats.diverged_warm_starts, "diverged warm start"))
    if stats.timeouts:
        parts.append(f"{stats.timeouts} timed out")
    if stats.worker_deaths:
        parts.append(f"{_plural(stats.worker_deaths, 'worker')} {lost}")
    parts.append(f"mean {stats.mean_iterations:.1f} iterations")
    parts.append(format_rate(stats.problems, stats.seconds, "problems"))
    parts.append(f"{stats.seconds:.1f} s, {_plural(workers, 'worker')}")
    return ", ".join(parts)


def report_phase(label: str, book: PhaseBook, progress: str, verbose: bool) -> None:
    """One line per distinct non-finite diagnosis and one about solver output (or the output)."""
    if progress == "off":
        return
    stats = book.stats
    for count, index, message in stats.non_finite.values():
        x0 = ", ".join(f"{v:.4g}" for v in np.asarray(book.tasks[index].x_init).reshape(-1))
        log_line(
            f"{label}: non-finite values in {_plural(count, 'solve')} (first from x0 = [{x0}]): {message}"
        )
    if not stats.with_solver_output:
        return
    if verbose:
        for index, text in book.outputs:
            log_line(f"--- {label}: solver output of problem {index} ---")
            log_line(text.rstrip())
    else:
        solves = _plural(stats.with_solver_output, "solve")
        log_line(f"{label}: {solves} printed solver warnings; rerun with --verbose to see them")


class _Process:
    """One worker process and the jobs it holds (the head is being solved since ``head_started``)."""

    def __init__(self, context: Any, spec: ProblemSpec) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(
            target=_worker_main, args=(child, spec, os.getpid()), daemon=True, name="cacto-to-worker"
        )
        with _worker_environment():
            self.process.start()
        child.close()
        self.ready = False
        self.jobs: deque[_Job] = deque()
        self.head_started = 0.0

    def send(self, job: _Job, with_vx: bool) -> None:
        if not self.jobs:
            self.head_started = time.perf_counter()
        self.jobs.append(job)
        self.conn.send((job.index, job.task, with_vx))

    def kill(self) -> None:
        with contextlib.suppress(Exception):
            self.process.kill()
        self.process.join(timeout=5)
        self.conn.close()

    def stop(self) -> None:
        """Ask the worker to exit, kill it if it does not within a few seconds."""
        with contextlib.suppress(Exception):
            self.conn.send(None)
        self.process.join(timeout=3)
        self.kill()


class TOPool:
    """Context manager over ``workers`` worker processes (0: one per CPU) that solve lists of OCPTasks.

    ``verbose`` prints what the solvers printed after each phase (otherwise counted and summarized);
    None follows :func:`cacto_cli.progress.is_verbose`, which the commands' ``--verbose`` sets.
    """

    def __init__(
        self,
        spec: ProblemSpec,
        workers: int,
        progress: str = "auto",
        verbose: bool | None = None,
    ) -> None:
        self.spec = spec
        self.workers = check_workers(workers) if workers != 0 else os.cpu_count() or 1
        self.progress = progress
        self.verbose = is_verbose() if verbose is None else verbose
        self.max_seconds = spec.to.max_seconds
        self.last_phase = PhaseStats()
        self.n = self.m = 0  # the problem's dimensions, as the first worker reports them
        self._context = multiprocessing.get_context("spawn")
        self._processes: list[_Process] = []

    # -- life cycle ------------------------------------------------------------------------------
    def __enter__(self) -> TOPool:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(terminate=exc_type is not None)

    def start(self) -> None:
        """Start the workers and wait until each has built its problem (errors surface here)."""
        if self._processes:
            return
        self._processes = [_Process(self._context, self.spec) for _ in range(self.workers)]
        try:
            while not all(p.ready for p in self._processes):
                self._wait_and_read(deque(), None, None)
        except BaseException:
            self.close(terminate=True)
            raise

    def close(self, terminate: bool = False) -> None:
        """Stop the workers (killed at once when ``terminate``, e.g. after an error or a signal)."""
        processes, self._processes = self._processes, []
        for process in processes:
            if terminate:
                process.kill()
            else:
                process.stop()

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the current workers."""
        return [p.process.pid for p in self._processes if p.process.pid is not None]

    # -- solving ---------------------------------------------------------------------------------
    def solve_all(
        self,
        tasks: Sequence[OCPTask],
        value_gradients: bool = True,
        label: str = "TO",
        fallback: bool = False,
        should_stop: Callable[[], bool] | None = None,
    ) -> list[SolveResult]:
        """Solve every task; results in input order, V_x attached as ``value_gradient`` on success.

        ``fallback``: a warm-started task that fails is solved again from the naive warm start.
        ``should_stop``: polled while waiting; when it returns True the workers are killed and
        :class:`PhaseInterrupted` is raised. Counts of the call are in :attr:`last_phase`.
        """
        if not self._processes:
            raise RuntimeError("TOPool.solve_all needs the pool started: use it as a context manager")
        with PhaseProgress(label, len(tasks), self.progress) as bar:
            book = PhaseBook(tasks, fallback, bar)
            self.last_phase = book.stats
            try:
                while not book.done:
                    self._dispatch(book.pending, value_gradients)
                    self._wait_and_read(book.pending, book.finish, book.stats)
                    if should_stop is not None and should_stop():
                        raise PhaseInterrupted(label)
                    bar.tick()
            except BaseException:
                bar.finish(book.stopped_text)
                self.close(terminate=True)
                raise
            book.stats.seconds = bar.elapsed
            bar.finish(phase_summary(book.stats, self.workers))
        report_phase(label, book, self.progress, self.verbose)
        return book.ordered()

    def _dispatch(self, pending: deque[_Job], with_vx: bool) -> None:
        for process in self._processes:
            while process.ready and len(process.jobs) < _DEPTH and pending:
                process.send(pending.popleft(), with_vx)

    def _wait_and_read(
        self,
        pending: deque[_Job],
        finish: Callable[[_Job, SolveResult], None] | None,
        stats: PhaseStats | None,
    ) -> None:
        """Wait for messages, a dead worker or the next deadline; handle what happened."""
        now = time.perf_counter()
        busy = [p for p in self._processes if p.jobs]
        timeout = _POLL_SECONDS
        if busy:
            timeout = max(0.0, min(timeout, *(p.head_started + self.max_seconds - now for p in busy)))
        handles: list[Any] = [p.conn for p in self._processes] + [p.process.sentinel for p in self._processes]
        ready = set(wait(handles, timeout))
        for position, process in enumerate(list(self._processes)):
            alive = True
            if process.conn in ready:
                alive = self._read(process, finish)
            if alive and process.process.sentinel in ready and not process.conn.poll():
                alive = False
            if not alive:
                self._replace_dead(position, process, pending, finish, stats)
        now = time.perf_counter()
        for position, process in enumerate(list(self._processes)):
            if process.jobs and now - process.head_started > self.max_seconds:
                self._time_out(position, process, pending, finish)

    def _read(self, process: _Process, finish: Callable[[_Job, SolveResult], None] | None) -> bool:
        """Read every waiting message of a worker; False when its pipe is closed (it died)."""
        try:
            while process.conn.poll():
                message = process.conn.recv()
                if message[0] == "ready":
                    process.ready = True
                    self.n, self.m = message[1], message[2]
                elif message[0] == "error":
                    _, code, text = message
                    error = UserInputError if code == 2 else InternalFailure
                    raise error(text)
                else:
                    _, index, result = message
                    job = process.jobs.popleft()
                    if job.index != index:
                        raise InternalFailure(f"TO worker answered problem {index}, expected {job.index}")
                    process.head_started = time.perf_counter()
                    if finish is not None:
                        finish(job, result)
        except (EOFError, OSError):
            return False
        return True

    def _respawn(self, position: int, old: _Process, pending: deque[_Job]) -> None:
        """Put the old worker's queued jobs back and a fresh worker in its place."""
        for job in reversed(old.jobs):
            pending.appendleft(job)
        old.jobs.clear()
        old.kill()
        self._processes[position] = _Process(self._context, self.spec)

    def _time_out(
        self,
        position: int,
        process: _Process,
        pending: deque[_Job],
        finish: Callable[[_Job, SolveResult], None] | None,
    ) -> None:
        job = process.jobs.popleft()
        self._respawn(position, process, pending)
        message = f"the solve ran past to.max_seconds = {self.max_seconds:g} s; its worker was ended"
        result = _failed_result(job.task, self.n, self.m, TIMEOUT_STATUS, message)
        result.wall_time = self.max_seconds
        if finish is not None:
            finish(job, result)

    def _replace_dead(
        self,
        position: int,
        process: _Process,
        pending: deque[_Job],
        finish: Callable[[_Job, SolveResult], None] | None,
        stats: PhaseStats | None,
    ) -> None:
        if not process.ready:
            # A worker that dies while building its problem would die again: nothing to retry.
            process.kill()
            raise InternalFailure(
                f"a TO worker process exited while starting (exit code {process.process.exitcode})"
            )
        if stats is not None:
            stats.worker_deaths += 1
            if stats.worker_deaths > 2 * self.workers + 2:
                raise WorkersLost(
                    f"TO worker processes died {stats.worker_deaths} times in one phase (killed or out "
                    "of memory); the TO phase cannot finish"
                )
        job = process.jobs.popleft() if process.jobs else None
        self._respawn(position, process, pending)
        if job is None:
            return
        job.deaths += 1
        if job.deaths < 2:
            pending.appendleft(job)  # once more: the worker may have been killed from outside
            return
        message = "a TO worker process died twice while solving this problem"
        result = _failed_result(job.task, self.n, self.m, WORKER_DIED_STATUS, message)
        if finish is not None:
            finish(job, result)


def _plural(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"
