"""Learning-rate schedules of the critic's and the actor's Adam optimizers (``training.lr_schedule``).

The learning rate is a function of the number of network updates done, which the checkpoint
stores, so a resumed run continues on the same curve as an uninterrupted one.
"""

from __future__ import annotations

import math

import torch


def lr_factor(schedule: str, updates: int, max_updates: int, final: float) -> float:
    """The fraction of the initial learning rate for the update that follows ``updates`` ones.

    ``constant``: 1. ``cosine``: f + (1 − f)·½(1 + cos(π·min(n, N)/N)) with f = ``final`` and
    N = ``max_updates``: 1 at n = 0, f from n = N on (the last iteration may pass N).
    """
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"unknown learning-rate schedule {schedule!r}")
    progress = min(updates, max_updates) / max_updates
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * progress))


def set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Every parameter group of ``optimizer`` takes the learning rate ``lr`` from its next step."""
    for group in optimizer.param_groups:
        group["lr"] = float(lr)


def learning_rate(optimizer: torch.optim.Optimizer) -> float:
    """The learning rate of an optimizer with one parameter group."""
    return float(optimizer.param_groups[0]["lr"])
