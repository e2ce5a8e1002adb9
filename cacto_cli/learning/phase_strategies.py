"""The kinds of TO phase as strategies: where the initial states come from, which warm start the
solver gets, and what is done with the solutions before they go into the buffer.

A phase (:func:`cacto_cli.learning.to_phase.solve_phase`) asks every strategy of
:data:`PHASE_STRATEGIES` that :meth:`~PhaseStrategy.applies`, in the registry's order:
:meth:`~PhaseStrategy.choose_states` of each, :meth:`~PhaseStrategy.warm_starts` of the first one
that gives warm starts, and :meth:`~PhaseStrategy.review` of each once the problems are solved.
A new kind is one subclass and one registry line.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from cacto_cli.learning.biased_sampling import disagreement_scores, draw_biased_states, value_gradient_scores
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.rollout import policy_rollout
from cacto_cli.learning.state import TrainingState
from cacto_cli.learning.to_log import CHALLENGER_STAGE, PhaseLog
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.settings import TrainingSettings
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor import Executor
from cacto_cli.to.tasks import OCPTask

WarmStart = tuple[np.ndarray | None, np.ndarray | None]  # (states, controls); None: the naive one


@dataclass
class PhaseContext:
    """What a TO phase's strategies read and may change."""

    state: TrainingState
    problem: OptimalControlProblem
    settings: TrainingSettings
    reporter: Reporter
    pool: Executor
    label: str  # "TO phase 3", for the lines it prints
    should_stop: Callable[[], bool]
    log: PhaseLog | None = None  # the phase's lines of the per-problem TO log

    @property
    def iteration(self) -> int:
        """Index of the iteration the phase belongs to (0: the first)."""
        return self.state.counters.iteration


@dataclass
class PhaseProblems:
    """The phase's problems: initial states (P, n), start steps and horizons (P,)."""

    x_init: np.ndarray
    t0_steps: np.ndarray
    horizons: np.ndarray


class PhaseStrategy:
    """One ingredient of a TO phase; each hook's default leaves the phase as it is."""

    name: ClassVar[str]

    def applies(self, ctx: PhaseContext) -> bool:
        """Whether the strategy takes part in this phase."""
        return True

    def choose_states(self, ctx: PhaseContext, problems: PhaseProblems) -> dict[str, Any]:
        """Change the phase's initial states in place; returns fields of the metrics row."""
        return {}

    def warm_starts(self, ctx: PhaseContext, problems: PhaseProblems) -> Sequence[WarmStart] | None:
        """One warm start per problem, or None to leave the choice to the next strategy."""
        return None

    def review(
        self, ctx: PhaseContext, tasks: Sequence[OCPTask], results: list[SolveResult]
    ) -> tuple[list[SolveResult], dict[str, Any]]:
        """The results to keep (one per task) and fields of the metrics row."""
        return results, {}


class BiasedSampling(PhaseStrategy):
    """After the first iteration, the share ``biased_sampling`` of the states chosen by score
    (:mod:`cacto_cli.learning.biased_sampling`); drawn after the uniform states, so nothing else moves."""

    name = "biased_sampling"

    def applies(self, ctx: PhaseContext) -> bool:
        # No draw at 0: the runs made before the setting.
        return ctx.iteration > 0 and ctx.settings.biased_sampling > 0

    def choose_states(self, ctx: PhaseContext, problems: PhaseProblems) -> dict[str, Any]:
        system, settings, state = ctx.problem.system, ctx.settings, ctx.state
        if settings.biased_score == "disagreement":
            score = disagreement_scores(state.actor, state.critic, ctx.problem, system.horizon)
        else:
            score = value_gradient_scores(state.critic, ctx.problem)
        draw = draw_biased_states(
            state.rng,
            problems.x_init,
            problems.t0_steps,
            np.asarray(system.sampling_low, dtype=float),
            np.asarray(system.sampling_high, dtype=float),
            settings.biased_sampling,
            settings.biased_candidates,
            score,
        )
        problems.x_init = draw.x_init
        ctx.reporter.line(draw.line(ctx.label))
        return draw.metrics()


