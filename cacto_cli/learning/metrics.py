"""The metrics log of a training run: ``metrics.jsonl``, one JSON record per line."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Protocol

from cacto_cli.files import atomic_write_text
from cacto_cli.tracking.sink import RunTracking


class MetricsSink(Protocol):
    """Receives every metrics row the training loop writes to ``metrics.jsonl`` (after the row and
    its checkpoint are on disk), e.g. to forward it to an experiment tracker."""

    def __call__(self, row: dict[str, Any]) -> None: ...


class MetricsLog:
    """Append-only JSON-lines log; on resume, lines past the checkpoint are dropped first."""

    def __init__(self, path: Path) -> None:
        self.path = path
        # The tracker follows this log rather than the loop's sinks: it must also be cut back on
        # resume, to the rows this log keeps, so that no step is written twice.
        self.tracking = RunTracking(path.parent)

    def append(self, record: dict[str, Any]) -> None:
        """Write one record as a line and flush it to disk."""
        with self.path.open("a") as handle:
            handle.write(json.dumps(record, sort_keys=False) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        self.tracking.log_row(record)

    def truncate_after(self, updates: int, to_episodes: int) -> None:
        """Keep only records written up to the state of a checkpoint (for an exact resume)."""
        if not self.path.exists():
            return
        kept = []
        for line in self.path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill mid-write
            if record.get("updates", 0) <= updates and record.get("to_episodes", 0) <= to_episodes:
                kept.append(line)
        atomic_write_text(self.path, "".join(f"{line}\n" for line in kept))
        self.tracking.resumed_at(kept_rows=[json.loads(line) for line in kept])

    def read(self) -> list[dict[str, Any]]:
        """All records."""
        if not self.path.exists():
            return []
        return [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
