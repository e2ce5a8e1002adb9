"""The local executor: OCPs solved on worker processes of this machine (:class:`TOPool`).

Every solve runs in a spawned worker process, even with one worker, because a solver stuck inside
its C code (fatrop started from a NaN cost never returned) can only be stopped by ending its
process (SIGKILL), after which a fresh worker takes its place. The phase itself (results in input
order, the time limit, the naive fallback, a problem resubmitted once after its worker died,
``should_stop``) is :class:`~cacto_cli.to.executor_base.Executor`'s; this module starts, feeds,
hears and ends the processes: one problem per message, two deep.

The worker's side is :func:`cacto_cli.to.worker.process_main`. Workers die with the parent
(``PR_SET_PDEATHSIG`` on Linux; elsewhere when their pipe closes). The 'spawn' start method keeps
them clean of the parent's threads (torch, BLAS), which 'fork' would copy in an undefined state.

The task and result types are :mod:`cacto_cli.to.tasks`'; the names most callers need are
importable from here too.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Iterator
from multiprocessing.connection import wait
from typing import Any

from cacto_cli.settings import ProblemSpec, check_workers
from cacto_cli.to.executor_base import Executor
from cacto_cli.to.phase import PhaseBook
from cacto_cli.to.slots import Answer, Died, Event, Ready, WorkerSlot
from cacto_cli.to.tasks import (
    DIVERGED_STATUS,
    NON_FINITE_STATUS,
    TIMEOUT_STATUS,
    WORKER_DIED_STATUS,
    Job,
    OCPTask,
    PhaseInterrupted,
    PhaseStats,
    WorkersLost,
    build_error,
)
from cacto_cli.to.worker import PROCESS_NAME, process_main, worker_environment

__all__ = [
    "DIVERGED_STATUS",
    "NON_FINITE_STATUS",
    "TIMEOUT_STATUS",
    "WORKER_DIED_STATUS",
    "OCPTask",
    "PhaseBook",
    "PhaseInterrupted",
    "PhaseStats",
    "TOPool",
    "WorkersLost",
]


class WorkerProcess(WorkerSlot):
    """One worker process and the pipe to it."""

    def __init__(self, context: Any, spec: ProblemSpec) -> None:
        super().__init__()
        self.conn, child = context.Pipe()
        self.process = context.Process(
            target=process_main, args=(child, spec, os.getpid()), daemon=True, name=PROCESS_NAME
        )
        with worker_environment():
            self.process.start()
        child.close()
        self.pid = self.process.pid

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


class TOPool(Executor[WorkerProcess]):
    """Context manager over ``workers`` worker processes (0: one per CPU) that solve lists of OCPTasks.

    ``verbose`` prints what the solvers printed after each phase (otherwise counted and summarized);
    None follows :func:`cacto_cli.progress.is_verbose`, which the commands' ``--verbose`` sets.
    """

    worker_noun = "TO worker process"
    deaths_text = (
        "TO worker processes died {deaths} times in one phase (killed or out of memory); "
        "the TO phase cannot finish"
    )
    died_twice_text = "a TO worker process died twice while solving this problem"

    def __init__(
        self,
        spec: ProblemSpec,
        workers: int,
        progress: str = "auto",
        verbose: bool | None = None,
    ) -> None:
        count = check_workers(workers) if workers != 0 else os.cpu_count() or 1
        super().__init__(spec, count, progress, verbose)
        self._context = multiprocessing.get_context("spawn")

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the current workers (started or still building their problem)."""
        return [slot.pid for slot in self._slots if slot.pid is not None]

    def launch(self) -> WorkerProcess:
        return WorkerProcess(self._context, self.spec)

    def submit(self, slot: WorkerProcess, jobs: list[Job], with_vx: bool) -> None:
        (job,) = jobs  # one problem per message: a stuck one is always alone
        slot.conn.send((job.index, job.task, with_vx))

    def collect(self, timeout: float) -> Iterator[Event[WorkerProcess]]:
        slots = list(self._slots)
        handles: list[Any] = [s.conn for s in slots] + [s.process.sentinel for s in slots]
        ready = set(wait(handles, timeout))
        for slot in slots:
            alive = True
            if slot.conn in ready:
                try:
                    while slot.conn.poll():
                        message = slot.conn.recv()
                        if message[0] == "ready":
                            yield Ready(slot, message[1], message[2])
                        elif message[0] == "error":
                            raise build_error(message[1], message[2])
                        else:
                            _, index, result = message
                            yield Answer(slot, [(index, result)])
                except (EOFError, OSError):
                    alive = False
            if alive and slot.process.sentinel in ready and not slot.conn.poll():
                alive = False
            if not alive:
                yield Died(slot)

    def end(self, slot: WorkerProcess) -> None:
        slot.kill()

    def shutdown(self, slots: list[WorkerProcess], terminate: bool) -> None:
        for slot in slots:
            if terminate:
                slot.kill()
            else:
                slot.stop()

    def start_failure(self, slot: WorkerProcess) -> str:
        return f"a TO worker process exited while starting (exit code {slot.process.exitcode})"
