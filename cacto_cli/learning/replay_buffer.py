"""Ring replay buffer of TO records, uniform or prioritized, stored as ``buffer.h5`` (SPEC §9)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.storage import atomic_h5_write, read_dataset, read_h5, write_dataset

__all__ = ["ReplayBuffer", "buffer_bytes", "check_buffer_fits"]

FORMAT = "cacto-replay-buffer"
FORMAT_VERSION = 1

# (units, symbolic shape) written as dataset attributes so the file explains itself.
_FIELD_DOCS: dict[str, tuple[str, str]] = {
    "state": ("raw state components; last column time [s]", "(size, n_state + 1)"),
    "cost_to_go": ("cost", "(size,)"),
    "next_state": ("raw state components; last column time [s]; zeros where done", "(size, n_state + 1)"),
    "value_gradient": ("cost per state unit", "(size, n_state)"),
    "done": ("bool", "(size,)"),
    "terminal": ("bool", "(size,)"),
    "priorities": ("|TD error| + epsilon", "(size,)"),
}


def buffer_bytes(capacity: int, n_state: int) -> int:
    """Memory of a buffer of ``capacity`` records: state, next state (n+1 each), V_x (n), cost-to-go
    and priority as float64, two flags."""
    return int(capacity) * ((3 * int(n_state) + 4) * 8 + 2)


def memory_bytes() -> int | None:
    """Physical memory of this machine, or None where the platform does not say."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_buffer_fits(capacity: int, n_state: int) -> None:
    """Refuse a capacity whose arrays would need more than half the machine's memory (ValueError)."""
    needed, available = buffer_bytes(capacity, n_state), memory_bytes()
    if available is not None and needed > available // 2:
        raise ValueError(
            f"{capacity} records need {needed / 2**30:.3g} GiB, more than half of this machine's "
            f"{available / 2**30:.3g} GiB"
        )


