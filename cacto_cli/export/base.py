"""What every export format receives and provides (one format = one module)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cacto_cli.learning.networks import Actor, Critic

INPUT_NAME = "x_aug"
OUTPUT_NAMES = {"actor": "control", "critic": "value"}


@dataclass(frozen=True)
class ExportRequest:
    """One network to write to ``path``.

    ``example`` is a float32 batch of raw augmented states used for tracing; ``metadata`` holds
    JSON-serializable key/value pairs that formats with a metadata store embed in the file.
    """

    network: Actor | Critic
    what: str
    example: torch.Tensor
    path: Path
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def input_name(self) -> str:
        return INPUT_NAME

    @property
    def output_name(self) -> str:
        return OUTPUT_NAMES[self.what]


@dataclass(frozen=True)
class ExportFormat:
    """A format: file suffix, writer and evaluator of a written file.

    ``write`` returns format details for the manifest; ``evaluate`` runs the saved file on raw
    states (B, n + 1) and returns the outputs with a leading batch axis. ``batched`` formats take a
    (batch, n + 1) input; the others take one column x̃ of shape (n + 1, 1).
    """

    name: str
    suffix: str
    write: Callable[[ExportRequest], dict[str, Any]]
    evaluate: Callable[[Path, np.ndarray], np.ndarray]
    batched: bool


@dataclass(frozen=True)
class RunInfo:
    """What an export records about the run and checkpoint it came from."""

    system: str
    cost: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    dt: float
    horizon: int
    config_hash: str
    checkpoint: Path
    updates: int
    sampling_low: tuple[float, ...]
    sampling_high: tuple[float, ...]

    @property
    def horizon_time(self) -> float:
        """T·dt, the end of the time range the networks were trained on."""
        return self.horizon * self.dt
