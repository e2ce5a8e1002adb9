"""What the driver of a TO phase knows of each worker (:class:`WorkerSlot`, the calls it holds) and
what an executor's :meth:`~cacto_cli.to.executor_base.Executor.collect` tells it (:class:`Ready`,
:class:`Answer`, :class:`Died`)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from cacto_cli.to.engine import SolveResult
from cacto_cli.to.tasks import Job


@dataclass
class Call:
    """One call in flight on a worker: what :meth:`Executor.submit` returned for it, and its jobs."""

    ref: Any
    jobs: list[Job]


class WorkerSlot:
    """One worker as the driver sees it: whether it has built its problem, its process id, the calls
    it holds (the head one is being worked on since ``head_started``). Executors subclass it with
    their handle (a process and its pipe, an actor)."""

    def __init__(self) -> None:
        self.ready = False
        self.pid: int | None = None
        self.calls: deque[Call] = deque()
        self.head_started = 0.0

    def take_jobs(self) -> list[Job]:
        """Every job the worker holds, in the order it would have solved them; it holds none after."""
        jobs = [job for call in self.calls for job in call.jobs]
        self.calls.clear()
        return jobs


SlotT = TypeVar("SlotT", bound=WorkerSlot)


@dataclass
class Ready(Generic[SlotT]):
    """A worker has built its problem (of ``n`` states and ``m`` controls)."""

    slot: SlotT
    n: int
    m: int
    pid: int | None = None


@dataclass
class Answer(Generic[SlotT]):
    """A worker answered its head call: (input index, result) of the call's first problems, in order
    (those it did not start come back unsolved), and the call's seconds when measured."""

    slot: SlotT
    answered: list[tuple[int, SolveResult]]
    seconds: float | None = None


@dataclass
class Died(Generic[SlotT]):
    """A worker is gone (killed, out of memory, its node lost), or failed while starting."""

    slot: SlotT


Event = Ready[SlotT] | Answer[SlotT] | Died[SlotT]
