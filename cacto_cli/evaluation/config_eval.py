"""A region grid of a configuration (no run, so the naive warm start): ``grid-eval CONFIG``."""

from __future__ import annotations

from pathlib import Path

from cacto_cli.config import LoadedConfig
from cacto_cli.evaluation.grid import GridSpec, evaluate_grid
from cacto_cli.evaluation.model import ConfigGridOutcome
from cacto_cli.evaluation.outputs import write_grid_outputs
from cacto_cli.settings import resolve_workers


def grid_eval_config(
    loaded: LoadedConfig,
    grid: GridSpec,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
) -> ConfigGridOutcome:
    """Evaluate a grid of a configuration with the naive warm start; writes ``grid_<config>_<region>/``."""
    count = resolve_workers(loaded.settings.executor, workers)
    result = evaluate_grid(loaded, grid, None, count, "naive", progress)
    target = Path(out_dir) if out_dir is not None else Path(f"grid_{Path(loaded.path).stem}_{grid.region}")
    return ConfigGridOutcome(result, write_grid_outputs(result, target))
