"""Training checkpoints ``checkpoints/NNNNNNN.h5`` (SPEC §9): networks, optimizers, RNGs, counters.

Architecture specs are JSON attributes, so a checkpoint rebuilds its networks without the config.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cacto_cli.learning.networks import Actor, Critic, actor_from_spec, critic_from_spec
from cacto_cli.storage import (
    atomic_h5_write,
    read_dataset,
    read_h5,
    read_json_attr,
    read_optimizer_state,
    read_rng_states,
    read_tensor_dict,
    write_dataset,
    write_json_attr,
    write_optimizer_state,
    write_rng_states,
    write_tensor_dict,
)

__all__ = [
    "Checkpoint",
    "PolicyCheckpoint",
    "checkpoint_path",
    "latest_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "network_digest",
    "read_to_limits",
    "save_checkpoint",
]

FORMAT = "cacto-checkpoint"
FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
_NAME = re.compile(r"^(\d{7,})\.h5$")
TO_LIMITS_ATTR = "to_limits"


@dataclass
class Checkpoint:
    """Everything a checkpoint file holds, with the networks rebuilt and their weights loaded."""

    path: Path
    actor: Actor
    critic: Critic
    target_critic: Critic
    actor_optimizer_state: dict[str, Any]
    critic_optimizer_state: dict[str, Any]
    rng_states: dict[str, Any]
    counters: dict[str, int]
    config_hash: str
    metadata: dict[str, Any] = field(default_factory=dict)
    buffer_digest: str = ""  # SHA-256 of the buffer file written with it ("" in older checkpoints)
    # Inside an iteration: its metrics row so far (the TO phase's fields) and the losses of its
    # updates so far, one row of (value, gradient, actor) per update, so that a resumed iteration
    # writes the row the uninterrupted run writes. Empty at iteration ends and in older checkpoints.
    pending_row: dict[str, Any] = field(default_factory=dict)
    pending_losses: np.ndarray | None = None
    # The TO limits measured for `to.max_iter: auto` / `to.max_seconds: auto` (learning/to_limits.py);
    # empty when none is auto and in older checkpoints.
    to_limits: dict[str, Any] = field(default_factory=dict)

    def restore_optimizers(
        self, actor_optimizer: torch.optim.Optimizer, critic_optimizer: torch.optim.Optimizer
    ) -> None:
        """Load the saved states into optimizers built over ``self.actor`` / ``self.critic``."""
        actor_optimizer.load_state_dict(self.actor_optimizer_state)
        critic_optimizer.load_state_dict(self.critic_optimizer_state)


def checkpoint_path(run_dir: str | os.PathLike[str], updates: int) -> Path:
    """``RUN_DIR/checkpoints/NNNNNNN.h5`` for a number of updates (7-digit zero padding)."""
    if updates < 0:
        raise ValueError("updates must be >= 0")
    return Path(run_dir) / CHECKPOINT_DIR / f"{int(updates):07d}.h5"


def list_checkpoints(run_dir: str | os.PathLike[str]) -> list[tuple[int, Path]]:
    """Checkpoints of a run as (updates, path), sorted by updates; temporary files are skipped."""
    directory = Path(run_dir) / CHECKPOINT_DIR
    if not directory.is_dir():
        return []
    found = []
    for entry in directory.iterdir():
        match = _NAME.match(entry.name)
        if match and entry.is_file():
            found.append((int(match.group(1)), entry))
    return sorted(found)


def latest_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    """Path of the checkpoint with the most updates, or None when the run has none."""
    found = list_checkpoints(run_dir)
    return found[-1][1] if found else None


def _write_network(handle: Any, name: str, network: Actor | Critic) -> None:
    group = handle.create_group(name)
    write_json_attr(group, "spec", network.spec())
    write_tensor_dict(group, network.state_dict())


def save_checkpoint(
    path: str | os.PathLike[str],
    *,
    actor: Actor,
    critic: Critic,
    target_critic: Critic,
    actor_optimizer: torch.optim.Optimizer,
    critic_optimizer: torch.optim.Optimizer,
    rng_states: dict[str, Any],
    counters: dict[str, int],
    config_hash: str,
    metadata: dict[str, Any],
    buffer_digest: str = "",
    pending_row: dict[str, Any] | None = None,
    pending_losses: np.ndarray | None = None,
    to_limits: dict[str, Any] | None = None,
) -> None:
    """Write a checkpoint atomically: a crash mid-write leaves any previous file readable.

    ``buffer_digest``: the SHA-256 of the replay-buffer file that goes with this checkpoint;
    ``pending_row``, ``pending_losses``: the unfinished iteration's metrics (see :class:`Checkpoint`);
    ``to_limits``: the measured TO limits of a run with ``auto`` ones.
    """
    with atomic_h5_write(path) as handle:
        handle.attrs["format"] = FORMAT
        handle.attrs["format_version"] = FORMAT_VERSION
        handle.attrs["config_hash"] = str(config_hash)
        if buffer_digest:
            handle.attrs["buffer_sha256"] = buffer_digest
        write_json_attr(handle, "counters", {str(k): int(v) for k, v in counters.items()})
        write_json_attr(handle, "metadata", metadata)
        if pending_row:
            write_json_attr(handle, "pending_row", pending_row)
        if to_limits:
            write_json_attr(handle, TO_LIMITS_ATTR, to_limits)
        if pending_losses is not None and len(pending_losses):
            write_dataset(handle, "pending_losses", np.asarray(pending_losses, dtype=np.float64))
        _write_network(handle, "actor", actor)
        _write_network(handle, "critic", critic)
        _write_network(handle, "target_critic", target_critic)
        optimizers = handle.create_group("optimizers")
        write_optimizer_state(optimizers.create_group("actor"), actor_optimizer)
        write_optimizer_state(optimizers.create_group("critic"), critic_optimizer)
        write_rng_states(handle.create_group("rng"), rng_states)


def load_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """Read a checkpoint; a missing or damaged file raises a one-line ``UserInputError``."""
    file_path = Path(path)
    with read_h5(file_path, "checkpoint") as handle:
        if handle.attrs.get("format") != FORMAT:
            raise ValueError(f"format attribute is {handle.attrs.get('format')!r}")
        if int(handle.attrs["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"unsupported format_version {handle.attrs['format_version']}")
        actor = actor_from_spec(read_json_attr(handle["actor"], "spec"))
        actor.load_state_dict(read_tensor_dict(handle["actor"]))
        critic = critic_from_spec(read_json_attr(handle["critic"], "spec"))
        critic.load_state_dict(read_tensor_dict(handle["critic"]))
        target = critic_from_spec(read_json_attr(handle["target_critic"], "spec"))
        target.load_state_dict(read_tensor_dict(handle["target_critic"]))
        counters = read_json_attr(handle, "counters")
        metadata = read_json_attr(handle, "metadata")
        if not isinstance(counters, dict) or not isinstance(metadata, dict):
            raise ValueError("counters and metadata must be JSON objects")
        for name, value in counters.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"counter {name!r} must be a non-negative integer, got {value!r}")
        return Checkpoint(
            path=file_path,
            actor=actor,
            critic=critic,
            target_critic=target,
            actor_optimizer_state=read_optimizer_state(handle["optimizers/actor"]),
            critic_optimizer_state=read_optimizer_state(handle["optimizers/critic"]),
            rng_states=read_rng_states(handle["rng"]),
            counters={str(k): int(v) for k, v in counters.items()},
            config_hash=str(handle.attrs["config_hash"]),
            metadata=metadata,
            buffer_digest=str(handle.attrs.get("buffer_sha256", "")),
            pending_row=_pending_row(handle),
            pending_losses=_pending_losses(handle),
            to_limits=_to_limits(handle),
        )


def _pending_row(handle: Any) -> dict[str, Any]:
    if "pending_row" not in handle.attrs:
        return {}
    row = read_json_attr(handle, "pending_row")
    if not isinstance(row, dict) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in row.values()
    ):
        raise ValueError("pending_row must be a JSON object of numbers")
    return {str(k): v for k, v in row.items()}


def _to_limits(handle: Any) -> dict[str, Any]:
    if TO_LIMITS_ATTR not in handle.attrs:
        return {}
    record = read_json_attr(handle, TO_LIMITS_ATTR)
    if not isinstance(record, dict):
        raise ValueError(f"{TO_LIMITS_ATTR} must be a JSON object")
    return {str(k): v for k, v in record.items()}


def read_to_limits(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The measured TO limits a checkpoint holds (without loading its networks); {} when none."""
    with read_h5(Path(path), "checkpoint") as handle:
        return _to_limits(handle)


