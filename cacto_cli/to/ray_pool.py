"""The TO phase on Ray actors: an :class:`~cacto_cli.to.executor_base.Executor` on a cluster, for
``executor.kind: ray``.

Each actor holds one CPU and the same worker as a local process (the problem built once from the
:class:`~cacto_cli.settings.ProblemSpec`, its optimizer with the byte-budgeted solver cache), kept
for the life of the pool, so across the phases of a training run. The driver sends an actor a call
of ``executor.chunk`` problems (0: sized by the queue and the measured solve time, see
:func:`auto_chunk`), two calls deep so that an actor never waits for the driver. The actor solves a
call's problems in turn on its main thread, starts none after :data:`CALL_SECONDS` (the rest come
back unsolved and are queued again) and returns the call's results in one message: every message
costs the driver and the actor's Ray threads CPU that, on a busy machine, the solves lose
(docs/performance.md). The phase is the base class's, as for the local pool; on Ray it means:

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
  raises :class:`~cacto_cli.to.tasks.WorkersLost` (training writes a checkpoint and stops);
- ``should_stop`` is polled a few times a second, as locally.

This module only starts actors, sends them calls, hears their answers and ends them; results and
counts come back through the same :class:`~cacto_cli.to.phase.PhaseBook` and progress output as
the local pool's, so a phase gives the same results whichever executor ran it.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from typing import Any

from cacto_cli.errors import InternalFailure, InvalidArgument, UserInputError
from cacto_cli.settings import ProblemSpec
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor_base import Executor
from cacto_cli.to.signals import signal_handlers_kept
from cacto_cli.to.slots import Answer, Died, Event, Ready, WorkerSlot
from cacto_cli.to.tasks import TIMEOUT_STATUS, Job, OCPTask, build_error, failed_result, timeout_message
from cacto_cli.to.worker import WORKER_THREADS, ProblemWorker, build_worker, keep_freed_memory

MAX_AUTO_CHUNK = 8
#: Seconds after which an actor starts no new problem of a call; what an automatic call aims at.
CALL_SECONDS = 0.5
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


class RayWorker:
    """The body of one Ray actor: the local pool's worker, answering calls of several problems."""

    def __init__(self, spec: ProblemSpec) -> None:
        keep_freed_memory()
        self.max_seconds = spec.to.seconds_limit
        self.worker: ProblemWorker | None
        self.worker, self.error = build_worker(spec)

    def ready(self) -> tuple[Any, ...]:
        """("ready", n, m, pid, node id) once the problem is built, ("error", exit code, message)
        otherwise."""
        if self.worker is None:
            assert self.error is not None
            return ("error", *self.error)
        node = ray_module().get_runtime_context().get_node_id()
        return ("ready", self.worker.problem.n, self.worker.problem.m, os.getpid(), node)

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
            result = worker.run_guarded(task, with_vx)
            took = time.perf_counter() - begun
            if took > self.max_seconds:  # locally its worker would have been ended at the limit
                message = timeout_message(self.max_seconds, f"it took {took:.1f} s")
                result = failed_result(task, n, m, TIMEOUT_STATUS, message)
                result.wall_time = self.max_seconds
            answered.append((index, result))
        return answered, time.perf_counter() - started


class _Actor(WorkerSlot):
    """One actor as the driver sees it: its handle, the reference to its ready answer and, once it
    is ready, the Ray node it runs on."""

    def __init__(self, handle: Any, ready_ref: Any) -> None:
        super().__init__()
        self.handle = handle
        self.ready_ref = ready_ref
        self.node: str | None = None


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


