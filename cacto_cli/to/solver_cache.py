"""A least-recently-used cache of built TO solvers that stays within a byte budget.

A solver for horizon H holds the expanded expression graphs of the NLP and its derivatives, so its
memory grows linearly with H (measured: about 0.09 MB per stage for the double integrator and
0.1 MB for the Dubins car, including the workspace of its first solve). Training draws start steps
uniformly, so a worker meets every horizon sooner or later; keeping every solver it ever built
grew a car worker past 10 GB. The cache evicts the least recently used solvers instead.

Sizes come from the process's resident memory, measured around a solver's build and first solve.
That difference is exact only while the process grows into fresh memory: once solvers are evicted,
a new one reuses their freed blocks and measures as almost nothing (measured: the median fell from
105 to 13 KB per stage within 200 car solves, and the worker grew past 1.7 GB on a 768 MB budget).
So the bytes per stage are calibrated on the builds before the first eviction, and every size is at
least that rate times the solver's stages.
"""

from __future__ import annotations

import os
import statistics
import sys
from collections import OrderedDict
from collections.abc import Hashable, Iterator
from typing import Generic, TypeVar

Value = TypeVar("Value")

_PAGE_SIZE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
_SAMPLES_KEPT = 64
# Bytes per stage where resident memory cannot be read (measured on Linux: 0.09–0.1 MB for the
# shipped systems).
_DEFAULT_BYTES_PER_STAGE = 128 * 1024


def resident_bytes() -> int | None:
    """Resident set size of this process in bytes (Linux ``/proc``); None where unavailable."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[1]) * _PAGE_SIZE
    except (OSError, ValueError, IndexError):
        return None


class SolverCache(Generic[Value]):
    """Solvers by key, least recently used first out once their estimated bytes pass ``budget_bytes``.

    The entry just added is never evicted, so a single solver larger than the budget still works.
    """

    def __init__(self, budget_bytes: int) -> None:
        if budget_bytes <= 0:
            raise ValueError(f"budget_bytes must be positive, got {budget_bytes}")
        self.budget_bytes = int(budget_bytes)
        self._entries: OrderedDict[Hashable, tuple[Value, int]] = OrderedDict()
        self._bytes_per_stage: list[float] = []
        self.evictions = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def __iter__(self) -> Iterator[Hashable]:
        """Keys from least to most recently used."""
        return iter(list(self._entries))

    @property
    def total_bytes(self) -> int:
        """Estimated bytes of every cached solver."""
        return sum(size for _, size in self._entries.values())

    def get(self, key: Hashable) -> Value | None:
        """The cached solver (now the most recently used), or None."""
        entry = self._entries.get(key)
        if entry is None:
            return None
        self._entries.move_to_end(key)
        return entry[0]

    def estimate(self, measured_bytes: int | None, stages: int) -> int:
        """Bytes to charge for a new solver of ``stages`` stages whose build measured ``measured_bytes``."""
        fresh_memory = self.evictions == 0
        if fresh_memory and measured_bytes is not None and measured_bytes > 0 and stages > 0:
            self._bytes_per_stage.append(measured_bytes / stages)
            del self._bytes_per_stage[:-_SAMPLES_KEPT]
        rate = statistics.median(self._bytes_per_stage) if self._bytes_per_stage else _DEFAULT_BYTES_PER_STAGE
        return int(max(measured_bytes or 0, rate * stages))

    def put(self, key: Hashable, value: Value, size_bytes: int) -> list[Hashable]:
        """Add a solver charged ``size_bytes``; returns the keys evicted to stay within the budget."""
        self._entries[key] = (value, max(0, int(size_bytes)))
        self._entries.move_to_end(key)
        evicted = []
        total = self.total_bytes
        while total > self.budget_bytes and len(self._entries) > 1:
            old_key, (_, old_size) = self._entries.popitem(last=False)
            total -= old_size
            evicted.append(old_key)
        self.evictions += len(evicted)
        return evicted

    def clear(self) -> None:
        """Drop every solver."""
        self._entries.clear()
