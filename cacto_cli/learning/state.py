"""Where a training run stands: its networks, optimizers, replay buffer, random generator and
counters (everything a checkpoint holds), and how a fresh one is built from a run's settings."""

from __future__ import annotations

import copy
import random
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from cacto_cli.contracts import System
from cacto_cli.errors import UserInputError
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.to_limits import MeasuredLimits
from cacto_cli.learning.update_rule import Networks, UpdateStats
from cacto_cli.settings import NetworkSettings, TrainingSettings


class StopRequested(Exception):
    """Raised inside the loop after Ctrl-C / SIGTERM, once the state is consistent."""


@dataclass
class Counters:
    """Where a run stands; saved in every checkpoint."""

    iteration: int = 0  # index of the iteration in progress
    to_done: int = 0  # 1 once the TO phase of that iteration has filled the buffer
    updates_in_iteration: int = 0
    updates: int = 0
    to_episodes: int = 0
    to_failures: int = 0
    buffer_total_added: int = 0
    to_fallbacks: int = 0  # TO problems solved again from the naive warm start
    to_timeouts: int = 0
    to_diverged_warm_starts: int = 0


@dataclass
class TrainingState:
    """Everything that defines where a run stands; a checkpoint saves and restores all of it."""

    actor: Actor
    critic: Critic
    target_critic: Critic
    actor_optimizer: torch.optim.Adam
    critic_optimizer: torch.optim.Adam
    buffer: ReplayBuffer
    rng: np.random.Generator
    counters: Counters = field(default_factory=Counters)
    losses: list[UpdateStats] = field(default_factory=list)  # the updates since the last row
    pending_row: dict[str, Any] = field(default_factory=dict)  # this iteration's TO-phase fields
    to_limits: MeasuredLimits = field(default_factory=MeasuredLimits)  # `auto` TO limits as measured

    @property
    def networks(self) -> Networks:
        """The three networks an update changes."""
        return Networks(self.actor, self.critic, self.target_critic)


def select_device(name: str) -> torch.device:
    """cpu | cuda | auto (cuda when available)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserInputError("training.device: cuda requested but no CUDA device is available")
    return torch.device(name)


def make_optimizer(network: torch.nn.Module, lr: float) -> torch.optim.Adam:
    """Adam over a network's parameters (the fused kernel: one pass over all tensors per step)."""
    return torch.optim.Adam(network.parameters(), lr=lr, fused=True)


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, NumPy and torch; return the generator that draws initial states and batches."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def initial_state(
    system: System, nets: NetworkSettings, training: TrainingSettings, device: torch.device, seed: int
) -> TrainingState:
    """A run's state before its first iteration: seeded generators, fresh networks, empty buffer.

    The order of the draws (seeding, the critic, the actor) fixes every initial weight.
    """
    rng = seed_everything(seed)
    horizon_time = system.horizon * system.dt
    angles = system.angle_indices if nets.embed_angles else ()
    critic = Critic(
        system.n,
        system.state_scale,
        horizon_time,
        kind=nets.critic_type,
        hidden=nets.critic_hidden,
        omega0=nets.omega0,
        angle_indices=angles,
    ).to(device)
    target_critic = copy.deepcopy(critic)
    actor = Actor(
        system.n,
        system.m,
        system.state_scale,
        horizon_time,
        hidden=nets.actor_hidden,
        output_bound=system.control_max if nets.actor_output == "tanh" else None,
        angle_indices=angles,
    ).to(device)
    buffer = ReplayBuffer(
        training.buffer_size,
        system.n,
        prioritized=training.prioritized,
        alpha=training.prioritized_alpha,
        beta=training.prioritized_beta,
        epsilon=training.prioritized_epsilon,
    )
    return TrainingState(
        actor,
        critic,
        target_critic,
        make_optimizer(actor, training.lr_actor),
        make_optimizer(critic, training.lr_critic),
        buffer,
        rng,
    )
