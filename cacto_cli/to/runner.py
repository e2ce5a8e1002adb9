"""The TO phase: many OCPs solved on a pool of worker processes, results back in input order.

Each worker rebuilds the problem once from the resolved configuration (plain data, so nothing but
YAML-level types crosses the process boundary at start-up) and keeps its own
:class:`TrajectoryOptimizer`, hence its own solver per horizon, for the whole life of the pool. The
'spawn' start method keeps the workers clean of the parent's threads (torch, BLAS), which 'fork'
would copy in an undefined state. With one worker everything runs in-process.
"""

from __future__ import annotations

import ctypes
import math
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np

from cacto_cli.config import load_resolved
from cacto_cli.errors import InternalFailure, UserInputError
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.progress import PhaseProgress, format_rate
from cacto_cli.to.engine import SolveResult, TrajectoryOptimizer
from cacto_cli.to.value_gradient import value_gradient


@dataclass
class OCPTask:
    """One problem: initial state, horizon, optional warm start; ``tag`` is caller metadata (e.g. t0 step)."""

    x_init: np.ndarray
    horizon: int
    warm_states: np.ndarray | None = None
    warm_controls: np.ndarray | None = None
    tag: int = 0


class _Worker:
    """What one process keeps between tasks: the problem and its optimizer with cached solvers."""

    def __init__(self, resolved: dict[str, Any]) -> None:
        loaded = load_resolved(resolved)
        self.problem = OptimalControlProblem(loaded.system, loaded.cost)
        self.optimizer = TrajectoryOptimizer(self.problem, loaded.data["to"])

    def run(self, task: OCPTask, with_value_gradient: bool) -> SolveResult:
        try:
            result = self.optimizer.solve(task.x_init, task.horizon, task.warm_states, task.warm_controls)
        except UserInputError as exc:
            # A bad warm start (e.g. a diverged policy rollout) fails this task only: the phase goes on.
            result = _rejected(task, self.problem, str(exc))
        if with_value_gradient and result.success:
            started = time.perf_counter()
            result.value_gradient = value_gradient(self.problem, result.states, result.controls)
            result.value_gradient_time = time.perf_counter() - started
        result.tag = task.tag
        return result


def _rejected(task: OCPTask, problem: OptimalControlProblem, message: str) -> SolveResult:
    horizon = int(task.horizon)
    x_init = np.asarray(task.x_init, dtype=float).reshape(-1)
    return SolveResult(
        x_init=x_init,
        horizon=horizon,
        states=np.full((horizon + 1, problem.n), np.nan),
        controls=np.full((horizon, problem.m), np.nan),
        node_costs=np.full(horizon + 1, np.nan),
        total_cost=math.nan,
        success=False,
        status="Invalid_Warm_Start",
        iterations=0,
        wall_time=0.0,
        message=message,
    )


_PROCESS_WORKER: _Worker | None = None

# One BLAS/OpenMP thread per worker: the workers already fill the cores, and MUMPS' fronts are far too
# small for threads to pay off (idle BLAS threads spin and steal the other workers' cores).
_WORKER_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextmanager
def _worker_environment() -> Iterator[None]:
    """Thread limits in the environment the spawned workers inherit (user settings win)."""
    saved = {key: os.environ.get(key) for key in _WORKER_THREADS}
    for key, value in _WORKER_THREADS.items():
        os.environ.setdefault(key, value)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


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


def _init_process(resolved: dict[str, Any]) -> None:
    global _PROCESS_WORKER
    # Ctrl-C reaches the whole process group; the parent decides how to stop (training finishes
    # the phase and writes a checkpoint), so a worker must not die of it mid-task.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _keep_freed_memory()
    _PROCESS_WORKER = _Worker(resolved)


def _ready() -> bool:
    return True


def _run_in_process(item: tuple[int, OCPTask, bool]) -> tuple[int, SolveResult]:
    index, task, with_vx = item
    assert _PROCESS_WORKER is not None, "worker used before its initializer ran"
    return index, _PROCESS_WORKER.run(task, with_vx)


class TOPool:
    """Context manager over ``workers`` processes (in-process for one) that solve lists of OCPTasks."""

    def __init__(self, resolved_config: dict[str, Any], workers: int, progress: str = "auto") -> None:
        if workers < 1:
            raise UserInputError(f"--workers: must be >= 1, got {workers}")
        self.resolved = resolved_config
        self.workers = int(workers)
        self.progress = progress
        self._pool: Any = None
        self._local: _Worker | None = None

    def __enter__(self) -> TOPool:
        if self.workers == 1:
            self._local = _Worker(self.resolved)
        else:
            # An executor rather than multiprocessing.Pool: a worker that dies (killed, out of memory)
            # breaks the executor with an error, where a Pool would wait for it forever.
            context = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=_init_process, initargs=(self.resolved,)
            )
            with _worker_environment():  # the spawn-context workers all start at the first submit
                self._pool.submit(_ready).result()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(terminate=exc_type is not None)

    def close(self, terminate: bool = False) -> None:
        """Stop the workers (at once when ``terminate``, e.g. after an error or Ctrl-C)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=terminate)
            self._pool = None
        self._local = None

    @property
    def local_worker(self) -> _Worker:
        """The in-process worker (its problem and optimizer), created on first use."""
        if self._local is None:
            self._local = _Worker(self.resolved)
        return self._local

    def _results(self, tasks: Sequence[OCPTask], with_vx: bool) -> Iterable[tuple[int, SolveResult]]:
        if self._pool is None:
            worker = self.local_worker
            for index, task in enumerate(tasks):
                yield index, worker.run(task, with_vx)
            return
        # Small chunks keep the workers balanced (horizons differ) while amortizing the IPC.
        chunksize = max(1, min(16, math.ceil(len(tasks) / (self.workers * 8))))
        items = [(i, task, with_vx) for i, task in enumerate(tasks)]
        try:
            yield from self._pool.map(_run_in_process, items, chunksize=chunksize)
        except BrokenProcessPool as exc:
            raise InternalFailure(
                "a TO worker process died (killed or out of memory); the TO phase cannot finish"
            ) from exc

    def solve_all(
        self, tasks: Sequence[OCPTask], value_gradients: bool = True, label: str = "TO"
    ) -> list[SolveResult]:
        """Solve every task; results in input order, V_x attached as ``value_gradient`` on success."""
        if self._pool is None and self.workers > 1:
            raise RuntimeError("TOPool.solve_all needs the pool started: use it as a context manager")
        results: list[SolveResult | None] = [None] * len(tasks)
        solved = failed = iterations = 0
        with PhaseProgress(label, len(tasks), self.progress) as bar:
            for index, result in self._results(tasks, value_gradients):
                results[index] = result
                if result.success:
                    solved += 1
                    iterations += result.iterations
                else:
                    failed += 1
                mean_it = iterations / solved if solved else 0.0
                info = (
                    f"solved {solved} failed {failed} | {mean_it:.1f} it | "
                    f"{format_rate(solved + failed, bar.elapsed)}"
                )
                bar.advance(1, info)
            mean_it = iterations / solved if solved else 0.0
            bar.finish(
                f"{len(tasks)} problems, {solved} solved, {failed} failed, mean {mean_it:.1f} iterations, "
                f"{format_rate(len(tasks), bar.elapsed, 'problems')}, {bar.elapsed:.1f} s, "
                f"{self.workers} worker{'s' if self.workers > 1 else ''}"
            )
        return [r for r in results if r is not None]
