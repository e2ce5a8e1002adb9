"""The run directory of a training run (SPEC §9) and its metrics log."""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

from cacto_cli.config import dump_config, read_yaml
from cacto_cli.errors import UserInputError

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.jsonl"
BUFFER_FILE = "buffer.h5"
EVAL_DIR = "eval"
# Keys that may change when a run is resumed (they do not alter what the run computed so far); the
# trainer leaves them out of the configuration hash that a checkpoint must match.
# The robustness settings of TO are among them: a run that times out too eagerly can be continued
# with a longer limit (what the next TO phases store may then differ from an uninterrupted run).
RESUMABLE_KEYS = (
    ("training", "max_updates"),
    ("training", "device"),
    ("training", "compile"),
    ("executor", "workers"),
    ("to", "max_seconds"),
    ("to", "solver_cache_mb"),
    ("to", "fallback"),
    ("to", "warm_start_limit"),
)


def default_run_dir(config_path: str | os.PathLike[str], seed: int) -> Path:
    """``runs/<config stem>-<date-time>-s<seed>`` under the current directory."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{Path(config_path).stem}-{stamp}-s{seed}"


def create_run_dir(run_dir: Path, resolved: dict[str, Any]) -> None:
    """Make a new run directory holding the resolved config; an existing non-empty one is refused."""
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise UserInputError(
            f"{run_dir}: run directory exists and is not empty; pass --resume {run_dir} to continue it "
            "or choose another --run-dir"
        )
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    dump_config(resolved, run_dir / CONFIG_FILE)


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """The resolved config stored in a run directory."""
    if not run_dir.is_dir():
        raise UserInputError(f"{run_dir}: no such run directory")
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise UserInputError(f"{path}: missing; {run_dir} is not a cacto run directory")
    return read_yaml(path)


class MetricsLog:
    """Append-only JSON-lines log; on resume, lines past the checkpoint are dropped first."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def append(self, record: dict[str, Any]) -> None:
        """Write one record as a line and flush it to disk."""
        with self.path.open("a") as handle:
            handle.write(json.dumps(record, sort_keys=False) + "\n")
            handle.flush()
            os.fsync(handle.fileno())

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
        tmp = self.path.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(f"{line}\n" for line in kept))
        os.replace(tmp, self.path)

    def read(self) -> list[dict[str, Any]]:
        """All records."""
        if not self.path.exists():
            return []
        return [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]