def _pending_losses(handle: Any) -> np.ndarray | None:
    if "pending_losses" not in handle:
        return None
    losses = np.asarray(read_dataset(handle, "pending_losses"), dtype=np.float64)
    if losses.ndim != 2 or losses.shape[1] != 3:
        raise ValueError(f"pending_losses must have 3 columns, got shape {losses.shape}")
    return losses


def network_digest(network: Actor | Critic) -> str:
    """Short SHA-256 of a network's spec and weights: what a cached result of its policy depends on."""
    digest = hashlib.sha256(json.dumps(network.spec(), sort_keys=True).encode())
    for name, tensor in sorted(network.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


@dataclass
class PolicyCheckpoint:
    """The networks (in eval mode) and counters of one checkpoint, with the actor's digest."""

    path: Path
    actor: Actor
    critic: Critic
    counters: dict[str, int]
    digest: str

    @classmethod
    def of(cls, checkpoint: Checkpoint) -> PolicyCheckpoint:
        """The policy part of a loaded checkpoint."""
        checkpoint.actor.eval()
        checkpoint.critic.eval()
        return cls(
            checkpoint.path,
            checkpoint.actor,
            checkpoint.critic,
            dict(checkpoint.counters),
            network_digest(checkpoint.actor),
        )

    @property
    def name(self) -> str:
        """The file stem, e.g. ``0000040``."""
        return self.path.stem

    @property
    def updates(self) -> int:
        """Number of updates when it was written."""
        return int(self.counters.get("updates", int(self.path.stem)))

    @property
    def to_episodes(self) -> int:
        """Number of TO episodes used for training so far."""
        return int(self.counters.get("to_episodes", 0))

    def info(self) -> dict[str, Any]:
        """JSON description."""
        return {
            "file": str(self.path),
            "name": self.name,
            "updates": self.updates,
            "to_episodes": self.to_episodes,
            "iteration": int(self.counters.get("iteration", 0)),
            "actor_digest": self.digest,
        }
