"""The TO phase on Ray actors: the local pool's contract (:class:`~cacto_cli.to.runner.TOPool`) on a
cluster, for ``executor.kind: ray``.

Each actor holds one CPU and the same worker as a local process (the problem built once from the
:class:`~cacto_cli.settings.ProblemSpec`, its optimizer with the byte-budgeted solver cache), kept
for the life of the pool, so across the phases of a training run. The driver sends an actor a call
of ``executor.chunk`` problems (0: sized by the queue and the measured solve time, see
:func:`auto_chunk`), two calls deep so that an actor never waits for the driver. The actor solves a
call's problems in turn on its main thread, starts none after :data:`CALL_SECONDS` (the rest come
back unsolved and are queued again) and returns the call's results in one message: every message
costs the driver and the actor's Ray threads CPU that, on a busy machine, the solves lose
(docs/performance.md). The driver keeps the clock as the local pool does:

- a solve that runs past ``to.max_seconds`` counts as failed with status ``timeout``. A call of one
  problem that runs past it ends its actor (``ray.kill``) and a new actor is started in its place.
  A call of several problems has ``to.max_seconds`` after :data:`CALL_SECONDS` (no problem of it
  starts later); past that its actor is ended and replaced, and the call's problems are sent again
  one per call, so that the problem that is stuck is stuck alone and is the one that times out. A
  solve that ends past ``to.max_seconds`` inside a call counts as a timeout too, as locally;
- an actor that dies (its process killed, its node lost) has its problems resubmitted to the others,
  the problems of the call it was working on one per call (the one it was solving once more, as
  locally), and a replacement is started, which Ray places wherever a CPU is free; the phase line
  counts the loss;
- when no actor is left and none can be started within :data:`REPLACEMENT_SECONDS`, the phase
  raises :class:`~cacto_cli.to.runner.WorkersLost` (training writes a checkpoint and stops);
- ``should_stop`` is polled a few times a second, as locally.

Results and counts come back through the same :class:`~cacto_cli.to.runner.PhaseBook` and progress
output as the local pool's, so a phase gives the same results whichever executor ran it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

from cacto_cli.errors import CactoError, InternalFailure, InvalidArgument, UserInputError
from cacto_cli.progress import PhaseProgress, is_verbose
from cacto_cli.settings import ProblemSpec
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.runner import (
    _WORKER_THREADS,
    TIMEOUT_STATUS,
    WORKER_DIED_STATUS,
    OCPTask,
    PhaseBook,
    PhaseInterrupted,
    PhaseStats,
    WorkersLost,
    _failed_result,
    _Job,
    _keep_freed_memory,
    _Worker,
    phase_summary,
    report_phase,
)

# Calls an actor holds at once: the one it works on and the next.
_DEPTH = 2
MAX_AUTO_CHUNK = 8
#: Seconds after which an actor starts no new problem of a call; what an automatic call aims at.
CALL_SECONDS = 0.5
_POLL_SECONDS = 0.25
# Weight of the latest call in the running estimate of an actor's seconds per problem.
_ESTIMATE_WEIGHT = 0.3
#: Seconds a phase waits for a replacement actor once none is working (a node coming back, an
#: autoscaler adding one) before it gives up with WorkersLost.
REPLACEMENT_SECONDS = 60.0
RAY_EXTRA_HINT = "pip install 'cacto[ray]'"


def ray_module() -> Any:
    """The ``ray`` package, or None when it is not installed."""
    try:
        import ray
    except ImportError:
        return None
    return ray


@contextlib.contextmanager
def _signal_handlers_kept() -> Iterator[None]:
    """Keep the caller's SIGINT and SIGTERM handlers: ``ray.init`` installs its own SIGTERM handler
    (which exits), and training's handler must go on writing a checkpoint first."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            if handler is not None:
                signal.signal(sig, handler)


def _timeout_message(max_seconds: float, what: str) -> str:
    return f"the solve ran past to.max_seconds = {max_seconds:g} s; {what}"


