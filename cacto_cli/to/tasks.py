"""What a TO phase is made of, whatever the executor: the problems (:class:`OCPTask`), a problem in
flight (:class:`Job`), the phase's counts (:class:`PhaseStats`), the statuses an executor gives a
problem it could not solve, and the two ways a phase ends early."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cacto_cli.errors import CactoError, InternalFailure, UserInputError
from cacto_cli.to import engine
from cacto_cli.to.engine import SolveResult

# A solve stopped at to.max_seconds has one status, whether the engine or a pool stopped it.
TIMEOUT_STATUS = engine.TIMEOUT_STATUS

DIVERGED_STATUS = "Diverged_Warm_Start"
NON_FINITE_STATUS = "Non_Finite_Warm_Start"
WORKER_DIED_STATUS = "Worker_Died"
WORKER_ERROR_STATUS = "Worker_Error"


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


@dataclass
class Job:
    """A task in flight: which input it answers and which attempt this is."""

    index: int
    task: OCPTask
    first: SolveResult | None = None  # the failed warm-started attempt, when this is the fallback
    deaths: int = 0  # how often a worker died while solving it


class PhaseInterrupted(Exception):
    """``should_stop`` asked to end a phase; its workers were killed and its results dropped."""


class WorkersLost(InternalFailure):
    """The workers of a phase are gone (killed, out of memory, their nodes lost) and no replacement
    can take over: the phase cannot finish; training writes a checkpoint and says how to resume."""


@dataclass
class PhaseStats:
    """What happened in one ``solve_all`` call besides the results themselves."""

    problems: int = 0
    solved: int = 0
    failed: int = 0
    fallbacks: int = 0  # tasks solved again from the naive warm start
    timeouts: int = 0  # solves ended at to.max_seconds (first attempts and fallbacks)
    diverged_warm_starts: int = 0
    stationary_retries: int = 0  # results solved again from a perturbed naive guess, the retry kept
    rollout_retries: int = 0  # failed naive solves solved from the zero-control rollout (to.rollout_retry)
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


def failed_result(task: OCPTask, n: int, m: int, status: str, message: str) -> SolveResult:
    """The result of a problem that was not solved: NaN trajectories of the task's shape."""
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


def timeout_message(max_seconds: float, what: str) -> str:
    """A timed-out result's message; ``what`` says what became of the solve."""
    return f"the solve ran past to.max_seconds = {max_seconds:g} s; {what}"


def build_error(code: int, text: str) -> CactoError:
    """The error a worker reported while building its problem (exit code 2: the user's input)."""
    return UserInputError(text) if code == 2 else InternalFailure(text)