class NaiveWarmStart(PhaseStrategy):
    """The first iteration has no policy yet: every problem starts from the solver's naive guess."""

    name = "naive"

    def applies(self, ctx: PhaseContext) -> bool:
        return ctx.iteration == 0

    def warm_starts(self, ctx: PhaseContext, problems: PhaseProblems) -> Sequence[WarmStart]:
        return [(None, None)] * len(problems.x_init)


class PolicyWarmStart(PhaseStrategy):
    """CACTO's warm start: the actor's rollout from each initial state."""

    name = "policy"

    def applies(self, ctx: PhaseContext) -> bool:
        return ctx.iteration > 0

    def warm_starts(self, ctx: PhaseContext, problems: PhaseProblems) -> Sequence[WarmStart]:
        return policy_rollout(
            ctx.state.actor, ctx.problem, problems.x_init, problems.t0_steps, problems.horizons
        )


class NaiveChallenger(PhaseStrategy):
    """Solve a share ``compare_naive`` of the policy-warm-started problems again from the naive warm
    start and keep, per problem, the solved result of lower cost.

    A policy that steers into a poor local minimum (through an obstacle, say) warm-starts TO into
    that same minimum, and the buffer then teaches the critic and the actor the poor solution; the
    naive warm start is the independent second opinion. The problems are spread evenly over the
    phase (no random draw, so the sampler's sequence is that of a run without the setting).
    """

    name = "challenger"

    def applies(self, ctx: PhaseContext) -> bool:
        return ctx.iteration > 0 and ctx.settings.compare_naive > 0

    def review(
        self, ctx: PhaseContext, tasks: Sequence[OCPTask], results: list[SolveResult]
    ) -> tuple[list[SolveResult], dict[str, Any]]:
        share = ctx.settings.compare_naive
        chosen = [
            i
            for i, result in enumerate(results)
            if math.floor((i + 1) * share) > math.floor(i * share) and not result.fallback
        ]
        started = time.perf_counter()
        challengers = [tasks[i].naive() for i in chosen]
        log = ctx.log
        naive = ctx.pool.solve_all(
            challengers,
            value_gradients=True,
            label=f"{ctx.label}, naive challenger",
            fallback=False,
            should_stop=ctx.should_stop,
            on_result=None if log is None else log.callback(challengers, CHALLENGER_STAGE, chosen),
        )
        if log is not None:
            log.add_challenger(challengers, naive, chosen)
        ctx.state.counters.to_timeouts += ctx.pool.last_phase.timeouts
        kept = list(results)
        better = 0
        gains = []
        for i, challenger in zip(chosen, naive, strict=True):
            if not challenger.success or challenger.value_gradient is None:
                continue
            first = results[i]
            if first.success and first.value_gradient is not None:
                if challenger.total_cost >= first.total_cost:
                    continue
                gains.append(first.total_cost - challenger.total_cost)
            better += 1
            kept[i] = challenger
        mean_gain = float(np.mean(gains)) if gains else 0.0
        ctx.reporter.line(
            f"{ctx.label}: naive challenger solved {sum(r.success for r in naive)} of {len(chosen)}, "
            f"{better} of lower cost than the policy's warm start kept"
            + (f" (mean gain {mean_gain:.4g})" if gains else "")
        )
        return kept, {
            "naive_challenged": len(chosen),
            "naive_better": better,
            "naive_mean_gain": mean_gain,
            "seconds_naive_challenger": time.perf_counter() - started,
        }


# The phase's strategies in the order they are asked (a new kind: one class, one line here).
PHASE_STRATEGIES: dict[str, type[PhaseStrategy]] = {
    BiasedSampling.name: BiasedSampling,
    NaiveWarmStart.name: NaiveWarmStart,
    PolicyWarmStart.name: PolicyWarmStart,
    NaiveChallenger.name: NaiveChallenger,
}