class RayWorker:
    """The body of one Ray actor: the local pool's worker, answering calls of several problems."""

    def __init__(self, spec: ProblemSpec) -> None:
        _keep_freed_memory()
        self.max_seconds = spec.to.max_seconds
        self.error: tuple[int, str] | None = None
        try:
            self.worker: _Worker | None = _Worker(spec)
        except CactoError as exc:
            self.worker, self.error = None, (exc.exit_code, str(exc))
        except Exception as exc:
            self.worker, self.error = None, (1, f"a TO worker failed to build the problem: {exc!r}")

    def ready(self) -> tuple[Any, ...]:
        """("ready", n, m, pid) once the problem is built, ("error", exit code, message) otherwise."""
        if self.worker is None:
            assert self.error is not None
            return ("error", *self.error)
        return ("ready", self.worker.problem.n, self.worker.problem.m, os.getpid())

    def solve(
        self, jobs: list[tuple[int, OCPTask]], with_vx: bool, call_seconds: float
    ) -> tuple[list[tuple[int, SolveResult]], float]:
        """Solve the jobs in turn, starting none once ``call_seconds`` have passed (at least one is
        solved); (index, result) of those solved, in order, and the seconds the call took."""
        worker = self.worker
        assert worker is not None
        n, m = worker.problem.n, worker.problem.m
        started = time.perf_counter()
        answered: list[tuple[int, SolveResult]] = []
        for index, task in jobs:
            if answered and time.perf_counter() - started >= call_seconds:
                break
            begun = time.perf_counter()
            try:
                result = worker.run(task, with_vx)
            except Exception as exc:  # a bug, not a solver failure: report it on the task, keep serving
                result = _failed_result(task, n, m, "Worker_Error", repr(exc))
            took = time.perf_counter() - begun
            if took > self.max_seconds:  # locally its worker would have been ended at the limit
                message = _timeout_message(self.max_seconds, f"it took {took:.1f} s")
                result = _failed_result(task, n, m, TIMEOUT_STATUS, message)
                result.wall_time = self.max_seconds
            answered.append((index, result))
        return answered, time.perf_counter() - started


@dataclass
class _Call:
    """One call in flight on an actor: the reference to its answer and its jobs, in order."""

    ref: Any
    jobs: list[_Job]


@dataclass
class _Actor:
    """One actor as the driver sees it (its head call is being worked on since ``head_started``)."""

    handle: Any
    ready_ref: Any
    ready: bool = False
    pid: int | None = None
    calls: deque[_Call] = field(default_factory=deque)
    head_started: float = 0.0

    def take_jobs(self) -> list[_Job]:
        """Every job the actor holds, in the order it would have solved them; the actor holds none after."""
        jobs = [job for call in self.calls for job in call.jobs]
        self.calls.clear()
        return jobs


