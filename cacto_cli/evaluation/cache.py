"""The evaluation cache of a run: one JSON file per grid result in ``RUN_DIR/eval/cache/``.

A result is stored under a key of everything it depends on: the grid (region with its definition,
mesh, fixed components), system, cost and TO settings, the warm start and, for the policy, a digest
of the actor's weights. The naive warm start does not depend on a checkpoint: it is cached once per
run. A later call, e.g. after ``cacto train --resume``, solves only what is new.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.config import LoadedConfig
from cacto_cli.evaluation.grid import GridSpec, safe_name
from cacto_cli.evaluation.results import GridResult, grid_record, result_from_record
from cacto_cli.files import atomic_write_text
from cacto_cli.migrate.cache_keys import earlier_keys, problem_sections
from cacto_cli.progress import log_line
from cacto_cli.run_hash import without_baseline
from cacto_cli.settings import section_to_dict

CACHE_FORMAT = 1
# TO settings that cannot change a grid result: the solver cache's size, and the training-only
# fallback (grid evaluation measures the warm start it is given and never falls back).
_NO_EFFECT_ON_GRIDS = ("solver_cache_mb", "fallback")


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _grid_to(loaded: LoadedConfig) -> dict[str, Any]:
    """The ``to`` settings a grid result depends on."""
    to = _plain(section_to_dict(loaded.settings.to))
    return {k: v for k, v in to.items() if k not in _NO_EFFECT_ON_GRIDS}


def cache_key(
    loaded: LoadedConfig, grid: GridSpec, warm_start: str, actor_digest: str | None = None
) -> dict[str, Any]:
    """Everything a grid result depends on, as plain JSON data."""
    spec = loaded.regions[grid.region]
    settings = loaded.settings
    to = without_baseline("to", _grid_to(loaded))
    return {
        "format": CACHE_FORMAT,
        "warm_start": warm_start,
        "region": grid.region,
        "region_spec": _plain(
            {
                "axes": spec.axes,
                "low": spec.low,
                "high": spec.high,
                "fixed": dict(spec.fixed),
                "sampled": dict(spec.sampled),
                "seed": spec.seed,
                "t0": spec.t0,
            }
        ),
        "mesh": float(spec.mesh if grid.mesh is None else grid.mesh),
        "fix": {k: float(grid.fix[k]) for k in sorted(grid.fix)},
        **_plain(problem_sections(settings.system.to_dict(), settings.task.to_dict(), loaded.layout)),
        "cost": _plain(settings.cost.to_dict()),
        "to": to,
        "actor": actor_digest,
    }


class GridCache:
    """The cached grid results of one run directory (``cache_dir``)."""

    def __init__(self, cache_dir: Path, loaded: LoadedConfig) -> None:
        self.cache_dir = cache_dir
        self.loaded = loaded

    def path(self, key: Mapping[str, Any], name: str) -> Path:
        """``<cache_dir>/<region>/<warm start>-<checkpoint or naive>-<key hash>.json``."""
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        folder = self.cache_dir / safe_name(str(key["region"]))
        return folder / f"{key['warm_start']}-{safe_name(name)}-{digest}.json"

    def read(self, key: Mapping[str, Any], name: str) -> dict[str, Any] | None:
        """The cached entry if it exists, parses and was made with exactly ``key`` (or the key
        earlier code gave the same result)."""
        for candidate in (key, *earlier_keys(key, _grid_to(self.loaded))):
            try:
                entry = json.loads(self.path(candidate, name).read_text())
            except (OSError, ValueError):
                continue
            if isinstance(entry, dict) and entry.get("key") == json.loads(json.dumps(candidate)):
                return entry
        return None

    def write(self, key: Mapping[str, Any], name: str, result: GridResult, extra: Mapping[str, Any]) -> None:
        """Store a grid result atomically; a run directory that cannot be written only loses the cache."""
        path = self.path(key, name)
        entry = {"key": key, **extra, "record": grid_record(result)}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(path, json.dumps(entry))
        except OSError as exc:
            log_line(f"warning: cannot write the evaluation cache {path}: {exc.strerror or exc}")

    def result(self, entry: Mapping[str, Any]) -> GridResult:
        """The GridResult (without solutions) of a cached entry."""
        record = entry["record"]
        loaded = self.loaded
        region = loaded.regions[record["region"]]
        return result_from_record(record, region, tuple(loaded.system.state_names), loaded.cost)