class ReplayBuffer:
    """Fixed-capacity ring of records from :func:`~cacto_cli.learning.targets.transition_records`.

    Prioritized mode samples P(i) ∝ p_i^α with importance weights (N·P(i))^-β divided by the
    largest weight over the buffer, (N·P_min)^-β, so weights are ≤ 1 and comparable across
    batches. New records get the largest priority seen so far.
    """

    def __init__(
        self,
        capacity: int,
        n_state: int,
        prioritized: bool = False,
        alpha: float = 0.6,
        beta: float = 0.4,
        epsilon: float = 1e-6,
    ) -> None:
        if capacity <= 0:
            raise ValueError("capacity must be positive")
        if n_state <= 0:
            raise ValueError("n_state must be positive")
        if alpha < 0 or beta < 0 or epsilon <= 0:
            raise ValueError("alpha and beta must be >= 0 and epsilon > 0")
        self.capacity = int(capacity)
        self.n_state = int(n_state)
        self.prioritized = bool(prioritized)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.epsilon = float(epsilon)
        self.size = 0
        self.position = 0
        self.total_added = 0
        self.max_priority = 1.0
        n = self.n_state
        self.data: dict[str, np.ndarray] = {
            "state": np.zeros((capacity, n + 1)),
            "cost_to_go": np.zeros(capacity),
            "next_state": np.zeros((capacity, n + 1)),
            "value_gradient": np.zeros((capacity, n)),
            "done": np.zeros(capacity, dtype=bool),
            "terminal": np.zeros(capacity, dtype=bool),
        }
        self.priorities = np.zeros(capacity)

    def __len__(self) -> int:
        return self.size

    def _field_shape(self, name: str) -> tuple[int, ...]:
        return self.data[name].shape[1:]

    def add(self, records: dict[str, np.ndarray]) -> None:
        """Append records (all fields, equal length), overwriting the oldest when full."""
        missing = set(self.data) - set(records)
        if missing:
            raise ValueError(f"records lack fields: {', '.join(sorted(missing))}")
        arrays = {name: np.asarray(records[name]) for name in self.data}
        count = arrays["state"].shape[0]
        for name, array in arrays.items():
            if array.shape != (count, *self._field_shape(name)):
                raise ValueError(
                    f"field {name!r} has shape {array.shape}, expected {(count, *self._field_shape(name))}"
                )
        if count == 0:
            return
        slots = (self.position + np.arange(count)) % self.capacity
        keep = slice(max(0, count - self.capacity), count)  # earlier ones would be overwritten
        for name, array in arrays.items():
            self.data[name][slots[keep]] = array[keep]
        self.priorities[slots[keep]] = self.max_priority
        self.position = int((self.position + count) % self.capacity)
        self.size = min(self.size + count, self.capacity)
        self.total_added += count

    def probabilities(self) -> np.ndarray:
        """Sampling probabilities of the stored records (uniform unless prioritized)."""
        if self.size == 0:
            raise ValueError("the replay buffer is empty")
        if not self.prioritized:
            return np.full(self.size, 1.0 / self.size)
        scaled = self.priorities[: self.size] ** self.alpha
        return scaled / scaled.sum()

    def sample(
        self, batch_size: int, rng: np.random.Generator
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """Draw ``batch_size`` records with replacement: (batch, slot indices, weights)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if batch_size <= 0:
            raise ValueError("batch_size must be positive")
        if self.prioritized:
            probs = self.probabilities()
            indices = rng.choice(self.size, size=batch_size, replace=True, p=probs)
            weights = (self.size * probs[indices]) ** -self.beta
            weights /= (self.size * probs.min()) ** -self.beta
        else:
            indices = rng.integers(0, self.size, size=batch_size)
            weights = np.ones(batch_size)
        batch = {name: array[indices] for name, array in self.data.items()}
        return batch, indices, weights

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set p_i = |δ_i| + ε for the sampled slots."""
        idx = np.asarray(indices, dtype=np.int64)
        priorities = np.abs(np.asarray(td_errors, dtype=np.float64)).reshape(-1) + self.epsilon
        if idx.shape != priorities.shape:
            raise ValueError("indices and td_errors must have the same length")
        if idx.size and (idx.min() < 0 or idx.max() >= self.size):
            raise ValueError("priority index outside the filled part of the buffer")
        if not np.all(np.isfinite(priorities)):
            raise ValueError("td_errors must be finite")
        self.priorities[idx] = priorities
        if priorities.size:
            self.max_priority = max(self.max_priority, float(priorities.max()))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the filled slots in ring (slot) order and the counters, atomically."""
        with atomic_h5_write(path) as handle:
            handle.attrs["format"] = FORMAT
            handle.attrs["format_version"] = FORMAT_VERSION
            for key in ("capacity", "n_state", "size", "position", "total_added"):
                handle.attrs[key] = int(getattr(self, key))
            for key in ("alpha", "beta", "epsilon", "max_priority"):
                handle.attrs[key] = float(getattr(self, key))
            handle.attrs["prioritized"] = self.prioritized
            handle.attrs["order"] = "ring slots 0..size-1; the next record goes to slot position"
            fields = {**self.data, "priorities": self.priorities}
            for name, array in fields.items():
                dataset = write_dataset(handle, name, array[: self.size])
                units, shape = _FIELD_DOCS[name]
                dataset.attrs["units"] = units
                dataset.attrs["shape"] = shape

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReplayBuffer:
        """Restore a buffer written by :meth:`save`, counters and ring position included."""
        file_path = Path(path)
        with read_h5(file_path, "replay buffer") as handle:
            attrs: dict[str, Any] = dict(handle.attrs)
            if attrs.get("format") != FORMAT:
                raise ValueError(f"format attribute is {attrs.get('format')!r}, expected {FORMAT!r}")
            if int(attrs["format_version"]) != FORMAT_VERSION:
                raise ValueError(f"unsupported format_version {attrs['format_version']}")
            check_buffer_fits(int(attrs["capacity"]), int(attrs["n_state"]))
            buffer = cls(
                capacity=int(attrs["capacity"]),
                n_state=int(attrs["n_state"]),
                prioritized=bool(attrs["prioritized"]),
                alpha=float(attrs["alpha"]),
                beta=float(attrs["beta"]),
                epsilon=float(attrs["epsilon"]),
            )
            size, position = int(attrs["size"]), int(attrs["position"])
            total_added = int(attrs["total_added"])
            if not (0 <= size <= buffer.capacity and 0 <= position < buffer.capacity):
                raise ValueError(f"size {size} / position {position} do not fit the capacity")
            if total_added < size or (size < buffer.capacity and position != size):
                raise ValueError("counters are inconsistent")
            for name in (*buffer.data, "priorities"):
                target = buffer.priorities if name == "priorities" else buffer.data[name]
                stored = read_dataset(handle, name)
                if stored.shape != (size, *target.shape[1:]):
                    raise ValueError(f"dataset {name!r} has shape {stored.shape}")
                target[:size] = stored
            buffer.size, buffer.position, buffer.total_added = size, position, total_added
            buffer.max_priority = float(attrs["max_priority"])
        return buffer