def auto_chunk(pending: int, actors: int, seconds_per_problem: float | None = None) -> int:
    """Problems per call when ``executor.chunk`` is 0: a third of each actor's share of the queue,
    between 1 and :data:`MAX_AUTO_CHUNK`, and no more than fill :data:`CALL_SECONDS` at the
    measured ``seconds_per_problem`` (None: not measured yet).

    Each call costs the driver and the actor's Ray threads about a millisecond of CPU, which on a
    busy machine is taken from the solves; calls of several problems share it (docs/performance.md).
    Near the end of a phase the calls shrink to one problem, so no actor sits idle while another
    still holds a queue of its own; slow solves (a second each) go one per call, where a message
    costs nothing against the solve and a stuck problem is noticed after ``to.max_seconds``.
    """
    size = max(1, min(MAX_AUTO_CHUNK, pending // (3 * max(1, actors))))
    if seconds_per_problem is not None and seconds_per_problem > 0:
        size = min(size, max(1, int(CALL_SECONDS / seconds_per_problem)))
    return size


class RayPool:
    """Context manager over ``workers`` Ray actors (0: one per CPU of the cluster) that solve lists of
    OCPTasks, with the contract of :class:`~cacto_cli.to.runner.TOPool`.

    ``address``: ``""`` starts a Ray inside this process (stopped again by :meth:`close`), ``auto`` or
    ``ray://host:port`` joins a running cluster; a process already connected to Ray keeps that
    connection. ``chunk``: problems per call (0: :func:`auto_chunk`).
    """

    def __init__(
        self,
        spec: ProblemSpec,
        workers: int,
        address: str = "",
        chunk: int = 0,
        progress: str = "auto",
        verbose: bool | None = None,
    ) -> None:
        if isinstance(workers, bool) or int(workers) != workers or workers < 0:
            raise InvalidArgument("workers", f"must be >= 0, got {workers}")
        if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 0:
            raise InvalidArgument("chunk", f"must be >= 0, got {chunk}")
        self.spec = spec
        self.workers = int(workers)
        self.address = address
        self.chunk = int(chunk)
        self.progress = progress
        self.verbose = is_verbose() if verbose is None else verbose
        self.max_seconds = spec.to.max_seconds
        self.last_phase = PhaseStats()
        self.n = self.m = 0
        self._ray: Any = None
        self._owns_ray = False
        self._remote_class: Any = None
        self._actors: list[_Actor] = []
        self._seconds_per_problem: float | None = None  # an actor's, measured over the calls
        self._alone: set[int] = set()  # inputs of this phase sent one per call

    # -- life cycle ------------------------------------------------------------------------------
    def __enter__(self) -> RayPool:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(terminate=exc_type is not None)

    def start(self) -> None:
        """Connect to Ray, start the actors and wait until each has built its problem."""
        if self._actors:
            return
        ray = ray_module()
        if ray is None:
            raise UserInputError(f"executor.kind: ray needs Ray, which is not installed: {RAY_EXTRA_HINT}")
        self._ray = ray
        if not ray.is_initialized():
            with _signal_handlers_kept():
                try:
                    ray.init(
                        # "local": a Ray of this command's own; for None, ray.init would join
                        # RAY_ADDRESS or the last cluster started on this machine (anyone's).
                        address=self.address or "local",
                        include_dashboard=False,
                        # The solvers' own output (to.print_level > 0) comes back to this terminal.
                        log_to_driver=self.spec.to.print_level > 0,
                        logging_level="WARNING",
                    )
                except ConnectionError as exc:
                    message = f"executor.address: no Ray cluster at {self.address!r} ({exc})"
                    raise UserInputError(message) from None
            self._owns_ray = True
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if self.workers == 0:
            self.workers = max(cpus, 1)
        if self.workers > cpus:
            self.close(terminate=True)
            raise InvalidArgument(
                "workers", f"{self.workers} Ray actors need {self.workers} CPUs; the cluster has {cpus}"
            )
        self._remote_class = ray.remote(num_cpus=1)(RayWorker)
        try:
            self._actors = [self._new_actor() for _ in range(self.workers)]
            while not all(a.ready for a in self._actors):
                waiting = [a.ready_ref for a in self._actors if not a.ready]
                ray.wait(waiting, num_returns=len(waiting), timeout=_POLL_SECONDS)
                for actor in [a for a in self._actors if not a.ready]:
                    if ray.wait([actor.ready_ref], timeout=0)[0] and not self._take_ready(actor):
                        raise InternalFailure("a TO worker (Ray actor) died while starting")
        except BaseException:
            self.close(terminate=True)
            raise

    def close(self, terminate: bool = False) -> None:
        """End the actors (and the Ray this pool started); ``terminate`` is accepted for the
        contract: an actor is ended at once either way."""
        actors, self._actors = self._actors, []
        ray = self._ray
        if ray is None:
            return
        for actor in actors:
            with contextlib.suppress(Exception):
                ray.kill(actor.handle, no_restart=True)
        if self._owns_ray:
            self._owns_ray = False
            with contextlib.suppress(Exception):
                ray.shutdown()

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the actors that are working (on their nodes)."""
        return [a.pid for a in self._actors if a.ready and a.pid is not None]

    def _new_actor(self) -> _Actor:
        env = {key: value for key, value in _WORKER_THREADS.items() if key not in os.environ}
        handle = self._remote_class.options(runtime_env={"env_vars": env}).remote(self.spec)
        return _Actor(handle, handle.ready.remote())

    def _take_ready(self, actor: _Actor) -> bool:
        """Read an actor's ready answer: True when it works, False when it died; a build error raises."""
        try:
            message = self._ray.get(actor.ready_ref)
        except self._ray.exceptions.RayError:
            return False
        if message[0] == "error":
            _, code, text = message
            raise (UserInputError if code == 2 else InternalFailure)(text)
        _, self.n, self.m, actor.pid = message
        actor.ready = True
        return True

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

        The same contract as :meth:`TOPool.solve_all <cacto_cli.to.runner.TOPool.solve_all>`.
        """
        if not self._actors:
            raise RuntimeError("RayPool.solve_all needs the pool started: use it as a context manager")
        with PhaseProgress(label, len(tasks), self.progress) as bar:
            book = PhaseBook(tasks, fallback, bar)
            self.last_phase = book.stats
            self._alone = set()
            idle_since: float | None = None
            try:
                while not book.done:
                    self._dispatch(book, value_gradients)
                    self._wait_and_read(book)
                    if any(a.ready for a in self._actors):
                        idle_since = None
                    elif idle_since is None:
                        idle_since = time.perf_counter()
                    elif time.perf_counter() - idle_since > REPLACEMENT_SECONDS:
                        raise WorkersLost(
                            f"every TO worker (Ray actor) was lost and none could be started again "
                            f"within {REPLACEMENT_SECONDS:g} s; the TO phase cannot finish"
                        )
                    if should_stop is not None and should_stop():
                        raise PhaseInterrupted(label)
                    bar.tick()
            except BaseException:
                bar.finish(book.stopped_text)
                self.close(terminate=True)
                raise
            book.stats.seconds = bar.elapsed
            deaths = book.stats.worker_deaths
            lost = "lost, its problems resubmitted" if deaths == 1 else "lost, their problems resubmitted"
            bar.finish(phase_summary(book.stats, self.workers, lost))
        report_phase(label, book, self.progress, self.verbose)
        return book.ordered()

    def _dispatch(self, book: PhaseBook, with_vx: bool) -> None:
        for actor in self._actors:
            while actor.ready and len(actor.calls) < _DEPTH and book.pending:
                jobs = self._next_call(book)
                if not actor.calls:
                    actor.head_started = time.perf_counter()
                payload = [(job.index, job.task) for job in jobs]
                ref = actor.handle.solve.remote(payload, with_vx, CALL_SECONDS)
                actor.calls.append(_Call(ref, jobs))

    def _next_call(self, book: PhaseBook) -> list[_Job]:
        """The jobs of the next call, from the head of the queue; a job sent alone goes alone."""
        pending = book.pending
        size = self.chunk or auto_chunk(len(pending), len(self._actors), self._seconds_per_problem)
        jobs = [pending.popleft()]
        if jobs[0].index in self._alone:
            return jobs
        while len(jobs) < size and pending and pending[0].index not in self._alone:
            jobs.append(pending.popleft())
        return jobs

    def _deadline(self, actor: _Actor) -> float:
        """When the actor's head call has run too long: ``to.max_seconds`` for one problem, that
        after :data:`CALL_SECONDS` for several (no problem of the call starts later)."""
        several = len(actor.calls[0].jobs) > 1
        return actor.head_started + self.max_seconds + (CALL_SECONDS if several else 0.0)

    def _wait_and_read(self, book: PhaseBook) -> None:
        """Wait for a call's answer, an actor ready or the next deadline; handle what happened."""
        ray = self._ray
        now = time.perf_counter()
        busy = [a for a in self._actors if a.calls]
        timeout = _POLL_SECONDS
        if busy:
            timeout = max(0.0, min(timeout, *(self._deadline(a) - now for a in busy)))
        waitables = [a.calls[0].ref for a in busy] + [a.ready_ref for a in self._actors if not a.ready]
        done: list[Any] = []
        if waitables:
            done, _ = ray.wait(waitables, num_returns=1, timeout=timeout)
            if done and len(waitables) > 1:  # every other answer already there, in the same look
                done, _ = ray.wait(waitables, num_returns=len(waitables), timeout=0)
        else:
            time.sleep(timeout)
        arrived = set(done)
        for position, actor in enumerate(list(self._actors)):
            if not actor.ready:
                if actor.ready_ref in arrived and not self._take_ready(actor):
                    self._replace(position, actor)  # a replacement that died starting: try another
                continue
            if actor.calls and actor.calls[0].ref in arrived and not self._read(actor, book):
                self._lose(position, actor, book)
        now = time.perf_counter()
        for position, actor in enumerate(list(self._actors)):
            if actor.calls and now > self._deadline(actor):
                self._time_out(position, actor, book)

    def _read(self, actor: _Actor, book: PhaseBook) -> bool:
        """Take the answer to the actor's head call; False when the actor died."""
        ray = self._ray
        call = actor.calls[0]
        try:
            answered, seconds = ray.get(call.ref)
        except ray.exceptions.RayTaskError as exc:
            raise InternalFailure(f"a TO worker (Ray actor) failed: {exc}") from None
        except ray.exceptions.RayError:
            return False  # the call stays with the actor, whose jobs are resubmitted
        actor.calls.popleft()
        actor.head_started = time.perf_counter()
        if not answered or len(answered) > len(call.jobs):
            raise InternalFailure(f"a TO worker answered {len(answered)} of a call of {len(call.jobs)}")
        for job, (index, result) in zip(call.jobs, answered, strict=False):
            if job.index != index:
                raise InternalFailure(f"TO worker answered problem {index}, expected {job.index}")
            book.finish(job, result)
        self._requeue(call.jobs[len(answered) :], book)  # not started within CALL_SECONDS
        per_problem = seconds / len(answered)
        estimate = self._seconds_per_problem
        self._seconds_per_problem = (
            per_problem if estimate is None else estimate + _ESTIMATE_WEIGHT * (per_problem - estimate)
        )
        return True

    def _replace(self, position: int, old: _Actor) -> None:
        """End an actor and start a new one in its place (Ray places it where a CPU is free)."""
        with contextlib.suppress(Exception):
            self._ray.kill(old.handle, no_restart=True)
        self._actors[position] = self._new_actor()

    def _requeue(self, jobs: list[_Job], book: PhaseBook) -> None:
        for job in reversed(jobs):
            book.pending.appendleft(job)

    def _split(self, jobs: list[_Job], rest: list[_Job], book: PhaseBook) -> None:
        """Queue a call's jobs again, each to be sent alone (which of them held the actor is not
        known), and ahead of ``rest``, the actor's other jobs."""
        self._alone.update(job.index for job in jobs)
        self._requeue(jobs + rest, book)

    def _time_out(self, position: int, actor: _Actor, book: PhaseBook) -> None:
        head = actor.calls[0].jobs
        jobs = actor.take_jobs()
        self._replace(position, actor)
        if len(head) > 1:  # one of them is stuck: each again alone, so that it times out alone
            self._split(head, jobs[len(head) :], book)
            return
        job = jobs[0]
        self._requeue(jobs[1:], book)
        message = _timeout_message(self.max_seconds, "its worker was ended")
        result = _failed_result(job.task, self.n, self.m, TIMEOUT_STATUS, message)
        result.wall_time = self.max_seconds
        book.finish(job, result)

    def _lose(self, position: int, actor: _Actor, book: PhaseBook) -> None:
        """An actor died mid-phase: its problems go back to the queue, a replacement is started."""
        stats = book.stats
        stats.worker_deaths += 1
        if stats.worker_deaths > 2 * self.workers + 2:
            raise WorkersLost(
                f"TO workers (Ray actors) died {stats.worker_deaths} times in one phase; the TO phase "
                "cannot finish"
            )
        head = actor.calls[0].jobs if actor.calls else []
        jobs = actor.take_jobs()
        self._replace(position, actor)
        if not jobs:
            return
        if len(head) > 1:  # which of them it was solving is not known: each again alone
            self._split(head, jobs[len(head) :], book)
            return
        job, rest = jobs[0], jobs[1:]
        self._requeue(rest, book)
        job.deaths += 1
        if job.deaths < 2:
            book.pending.appendleft(job)  # once more: the actor may have been lost with its node
            return
        message = "a TO worker died twice while solving this problem"
        book.finish(job, _failed_result(job.task, self.n, self.m, WORKER_DIED_STATUS, message))
