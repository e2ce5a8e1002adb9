"""Checkpoint save and restore of a training run, crash-consistent with its replay buffer file."""

from __future__ import annotations

import os
from dataclasses import asdict, astuple
from pathlib import Path

import numpy as np

from cacto_cli.errors import UserInputError
from cacto_cli.files import crash_point, fsync_dir
from cacto_cli.learning.checkpoint import load_checkpoint, save_checkpoint
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.state import Counters, TrainingState
from cacto_cli.learning.to_limits import MeasuredLimits
from cacto_cli.learning.update_rule import UpdateStats
from cacto_cli.run_dir import RunDir
from cacto_cli.storage import capture_rng_states, file_digest, restore_rng_states


def save_state(run: RunDir, state: TrainingState, config_hash: str) -> Path:
    """Write the buffer and the checkpoint for the current number of updates, crash-consistently.

    The buffer goes to ``buffer.next.h5`` first, then the checkpoint (which records the buffer
    file's SHA-256), then the buffer file is renamed to ``buffer.h5``. Each write is atomic, and
    a kill between them leaves a state :func:`restore_state` settles: a ``buffer.next.h5`` that the
    latest checkpoint names is completed, any other is dropped.
    """
    loaded = run.loaded
    crash_point("buffer")
    next_path = run.next_buffer_path
    state.buffer.save(next_path)
    digest = file_digest(next_path)
    state.counters.buffer_total_added = state.buffer.total_added
    crash_point("between")
    path = run.checkpoint_path(state.counters.updates)
    save_checkpoint(
        path,
        actor=state.actor,
        critic=state.critic,
        target_critic=state.target_critic,
        actor_optimizer=state.actor_optimizer,
        critic_optimizer=state.critic_optimizer,
        rng_states=capture_rng_states(state.rng),
        counters=asdict(state.counters),
        config_hash=config_hash,
        metadata={
            "system": loaded.system.name,
            "cost": loaded.cost.name,
            "state_names": list(loaded.system.state_names),
            "control_names": list(loaded.system.control_names),
            "dt": loaded.system.dt,
            "horizon": loaded.system.horizon,
        },
        buffer_digest=digest,
        pending_row=state.pending_row,
        pending_losses=np.array([astuple(stats) for stats in state.losses], dtype=np.float64).reshape(-1, 3),
        to_limits=state.to_limits.record() if run.settings.to.auto_limits else None,
    )
    crash_point("rename")
    os.replace(next_path, run.buffer_path)
    fsync_dir(run.path)
    crash_point("saved")
    return path


def settle_buffer(run: RunDir, expected: str) -> None:
    """Finish or undo a save that a kill interrupted: keep the buffer file the checkpoint names."""
    next_path, path = run.next_buffer_path, run.buffer_path
    if next_path.is_file():
        if expected and file_digest(next_path) == expected:
            os.replace(next_path, path)  # killed after the checkpoint, before the rename
            fsync_dir(run.path)
        else:
            next_path.unlink()  # killed before its checkpoint was written
    if expected and path.is_file() and file_digest(path) != expected:
        raise UserInputError(
            f"{path}: does not match the latest checkpoint (its SHA-256 differs from the one "
            "the checkpoint recorded); the file was changed or damaged"
        )


def restore_state(run: RunDir, state: TrainingState) -> Path:
    """Load the latest checkpoint and buffer of the run directory into ``state``; returns the
    checkpoint's path. The optimizers' learning rates are the caller's (they follow the counters)."""
    path = run.latest_checkpoint()
    if path is None:
        raise UserInputError(f"{run.path}: no checkpoint to resume from (checkpoints/ is empty)")
    checkpoint = load_checkpoint(path)
    if not run.accepts_hash(checkpoint.config_hash):
        raise UserInputError(f"{path}: written for a different configuration than {run.config_path}")
    state.actor.load_state_dict(checkpoint.actor.state_dict())
    state.critic.load_state_dict(checkpoint.critic.state_dict())
    state.target_critic.load_state_dict(checkpoint.target_critic.state_dict())
    checkpoint.restore_optimizers(state.actor_optimizer, state.critic_optimizer)
    known = set(asdict(Counters()))
    state.counters = Counters(**{k: v for k, v in checkpoint.counters.items() if k in known})
    settle_buffer(run, checkpoint.buffer_digest)
    buffer = ReplayBuffer.load(run.buffer_path)
    if buffer.total_added != state.counters.buffer_total_added:
        raise UserInputError(
            f"{run.buffer_path}: holds {buffer.total_added} records but {path} expects "
            f"{state.counters.buffer_total_added}; the buffer was written after that checkpoint"
        )
    state.buffer = buffer
    state.pending_row = dict(checkpoint.pending_row)
    try:
        state.to_limits = MeasuredLimits.from_record(checkpoint.to_limits)
    except (TypeError, ValueError) as exc:
        raise UserInputError(f"{path}: to_limits is damaged ({exc})") from None
    losses = checkpoint.pending_losses
    state.losses = [] if losses is None else [UpdateStats(*map(float, row)) for row in losses]
    restore_rng_states(checkpoint.rng_states, state.rng)
    return path
