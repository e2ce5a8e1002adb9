"""The executor contract in code: :class:`Executor` runs a TO phase (``solve_all``) over workers that a
subclass starts, sends problems to, hears from and ends (docs/executors.md).

The base class owns everything a phase means whatever runs the solves: the queue and the results
in input order (:class:`~cacto_cli.to.phase.PhaseBook`), calls of one or several problems (chunking,
two calls deep per worker so a worker never waits for the driver), the clock (a call past its
deadline ends its worker: a problem alone times out, the problems of a call of several are sent
again one per call, so the stuck one is stuck alone), the retry policy of
:mod:`cacto_cli.to.retry` (the naive fallback, a problem resubmitted once after its worker died,
the phase's budget of deaths), a stall (no worker working for :attr:`Executor.replacement_seconds`),
``should_stop`` polled a few times a second, and the phase's lines.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import Any, Generic, TypeVar

from cacto_cli.errors import InternalFailure
from cacto_cli.progress import PhaseProgress, is_verbose
from cacto_cli.settings import ProblemSpec
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.phase import PhaseBook, ResultCallback, phase_summary, report_phase
from cacto_cli.to.retry import death_budget, resubmit_after_death
from cacto_cli.to.slots import Answer, Call, Event, Ready, SlotT
from cacto_cli.to.tasks import (
    TIMEOUT_STATUS,
    WORKER_DIED_STATUS,
    Job,
    OCPTask,
    PhaseInterrupted,
    PhaseStats,
    WorkersLost,
    failed_result,
    timeout_message,
)

# Calls a worker holds at once: the one it works on and the next, so it never waits for the driver.
DEPTH = 2
# Seconds between checks of the clock and of ``should_stop`` while nothing arrives.
POLL_SECONDS = 0.25
# Weight of the latest call in the running estimate of a worker's seconds per problem.
ESTIMATE_WEIGHT = 0.3


ExecutorT = TypeVar("ExecutorT", bound="Executor[Any]")


class Executor(ABC, Generic[SlotT]):
    """Context manager over ``workers`` workers that solve lists of :class:`OCPTask`.

    A subclass implements :meth:`launch`, :meth:`submit`, :meth:`collect`, :meth:`end` and
    :meth:`shutdown` (and :meth:`connect` when workers need something started first); everything
    else, :meth:`solve_all` above all, is this class's.

    ``verbose`` prints what the solvers printed after each phase (otherwise counted and summarized);
    None follows :func:`cacto_cli.progress.is_verbose`, which the commands' ``--verbose`` sets.
    """

    #: What the messages call one worker.
    worker_noun = "TO worker"
    #: What the phase's line says of workers that died (one, several).
    lost_text: tuple[str, str] = ("lost and replaced", "lost and replaced")
    #: The message of WorkersLost when the deaths exceed the budget ({deaths}: how many).
    deaths_text = "TO workers died {deaths} times in one phase; the TO phase cannot finish"
    #: The message of a problem under which two workers died.
    died_twice_text = "a TO worker died twice while solving this problem"
    #: Whether a worker that fails while starting during a phase is replaced (else the phase fails).
    replace_failed_starts = False

    def __init__(self, spec: ProblemSpec, workers: int, progress: str, verbose: bool | None) -> None:
        self.spec = spec
        self.workers = workers
        self.progress = progress
        self.verbose = is_verbose() if verbose is None else verbose
        self.max_seconds = spec.to.seconds_limit
        self.last_phase = PhaseStats()
        self.n = self.m = 0  # the problem's dimensions, as the first worker reports them
        self._slots: list[SlotT] = []
        self._seconds_per_problem: float | None = None  # a worker's, measured over the calls
        self._alone: set[int] = set()  # inputs of this phase sent one per call

    # -- what an executor implements ---------------------------------------------------------------
    def connect(self) -> None:
        """Prepare to start workers (e.g. join a cluster; may settle :attr:`workers`)."""

    @abstractmethod
    def launch(self) -> SlotT:
        """Start one worker without waiting for it; it reports :class:`Ready` (or :class:`Died`)."""

    @abstractmethod
    def submit(self, slot: SlotT, jobs: list[Job], with_vx: bool) -> Any:
        """Send a ready worker a call of ``jobs``; what comes back is kept as the call's ``ref``."""

    @abstractmethod
    def collect(self, timeout: float) -> Iterator[Event[SlotT]]:
        """Wait up to ``timeout`` seconds for news of the workers, then say what happened, worker by
        worker in their order: an answer is only ever to the worker's head call."""

    @abstractmethod
    def end(self, slot: SlotT) -> None:
        """End one worker at once (it is stuck, dead or failed)."""

    @abstractmethod
    def shutdown(self, slots: list[SlotT], terminate: bool) -> None:
        """End the workers (at once when ``terminate``) and whatever :meth:`connect` started."""

    def chunk_size(self, pending: int) -> int:
        """Problems in the next call with ``pending`` queued (one unless an executor batches)."""
        return 1

    @property
    def call_seconds(self) -> float:
        """Seconds after which a worker starts no new problem of a call (a call's extra deadline)."""
        return 0.0

    @property
    def replacement_seconds(self) -> float | None:
        """Seconds a phase waits for a worker to work again once none does (None: no limit)."""
        return None

    def start_failure(self, slot: SlotT) -> str:
        """The message when a worker failed while starting."""
        return f"a {self.worker_noun} died while starting"

    # -- life cycle ------------------------------------------------------------------------------
    def __enter__(self: ExecutorT) -> ExecutorT:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(terminate=exc_type is not None)

    def start(self) -> None:
        """Start the workers and wait until each has built its problem (errors surface here)."""
        if self._slots:
            return
        self.connect()
        try:
            self._slots = [self.launch() for _ in range(self.workers)]
            while not all(slot.ready for slot in self._slots):
                self._wait_and_read(None)
        except BaseException:
            self.close(terminate=True)
            raise

    def close(self, terminate: bool = False) -> None:
        """Stop the workers (ended at once when ``terminate``, e.g. after an error or a signal)."""
        slots, self._slots = self._slots, []
        self.shutdown(slots, terminate)

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the workers that are working (on their nodes)."""
        return [s.pid for s in self._slots if s.ready and s.pid is not None]

    # -- solving ---------------------------------------------------------------------------------
    def solve_all(
        self,
        tasks: Sequence[OCPTask],
        value_gradients: bool = True,
        label: str = "TO",
        fallback: bool = False,
        should_stop: Callable[[], bool] | None = None,
        on_result: ResultCallback | None = None,
    ) -> list[SolveResult]:
        """Solve every task; results in input order, V_x attached as ``value_gradient`` on success.

        ``fallback``: a warm-started task that fails is solved again from the naive warm start.
        ``should_stop``: polled while waiting; when it returns True the workers are killed and
        :class:`PhaseInterrupted` is raised. ``on_result(index, result, final)``: called in this
        process as each attempt finishes (``final`` False for a failed attempt whose fallback is
        queued). Counts of the call are in :attr:`last_phase`.
        """
        if not self._slots:
            name = type(self).__name__
            raise RuntimeError(f"{name}.solve_all needs the pool started: use it as a context manager")
        with PhaseProgress(label, len(tasks), self.progress) as bar:
            book = PhaseBook(tasks, fallback, bar, on_result)
            self.last_phase = book.stats
            self._alone = set()
            idle_since: float | None = None
            try:
                while not book.done:
                    self._dispatch(book, value_gradients)
                    self._wait_and_read(book)
                    idle_since = self._check_stall(idle_since)
                    if should_stop is not None and should_stop():
                        raise PhaseInterrupted(label)
                    bar.tick()
            except BaseException:
                bar.finish(book.stopped_text)
                self.close(terminate=True)
                raise
            book.stats.seconds = bar.elapsed
            lost = self.lost_text[0 if book.stats.worker_deaths == 1 else 1]
            bar.finish(phase_summary(book.stats, self.workers, lost))
        report_phase(label, book, self.progress, self.verbose)
        return book.ordered()

    def _check_stall(self, idle_since: float | None) -> float | None:
        """When no worker has worked since; WorkersLost once that is longer than the limit."""
        limit = self.replacement_seconds
        if limit is None or any(slot.ready for slot in self._slots):
            return None
        now = time.perf_counter()
        if idle_since is None:
            return now
        if now - idle_since > limit:
            raise WorkersLost(
                f"every {self.worker_noun} was lost and none could be started again within {limit:g} s; "
                "the TO phase cannot finish"
            )
        return idle_since

    def _dispatch(self, book: PhaseBook, with_vx: bool) -> None:
        for slot in self._slots:
            while slot.ready and len(slot.calls) < DEPTH and book.pending:
                jobs = self._next_call(book)
                if not slot.calls:
                    slot.head_started = time.perf_counter()
                slot.calls.append(Call(self.submit(slot, jobs, with_vx), jobs))

    def _next_call(self, book: PhaseBook) -> list[Job]:
        """The jobs of the next call, from the head of the queue; a job sent alone goes alone."""
        pending = book.pending
        size = self.chunk_size(len(pending))
        jobs = [pending.popleft()]
        if jobs[0].index in self._alone:
            return jobs
        while len(jobs) < size and pending and pending[0].index not in self._alone:
            jobs.append(pending.popleft())
        return jobs

    def _deadline(self, slot: SlotT) -> float:
        """When the worker's head call has run too long: ``to.max_seconds`` for one problem, that
        after :attr:`call_seconds` for several (no problem of the call starts later)."""
        several = len(slot.calls[0].jobs) > 1
        return slot.head_started + self.max_seconds + (self.call_seconds if several else 0.0)

    def _wait_and_read(self, book: PhaseBook | None) -> None:
        """Wait for news, a worker ready or the next deadline; handle what happened (``book``:
        the phase, None while starting)."""
        now = time.perf_counter()
        busy = [slot for slot in self._slots if slot.calls]
        timeout = POLL_SECONDS
        if busy:
            timeout = max(0.0, min(timeout, *(self._deadline(slot) - now for slot in busy)))
        for event in self.collect(timeout):
            position = self._position(event.slot)
            if position is None:  # replaced already
                continue
            if isinstance(event, Ready):
                self._ready(event)
            elif isinstance(event, Answer):
                assert book is not None, "an answer while the workers start"
                self._answer(event, book)
            else:
                self._died(position, event.slot, book)
        now = time.perf_counter()
        for position, slot in enumerate(list(self._slots)):
            if slot.calls and now > self._deadline(slot):
                assert book is not None
                self._time_out(position, slot, book)

    def _position(self, slot: SlotT) -> int | None:
        for position, held in enumerate(self._slots):
            if held is slot:
                return position
        return None

    def _ready(self, event: Ready[SlotT]) -> None:
        slot = event.slot
        slot.ready = True
        if event.pid is not None:
            slot.pid = event.pid
        self.n, self.m = event.n, event.m

    def _answer(self, event: Answer[SlotT], book: PhaseBook) -> None:
        """Take the answer to a worker's head call."""
        slot, answered = event.slot, event.answered
        call = slot.calls.popleft()
        slot.head_started = time.perf_counter()
        if not answered or len(answered) > len(call.jobs):
            raise InternalFailure(f"a TO worker answered {len(answered)} of a call of {len(call.jobs)}")
        for job, (index, result) in zip(call.jobs, answered, strict=False):
            if job.index != index:
                raise InternalFailure(f"TO worker answered problem {index}, expected {job.index}")
            book.finish(job, result)
        book.requeue(call.jobs[len(answered) :])  # not started within call_seconds
        if event.seconds is not None:
            per_problem = event.seconds / len(answered)
            estimate = self._seconds_per_problem
            self._seconds_per_problem = (
                per_problem if estimate is None else estimate + ESTIMATE_WEIGHT * (per_problem - estimate)
            )

    def _replace(self, position: int, old: SlotT) -> None:
        """End a worker and start a new one in its place."""
        self.end(old)
        self._slots[position] = self.launch()

    def _split(self, jobs: list[Job], rest: list[Job], book: PhaseBook) -> None:
        """Queue a call's jobs again, each to be sent alone (which of them held the worker is not
        known), and ahead of ``rest``, the worker's other jobs."""
        self._alone.update(job.index for job in jobs)
        book.requeue(jobs + rest)

    def _time_out(self, position: int, slot: SlotT, book: PhaseBook) -> None:
        head = slot.calls[0].jobs
        jobs = slot.take_jobs()
        self._replace(position, slot)
        if len(head) > 1:  # one of them is stuck: each again alone, so that it times out alone
            self._split(head, jobs[len(head) :], book)
            return
        job = jobs[0]
        book.requeue(jobs[1:])
        message = timeout_message(self.max_seconds, "its worker was ended")
        result = failed_result(job.task, self.n, self.m, TIMEOUT_STATUS, message)
        result.wall_time = self.max_seconds
        book.finish(job, result)

    def _died(self, position: int, slot: SlotT, book: PhaseBook | None) -> None:
        """A worker is gone: its problems go back to the queue, a replacement is started."""
        if not slot.ready:
            if book is None or not self.replace_failed_starts:
                # A worker that dies while building its problem would die again: nothing to retry.
                self.end(slot)
                raise InternalFailure(self.start_failure(slot))
            self._replace(position, slot)  # a replacement that died starting: try another
            return
        if book is None:  # lost while the others start: no problem of it to resubmit
            self._replace(position, slot)
            return
        stats = book.stats
        stats.worker_deaths += 1
        if stats.worker_deaths > death_budget(self.workers):
            raise WorkersLost(self.deaths_text.format(deaths=stats.worker_deaths))
        head = slot.calls[0].jobs if slot.calls else []
        jobs = slot.take_jobs()
        self._replace(position, slot)
        if not jobs:
            return
        if len(head) > 1:  # which of them it was solving is not known: each again alone
            self._split(head, jobs[len(head) :], book)
            return
        job, rest = jobs[0], jobs[1:]
        book.requeue(rest)
        if resubmit_after_death(job):
            book.pending.appendleft(job)
            return
        result = failed_result(job.task, self.n, self.m, WORKER_DIED_STATUS, self.died_twice_text)
        book.finish(job, result)
