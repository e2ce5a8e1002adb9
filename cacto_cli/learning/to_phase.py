"""The TO phase of an iteration: draw problems, warm-start and solve them (the strategies of
:mod:`cacto_cli.learning.phase_strategies`), and put the solutions into the replay buffer."""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cacto_cli.contracts import System
from cacto_cli.errors import InternalFailure
from cacto_cli.learning import phase_strategies
from cacto_cli.learning.phase_strategies import PhaseContext, PhaseProblems
from cacto_cli.learning.state import StopRequested, TrainingState
from cacto_cli.learning.targets import transition_records
from cacto_cli.settings import TrainingSettings
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.tasks import OCPTask, PhaseInterrupted, WorkersLost


@dataclass
class SolvedPhase:
    """A phase's problems and the results kept for them (one per task, in order)."""

    tasks: list[OCPTask]
    results: list[SolveResult]
    fallbacks: int
    timeouts: int
    diverged_warm_starts: int
    seconds_rollout: float  # warm starts (without the biased sampling's own seconds)
    seconds_to: float
    seconds_value_gradient_workers: float
    chosen: dict[str, Any] = field(default_factory=dict)  # the strategies' fields of the metrics row
    reviewed: dict[str, Any] = field(default_factory=dict)
    # What the executor returned, before the strategies' review (what the measured limits measure).
    pool_results: list[SolveResult] = field(default_factory=list)
    stationary_retries: int = 0  # naive guesses that were stationary and a perturbed retry kept
    rollout_retries: int = 0  # failed naive solves that the zero-control rollout's retry solved


@dataclass(frozen=True)
class StoredPhase:
    """What a phase put into the replay buffer."""

    problems: int
    failures: int  # problems without a usable solution (nothing stored for them)
    records: int  # replay records added
    costs: tuple[float, ...]  # total cost of every stored solution


