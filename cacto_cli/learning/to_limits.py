"""``to.max_iter: auto`` and ``to.max_seconds: auto``: TO limits measured by training, not guessed.

The rule (docs/robust-to.md, "Measured limits"), in three stages:

1. ``measure``: the first TO phase with an ``auto`` limit runs with generous ones
   (:data:`~cacto_cli.settings.AUTO_FIRST_MAX_ITER` iterations,
   :data:`~cacto_cli.settings.AUTO_FIRST_MAX_SECONDS` s). From its solves that succeeded (naive
   fallbacks left out; in the first phase every solve is naive) come the 99th and 50th percentiles
   of the iterations (I99, I50) and the 99th percentile of the seconds each held its worker, build
   of a new horizon's solver included (S99). With none solved the next phase measures again.
2. ``p99``: max_iter = max(⌈2·I99⌉, 10), max_seconds = max(4·S99, 2 s).
3. ``p50`` (CACTO-BIC's later, tighter limit): max_iter = max(⌈2·I50⌉, 10), taken as soon as the
   solves of a ``p99`` phase (policy-warm-started by then) show it is safe: the 99th percentile of
   their iterations, a failed first attempt counting as past any limit, is within it. max_seconds
   stays (it guards against hangs; tightening it gains nothing but timeouts on a loaded machine).

Explicit numbers are never replaced. The measurement and the current limits are a
:class:`MeasuredLimits` in the training state, saved in every checkpoint (JSON), so a resumed run
continues with them; :class:`PhaseExecutors` gives each phase an executor with its limits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np

from cacto_cli.settings import ExecutorSettings, ProblemSpec, TOSettings
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor import Executor, make_executor

ITERATION_MARGIN = 2.0  # max_iter: this multiple of the percentile ...
MIN_ITERATIONS = 10  # ... and at least this many
SECONDS_MARGIN = 4.0  # max_seconds: this multiple of S99 ...
MIN_SECONDS = 2.0  # ... and at least this long
STAGES = ("measure", "p99", "p50")


@dataclass
class MeasuredLimits:
    """Where a run with ``auto`` limits stands: the stage, the measurement of its first phase and
    the limits of the next phase (0: none derived yet, the generous first-phase ones apply)."""

    stage: str = "measure"
    max_iter: int = 0
    max_seconds: float = 0.0
    measured_phase: int = 0  # the iteration (1-based) whose phase was measured
    measured_solves: int = 0
    iterations_p99: float = 0.0
    iterations_p50: float = 0.0
    seconds_p99: float = 0.0

    def record(self) -> dict[str, Any]:
        """The JSON form a checkpoint stores."""
        return dataclasses.asdict(self)

    @classmethod
    def from_record(cls, record: Mapping[str, Any] | None) -> MeasuredLimits:
        """The inverse of :meth:`record` (an absent or older record: nothing measured yet)."""
        if not record:
            return cls()
        known = {f.name for f in dataclasses.fields(cls)}
        limits = cls(**{k: v for k, v in record.items() if k in known})
        if limits.stage not in STAGES:
            raise ValueError(f"to_limits: unknown stage {limits.stage!r}")
        return limits


def phase_settings(to: TOSettings, limits: MeasuredLimits) -> TOSettings:
    """The TO settings a phase runs with: the ``auto`` limits replaced by the measured ones."""
    return to.with_limits(limits.max_iter or None, limits.max_seconds or None)


def limit_fields(to: TOSettings, phase: TOSettings) -> dict[str, Any]:
    """The metrics row's fields of the limits a phase ran with (only when one is ``auto``)."""
    if not to.auto_limits:
        return {}
    return {"to_max_iter": phase.iteration_limit, "to_max_seconds": phase.seconds_limit}


def iteration_limit(percentile: float) -> int:
    """max_iter from a percentile of the measured iterations."""
    return max(math.ceil(ITERATION_MARGIN * percentile), MIN_ITERATIONS)


def seconds_limit(p99: float) -> float:
    """max_seconds from the 99th percentile of the measured seconds."""
    return max(SECONDS_MARGIN * p99, MIN_SECONDS)


def measured(results: Sequence[SolveResult]) -> list[SolveResult]:
    """The solves a phase measures: those that succeeded, naive fallbacks left out."""
    return [r for r in results if r.success and not r.fallback]


def observe(
    to: TOSettings, limits: MeasuredLimits, results: Sequence[SolveResult], phase: int
) -> MeasuredLimits:
    """The limits after a phase (``phase``: its iteration, 1-based) solved ``results``."""
    if not to.auto_limits:
        return limits
    solved = measured(results)
    if not solved:
        return limits
    if limits.stage == "measure":
        iterations = np.array([r.iterations for r in solved], dtype=float)
        seconds = np.array([r.wall_time + r.build_time for r in solved], dtype=float)
        p99 = float(np.percentile(iterations, 99))
        s99 = float(np.percentile(seconds, 99))
        return MeasuredLimits(
            stage="p99",
            max_iter=iteration_limit(p99),
            max_seconds=seconds_limit(s99),
            measured_phase=phase,
            measured_solves=len(solved),
            iterations_p99=p99,
            iterations_p50=float(np.percentile(iterations, 50)),
            seconds_p99=s99,
        )
    # A first attempt that failed (or was solved again from the naive warm start) counts as past
    # any limit: the tight one is taken only when 99 % of the phase's solves fit within it.
    tight = iteration_limit(limits.iterations_p50)
    past = float(max(limits.max_iter, tight) + 1)
    attempts = [float(r.iterations) if r.success and not r.fallback else past for r in results]
    if limits.stage == "p99" and float(np.percentile(attempts, 99)) <= tight:
        return dataclasses.replace(limits, stage="p50", max_iter=tight)
    return limits


class PhaseExecutors:
    """The executor of training's TO phases: :meth:`get` returns one running with a phase's TO
    settings, started again (workers and their solvers rebuilt) only when the limits change."""

    def __init__(self, spec: ProblemSpec, executor: ExecutorSettings, workers: int) -> None:
        self.spec = spec
        self.executor = executor
        self.workers = workers
        self._current: Executor[Any] | None = None
        self._to: TOSettings | None = None

    def get(self, to: TOSettings) -> Executor[Any]:
        """The started executor for ``to`` (the previous one is closed when ``to`` differs)."""
        if self._current is not None and self._to == to:
            return self._current
        self.close()
        pool = make_executor(dataclasses.replace(self.spec, to=to), self.executor, self.workers)
        pool.start()
        self._current, self._to = pool, to
        return pool

    def close(self, terminate: bool = False) -> None:
        """Stop the current executor's workers, if any."""
        pool, self._current, self._to = self._current, None, None
        if pool is not None:
            pool.close(terminate=terminate)

    def __enter__(self) -> PhaseExecutors:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(terminate=exc_type is not None)
