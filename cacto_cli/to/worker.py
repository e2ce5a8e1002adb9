"""The worker side of a TO phase: :class:`ProblemWorker` (what one worker keeps between tasks and
how it solves one), the local pool's process entry point :func:`process_main`, and the settings a
worker's process runs with (one BLAS thread, glibc keeping freed memory).

Each worker gets a :class:`~cacto_cli.settings.ProblemSpec` (the system and cost plugins with their
options, and the TO settings: plain data), builds those two plugins and nothing else, and keeps its
own :class:`TrajectoryOptimizer` with its byte-budgeted solver cache for the life of the pool.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing.connection import Connection

import numpy as np

from cacto_cli.building import build_cost, build_system, spec_system_and_task
from cacto_cli.errors import CactoError, WarmStartError
from cacto_cli.plugins import plugin_index
from cacto_cli.problem import OptimalControlProblem, rollout_naive
from cacto_cli.settings import ProblemSpec
from cacto_cli.to.diagnostics import NativeOutputCapture, non_finite_location, reported_non_finite
from cacto_cli.to.engine import SolveResult, TrajectoryOptimizer
from cacto_cli.to.signals import die_with_parent, ignore_interrupts
from cacto_cli.to.tasks import (
    DIVERGED_STATUS,
    NON_FINITE_STATUS,
    WORKER_ERROR_STATUS,
    OCPTask,
    failed_result,
)
from cacto_cli.to.value_gradient import value_gradient
from cacto_cli.to.warm_start import warm_start_divergence

#: The name of a local worker process (test plugins recognise a worker by it).
PROCESS_NAME = "cacto-to-worker"

# One BLAS/OpenMP thread per worker: the workers already fill the cores, and MUMPS' fronts are far too
# small for threads to pay off (idle BLAS threads spin and steal the other workers' cores).
WORKER_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class ProblemWorker:
    """What one worker keeps between tasks: the problem and its optimizer with cached solvers."""

    def __init__(self, spec: ProblemSpec, source: str = "<resolved config>") -> None:
        # Only the two plugins of the problem are built (the parent has checked every plugin).
        plugins = plugin_index()
        choice, task = spec_system_and_task(spec.system, getattr(spec, "task", None), plugins, source)
        system = build_system(choice, plugins, source, task, notices=False)
        cost = build_cost(spec.cost, system, plugins, source)
        self.problem = OptimalControlProblem(system, cost)
        to = spec.to
        self.optimizer = TrajectoryOptimizer(self.problem, to)
        self.optimizer.prepare()  # compiling (to.codegen) is not a solve: not held to to.max_seconds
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
                result = failed_result(task, problem.n, problem.m, DIVERGED_STATUS, reason)
                result.diverged_warm_start = True
                return result
        if shapes_ok:
            found = non_finite_location(problem, states, controls, derivatives=False)
            if found is not None:
                result = failed_result(task, problem.n, problem.m, NON_FINITE_STATUS, found[1])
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
                result = failed_result(task, problem.n, problem.m, "Invalid_Warm_Start", str(exc))
        if self.capture is not None:
            result.solver_output = self.capture.text
        result.point = task.point
        if not result.success or "NaN" in result.solver_output or "Inf" in result.solver_output:
            result.diagnosis = self._diagnose(result)
        return result

    def run_guarded(self, task: OCPTask, with_value_gradient: bool) -> SolveResult:
        """:meth:`run`, with a bug (not a solver failure) reported on the task so the worker serves on."""
        try:
            return self.run(task, with_value_gradient)
        except Exception as exc:
            n, m = self.problem.n, self.problem.m
            return failed_result(task, n, m, WORKER_ERROR_STATUS, repr(exc))

    def _diagnose(self, result: SolveResult) -> str:
        """Where the plugin's functions (values or derivatives) are not finite at the returned
        iterate, or else what CasADi reported; '' when neither says anything."""
        found = non_finite_location(self.problem, result.states, result.controls)
        found = found or reported_non_finite(result.solver_output)
        if found is None:
            return ""
        owner, words = found
        return f"{self.owners[owner]}: {words}"


def build_worker(spec: ProblemSpec) -> tuple[ProblemWorker | None, tuple[int, str] | None]:
    """The worker of ``spec``, or (None, (exit code, message)) when building its problem failed."""
    try:
        return ProblemWorker(spec), None
    except CactoError as exc:
        return None, (exc.exit_code, str(exc))
    except Exception as exc:
        return None, (1, f"a TO worker failed to build the problem: {exc!r}")


def keep_freed_memory() -> None:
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


@contextmanager
def worker_environment() -> Iterator[None]:
    """Thread limits in the environment the spawned workers inherit (user settings win)."""
    saved: dict[str, str | None] = {key: os.environ.get(key) for key in WORKER_THREADS}
    for key, value in WORKER_THREADS.items():
        os.environ.setdefault(key, value)
    try:
        yield
    finally:
        for key, previous in saved.items():
            if previous is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = previous


def process_main(conn: Connection, spec: ProblemSpec, parent_pid: int) -> None:
    """A local worker process: build, say ready, then solve (index, task, with_vx) messages until None.

    Messages back: ("ready", n, m), ("error", exit code, message) when the build failed, and
    ("result", index, result) for each task.
    """
    ignore_interrupts()
    die_with_parent(parent_pid)
    keep_freed_memory()
    worker, error = build_worker(spec)
    if worker is None:
        assert error is not None
        conn.send(("error", *error))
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
        conn.send(("result", index, worker.run_guarded(task, with_vx)))