def sample_problems(
    rng: np.random.Generator, system: System, settings: TrainingSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Initial states uniform in the box; start steps uniform on {1, …, T−1}, or 0 for a fraction.

    With uniform start steps a node at time t is stored only by episodes that started before
    it, so the buffer's density of times grows like t and the first second of the horizon
    (where every evaluation rollout starts) holds about 1 % of the nodes. Starting a fraction
    ``full_horizon_fraction`` of the episodes at t = 0 covers it.
    """
    count = settings.e_update
    x_init = rng.uniform(system.sampling_low, system.sampling_high, size=(count, system.n))
    t0_steps = rng.integers(1, system.horizon, size=count)
    fraction = settings.full_horizon_fraction
    if fraction > 0:  # no extra draw at 0, which is exactly the reference's sampling
        t0_steps[rng.random(count) < fraction] = 0
    return x_init, t0_steps


def solve_phase(ctx: PhaseContext, fallback: bool) -> SolvedPhase:
    """Draw the phase's problems, warm-start and solve them (failed warm starts solved again from the
    naive one when ``fallback``), and let the strategies review the results.

    A stop request ends the phase at once and leaves the run as it was before the phase (its
    initial states are drawn again on resume); so does a lost worker.
    """
    system, state = ctx.problem.system, ctx.state
    started = time.perf_counter()
    rng_before = copy.deepcopy(state.rng.bit_generator.state)
    x_init, t0_steps = sample_problems(state.rng, system, ctx.settings)
    problems = PhaseProblems(x_init, t0_steps, system.horizon - t0_steps)
    strategies = [kind() for kind in phase_strategies.PHASE_STRATEGIES.values()]
    strategies = [strategy for strategy in strategies if strategy.applies(ctx)]
    chosen: dict[str, Any] = {}
    for strategy in strategies:
        chosen.update(strategy.choose_states(ctx, problems))
    warm, warm_kind = None, ""
    for strategy in strategies:
        warm = strategy.warm_starts(ctx, problems)
        if warm is not None:
            warm_kind = strategy.name
            break
    if warm is None:
        raise InternalFailure(f"{ctx.label}: no TO-phase strategy gave warm starts (PHASE_STRATEGIES)")
    log = ctx.log
    if log is not None:
        log.warm_start = warm_kind
    rollout_time = time.perf_counter() - started - float(chosen.get("seconds_biased_sampling", 0.0))
    tasks = [
        OCPTask(x_init=x, horizon=int(h), warm_states=ws, warm_controls=wc, t0_step=int(t0))
        for x, h, t0, (ws, wc) in zip(
            problems.x_init, problems.horizons, problems.t0_steps, warm, strict=True
        )
    ]
    solve_started = time.perf_counter()
    reviewed: dict[str, Any] = {}
    try:
        results = ctx.pool.solve_all(
            tasks,
            value_gradients=True,
            label=ctx.label,
            fallback=fallback,
            should_stop=ctx.should_stop,
            on_result=None if log is None else log.callback(tasks),
        )
        phase = ctx.pool.last_phase
        pool_results = list(results)
        if log is not None:  # before the strategies' review, which may replace results
            log.add_phase(tasks, results)
        for strategy in strategies:
            results, more = strategy.review(ctx, tasks, results)
            reviewed.update(more)
    except PhaseInterrupted:
        state.rng.bit_generator.state = rng_before
        raise StopRequested from None
    except WorkersLost:
        state.rng.bit_generator.state = rng_before  # the phase is redone on resume
        raise
    return SolvedPhase(
        tasks,
        results,
        phase.fallbacks,
        phase.timeouts,
        phase.diverged_warm_starts,
        seconds_rollout=rollout_time,
        seconds_to=time.perf_counter() - solve_started,
        seconds_value_gradient_workers=float(sum(r.value_gradient_time for r in results)),
        chosen=chosen,
        reviewed=reviewed,
        pool_results=pool_results,
        stationary_retries=phase.stationary_retries,
        rollout_retries=phase.rollout_retries,
    )


def store_results(
    state: TrainingState, solved: SolvedPhase, settings: TrainingSettings, dt: float
) -> StoredPhase:
    """Put the replay records of every solved problem (with its value gradient) into the buffer and
    count the phase in the run's counters."""
    records = []
    costs = []
    failures = 0
    for task, result in zip(solved.tasks, solved.results, strict=True):
        if not result.success or result.value_gradient is None:
            failures += 1
            continue
        costs.append(result.total_cost)
        records.append(
            transition_records(
                result.states,
                result.node_costs[:-1],
                float(result.node_costs[-1]),
                result.value_gradient,
                task.t0_step,
                dt,
                settings.td_steps,
                monte_carlo=settings.monte_carlo,
            )
        )
    added = 0
    if records:
        batch = {key: np.concatenate([r[key] for r in records]) for key in records[0]}
        added = len(batch["state"])
        state.buffer.add(batch)
    return StoredPhase(len(solved.tasks), failures, added, tuple(costs))


def count_phase(state: TrainingState, solved: SolvedPhase, stored: StoredPhase) -> None:
    """Count a stored phase in the run's counters; the iteration's TO phase is done."""
    counters = state.counters
    counters.to_episodes += stored.problems
    counters.to_failures += stored.failures
    counters.to_fallbacks += solved.fallbacks
    counters.to_timeouts += solved.timeouts
    counters.to_diverged_warm_starts += solved.diverged_warm_starts
    counters.to_done = 1


def phase_row(solved: SolvedPhase, stored: StoredPhase) -> dict[str, Any]:
    """The TO-phase fields of the iteration's metrics row."""
    # Only where it happened, so that the rows of runs without any stay as they were.
    retries = {"to_stationary_retries": solved.stationary_retries} if solved.stationary_retries else {}
    if solved.rollout_retries:
        retries["to_rollout_retries"] = solved.rollout_retries
    return {
        "to_failures_iteration": stored.failures,
        "to_fallbacks": solved.fallbacks,
        "to_timeouts": solved.timeouts,
        "to_diverged_warm_starts": solved.diverged_warm_starts,
        "mean_to_cost": float(np.mean(stored.costs)) if stored.costs else math.nan,
        "seconds_rollout": solved.seconds_rollout,
        "seconds_to": solved.seconds_to,
        "seconds_value_gradient_workers": solved.seconds_value_gradient_workers,
        **retries,
        **solved.chosen,
        **solved.reviewed,
    }
