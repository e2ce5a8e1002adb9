"""What changes with the progress of a run: K_i updates per iteration and the learning rates."""

from __future__ import annotations

from collections.abc import Sequence

from cacto_cli.learning.lr_schedule import learning_rate, lr_factor, set_learning_rate
from cacto_cli.learning.state import TrainingState
from cacto_cli.settings import TrainingSettings


def updates_for_iteration(schedule: Sequence[int], iteration: int) -> int:
    """K_i: the schedule's entry for the iteration; its last value repeats once it runs out."""
    return int(schedule[min(iteration, len(schedule) - 1)])


def schedule_learning_rates(state: TrainingState, settings: TrainingSettings) -> None:
    """Give both optimizers the learning rates of the next update, lr(updates done)
    (``training.lr_schedule``); a constant schedule leaves them as they are."""
    if settings.lr_schedule == "constant":
        return
    factor = lr_factor(settings.lr_schedule, state.counters.updates, settings.max_updates, settings.lr_final)
    set_learning_rate(state.critic_optimizer, settings.lr_critic * factor)
    set_learning_rate(state.actor_optimizer, settings.lr_actor * factor)


def learning_rate_fields(state: TrainingState, settings: TrainingSettings) -> dict[str, float]:
    """The learning rates the optimizers hold, for the metrics (none with a constant schedule)."""
    if settings.lr_schedule == "constant":
        return {}
    return {
        "lr_critic": learning_rate(state.critic_optimizer),
        "lr_actor": learning_rate(state.actor_optimizer),
    }