class RayPool(Executor[_Actor]):
    """Context manager over ``workers`` Ray actors (0: one per CPU of the cluster) that solve lists of
    OCPTasks, with the contract of :class:`~cacto_cli.to.executor_base.Executor`.

    ``address``: ``""`` starts a Ray inside this process (stopped again by :meth:`close`), ``auto`` or
    ``ray://host:port`` joins a running cluster; a process already connected to Ray keeps that
    connection. ``chunk``: problems per call (0: :func:`auto_chunk`).
    """

    worker_noun = "TO worker (Ray actor)"
    lost_text = ("lost, its problems resubmitted", "lost, their problems resubmitted")
    deaths_text = "TO workers (Ray actors) died {deaths} times in one phase; the TO phase cannot finish"
    replace_failed_starts = True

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
        super().__init__(spec, int(workers), progress, verbose)
        self.address = address
        self.chunk = int(chunk)
        self._ray: Any = None
        self._owns_ray = False
        self._remote_class: Any = None

    # -- what the base class calls ---------------------------------------------------------------
    def connect(self) -> None:
        """Connect to Ray (or start one in this process) and settle the number of actors."""
        ray = ray_module()
        if ray is None:
            raise UserInputError(f"executor.kind: ray needs Ray, which is not installed: {RAY_EXTRA_HINT}")
        self._ray = ray
        if not ray.is_initialized():
            with signal_handlers_kept():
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

    def launch(self) -> _Actor:
        return self._new_actor()

    def _new_actor(self) -> _Actor:
        env = {key: value for key, value in WORKER_THREADS.items() if key not in os.environ}
        handle = self._remote_class.options(runtime_env={"env_vars": env}).remote(self.spec)
        return _Actor(handle, handle.ready.remote())

    def submit(self, slot: _Actor, jobs: list[Job], with_vx: bool) -> Any:
        payload = [(job.index, job.task) for job in jobs]
        return slot.handle.solve.remote(payload, with_vx, CALL_SECONDS)

    def collect(self, timeout: float) -> Iterator[Event[_Actor]]:
        ray = self._ray
        actors = list(self._slots)
        busy = [a for a in actors if a.calls]
        waitables = [a.calls[0].ref for a in busy] + [a.ready_ref for a in actors if not a.ready]
        done: list[Any] = []
        if waitables:
            done, _ = ray.wait(waitables, num_returns=1, timeout=timeout)
            if done and len(waitables) > 1:  # every other answer already there, in the same look
                done, _ = ray.wait(waitables, num_returns=len(waitables), timeout=0)
        else:
            time.sleep(timeout)
        arrived = set(done)
        for actor in actors:
            if not actor.ready:
                if actor.ready_ref in arrived:
                    yield self._ready_answer(actor)
                continue
            if actor.calls and actor.calls[0].ref in arrived:
                try:
                    answered, seconds = ray.get(actor.calls[0].ref)
                except ray.exceptions.RayTaskError as exc:
                    raise InternalFailure(f"a TO worker (Ray actor) failed: {exc}") from None
                except ray.exceptions.RayError:
                    yield Died(actor)  # the call stays with the actor, whose jobs are resubmitted
                    continue
                yield Answer(actor, answered, seconds)

    def _ready_answer(self, actor: _Actor) -> Event[_Actor]:
        """What an actor's ready answer says: built, or died; a build error raises."""
        try:
            message = self._ray.get(actor.ready_ref)
        except self._ray.exceptions.RayError:
            return Died(actor)
        if message[0] == "error":
            raise build_error(message[1], message[2])
        _, n, m, pid, actor.node = message
        return Ready(actor, n, m, pid)

    @property
    def worker_nodes(self) -> dict[int, str]:
        """The Ray node id of each working actor, by its process id (as in :attr:`worker_pids`)."""
        return {s.pid: s.node for s in self._slots if s.ready and s.pid is not None and s.node is not None}

    def end(self, slot: _Actor) -> None:
        with contextlib.suppress(Exception):
            self._ray.kill(slot.handle, no_restart=True)

    def shutdown(self, slots: list[_Actor], terminate: bool) -> None:
        """End the actors (and the Ray this pool started); an actor is ended at once either way."""
        if self._ray is None:
            return
        for slot in slots:
            self.end(slot)
        if self._owns_ray:
            self._owns_ray = False
            with contextlib.suppress(Exception):
                self._ray.shutdown()

    def chunk_size(self, pending: int) -> int:
        return self.chunk or auto_chunk(pending, len(self._slots), self._seconds_per_problem)

    @property
    def call_seconds(self) -> float:
        return CALL_SECONDS

    @property
    def replacement_seconds(self) -> float | None:
        return REPLACEMENT_SECONDS
