"""The update phase of an iteration: K_i network updates on batches drawn from the replay buffer,
compiled or eager, with the periodic checkpoints inside it."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from cacto_cli.errors import InternalFailure
from cacto_cli.learning.compiled_update import CompilationFailed, CompiledUpdate, compile_decision
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.schedules import schedule_learning_rates
from cacto_cli.learning.state import StopRequested, TrainingState
from cacto_cli.learning.update_rule import UpdateSettings, UpdateStats, update_step
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.settings import TrainingSettings


class NetworkUpdater:
    """One network update of a run, compiled when ``training.compile`` asks for it and the plugin's
    functions translate to torch; the eager :func:`update_step` otherwise (and after a failed
    compilation)."""

    def __init__(
        self,
        state: TrainingState,
        problem: OptimalControlProblem,
        settings: TrainingSettings,
        device: torch.device,
        reporter: Reporter,
    ) -> None:
        self.state = state
        self.problem = problem
        self.settings = UpdateSettings.of(settings)
        self.reporter = reporter
        self.compiled = self._build_compiled(settings.compile, device)

    def _build_compiled(self, setting: str, device: torch.device) -> CompiledUpdate | None:
        use, line = compile_decision(setting, device)
        if line:
            self.reporter.line(line)
        if not use:
            return None
        dynamics = self.problem.torch_function("dynamics")
        running_cost = self.problem.torch_function("running_cost")
        if dynamics is None or running_cost is None:
            self.reporter.line("training.compile: the eager update runs (see the note above)")
            return None
        state = self.state
        return CompiledUpdate(
            state.actor,
            state.critic,
            state.target_critic,
            state.actor_optimizer,
            state.critic_optimizer,
            dynamics,
            running_cost,
            self.problem.system.dt,
            self.settings,
            notice=self.reporter.line,
        )

    def __call__(
        self, batch: dict[str, torch.Tensor], weights: torch.Tensor | None
    ) -> tuple[UpdateStats, torch.Tensor]:
        """One update, compiled or eager."""
        state = self.state
        if self.compiled is None:
            return update_step(
                batch,
                weights,
                state.networks,
                state.actor_optimizer,
                state.critic_optimizer,
                self.problem,
                self.settings,
            )
        try:
            losses, td_errors = self.compiled(batch, weights)
        except CompilationFailed as exc:
            self.reporter.line(f"training.compile: compilation failed ({exc}); the eager update runs")
            self.compiled = None
            return self(batch, weights)
        return UpdateStats(*losses), td_errors

    def take_compile_seconds(self) -> float:
        """Seconds spent compiling since the last call (0 for the eager update)."""
        return self.compiled.take_compile_seconds() if self.compiled else 0.0


def run_updates(
    state: TrainingState,
    update: NetworkUpdater,
    count: int,
    settings: TrainingSettings,
    device: torch.device,
    reporter: Reporter,
    should_stop: Callable[[], bool],
    save: Callable[[], Path],
    latest_checkpoint: Callable[[], Path | None],
) -> float:
    """The update phase of the current iteration, from wherever it stopped, to ``count`` updates;
    returns its seconds. ``save`` writes the periodic checkpoints (every ``checkpoint_every``);
    ``latest_checkpoint`` names the last one in the message of a non-finite loss."""
    started = time.perf_counter()
    counters, buffer = state.counters, state.buffer
    remaining = count - counters.updates_in_iteration
    with reporter.updates(f"updates {counters.iteration + 1}", remaining) as advance:
        while counters.updates_in_iteration < count:
            if should_stop():
                raise StopRequested
            sample, indices, weights = buffer.sample(settings.batch_size, state.rng)
            batch = {k: torch.as_tensor(v, device=device) for k, v in sample.items()}
            batch = {k: (v.float() if v.is_floating_point() else v) for k, v in batch.items()}
            w = torch.as_tensor(weights, dtype=torch.float32, device=device) if buffer.prioritized else None
            stats, td_errors = update(batch, w)
            if not all(math.isfinite(v) for v in asdict(stats).values()):
                last = latest_checkpoint()  # none yet: a new run's directory is removed
                where = f"the last good checkpoint is {last}" if last else "no checkpoint was written yet"
                raise InternalFailure(
                    f"non-finite loss at update {counters.updates + 1} ({asdict(stats)}); {where}"
                )
            if buffer.prioritized:
                buffer.update_priorities(indices, td_errors.cpu().numpy())
            state.losses.append(stats)
            counters.updates += 1
            counters.updates_in_iteration += 1
            schedule_learning_rates(state, settings)
            advance(1)
            if counters.updates % settings.checkpoint_every == 0 and counters.updates_in_iteration < count:
                save()
    return time.perf_counter() - started


def loss_summary(losses: Sequence[UpdateStats]) -> dict[str, float]:
    """Mean losses of a block of updates (NaN for none)."""
    if not losses:
        return {"critic_value_loss": math.nan, "critic_gradient_loss": math.nan, "actor_loss": math.nan}
    return {
        "critic_value_loss": float(np.mean([s.value_loss for s in losses])),
        "critic_gradient_loss": float(np.mean([s.gradient_loss for s in losses])),
        "actor_loss": float(np.mean([s.actor_loss for s in losses])),
    }
