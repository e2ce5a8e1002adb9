"""Learning curves of runs (SPEC §8): every checkpoint's policy grid against the TO episodes used so far,
cached per checkpoint, and the comparison of several runs (the paper's Fig. 5: median and quartiles).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.evaluation.comparison import improvement
from cacto_cli.evaluation.grid import GridSpec, safe_name
from cacto_cli.evaluation.outputs import write_compare, write_learning_curve
from cacto_cli.evaluation.run_eval import LazyPool, naive_grid, policy_grid
from cacto_cli.evaluation.warm_starts import single_threaded_torch
from cacto_cli.files import ensure_dir
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import TrainingSettings, resolve_workers

# --------------------------------------------------------------------------------------------------
# All checkpoints: the learning curve


@dataclass
class CurvePoint:
    """One point of a learning curve: a checkpoint's policy grid (or the naive reference at 0 episodes)."""

    checkpoint: str
    updates: int
    to_episodes: int
    iteration: int
    warm_start: str
    summary: dict[str, Any]
    improvement: dict[str, Any] | None
    cached: bool

    def row(self) -> dict[str, Any]:
        """Flat CSV/JSON row."""
        gain = self.improvement or {}
        return {
            "checkpoint": self.checkpoint,
            "updates": self.updates,
            "to_episodes": self.to_episodes,
            "iteration": self.iteration,
            "warm_start": self.warm_start,
            **{k: self.summary.get(k) for k in ("mean", "median", "q1", "q3", "failures")},
            "improved": gain.get("improved"),
            "worse": gain.get("worse"),
            "mean_difference": gain.get("mean_difference"),
            "cached": self.cached,
        }


def learning_curve(
    run: RunDir,
    grid: GridSpec,
    workers: int | None = None,
    progress: str = "auto",
    updates: Collection[int] | None = None,
    shared: LazyPool | None = None,
) -> list[CurvePoint]:
    """The naive reference (0 episodes) and one point per checkpoint; cached results are reused.

    ``updates``: evaluate only the checkpoints with these numbers of updates (default: every one);
    ``shared``: an open pool of this run's problem to solve on (left open).
    """
    single_threaded_torch()
    loaded = run.loaded
    grid.check(loaded, str(run.path))
    found = run.require_checkpoints()
    if updates is not None:
        wanted = set(updates)
        found = [(count, path) for count, path in found if count in wanted]
    points: list[CurvePoint] = []
    executor = loaded.settings.executor
    owned = shared is None
    pool = shared or LazyPool(loaded.problem_spec, executor, resolve_workers(executor, workers), progress)
    with pool if owned else nullcontext(pool):
        naive, naive_cached = naive_grid(run, grid, pool)
        points.append(CurvePoint("naive", 0, 0, 0, "naive", naive.summary, None, naive_cached))
        for _updates, path in found:
            checkpoint = run.load_policy(path)
            result = policy_grid(run, checkpoint, grid, pool)
            points.append(
                CurvePoint(
                    checkpoint.name,
                    checkpoint.updates,
                    checkpoint.to_episodes,
                    int(checkpoint.counters.get("iteration", 0)),
                    "policy",
                    result.result.summary,
                    improvement(naive, result.result),
                    result.cached,
                )
            )
    return points


@dataclass
class CurveOutcome:
    """What ``grid-eval RUN_DIR --all-checkpoints`` computed and wrote."""

    points: list[CurvePoint]
    files: dict[str, Path]

    def record(self) -> dict[str, Any]:
        """JSON summary."""
        return {"points": [p.row() for p in self.points], "files": {k: str(v) for k, v in self.files.items()}}


def learning_curve_run(
    run: RunDir,
    grid: GridSpec,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
    updates: Collection[int] | None = None,
    shared: LazyPool | None = None,
) -> CurveOutcome:
    """``grid-eval RUN_DIR --all-checkpoints``: the learning curve, written to ``RUN_DIR/eval/``.

    ``updates``: only the checkpoints with these numbers of updates (default: every one);
    ``shared``: an open pool to solve on.
    """
    points = learning_curve(run, grid, workers, progress, updates, shared)
    stem = f"learning_curve_{safe_name(grid.region)}{grid.tag}"
    out = Path(out_dir) if out_dir is not None else run.eval_dir
    title = f"{run.name}: {grid.region} region mean cost vs TO episodes"
    return CurveOutcome(points, write_learning_curve(points, out, stem, title))


# --------------------------------------------------------------------------------------------------
# Several runs: the paper's Fig. 5


def default_group(training: TrainingSettings) -> str:
    """'CACTO (k_s=0)' for a run without the Sobolev term, else 'CACTO-SL (k_s=…)'."""
    k_s = training.k_s
    return f"CACTO (k_s={k_s:g})" if k_s == 0 else f"CACTO-SL (k_s={k_s:g})"


def curve_by_episodes(points: Sequence[CurvePoint]) -> dict[int, float]:
    """to_episodes -> mean cost of the last checkpoint (most updates) with that count; naive at 0."""
    curve: dict[int, float] = {}
    for point in sorted(points, key=lambda p: (p.to_episodes, p.updates)):
        if point.summary.get("mean") is not None:
            curve[point.to_episodes] = float(point.summary["mean"])
    return curve


def aggregate(curves: Mapping[str, Sequence[Mapping[int, float]]]) -> list[dict[str, Any]]:
    """Per group and episode count: median and quartiles across the runs that have that point."""
    rows = []
    for group, run_curves in curves.items():
        for episodes in sorted({e for curve in run_curves for e in curve}):
            values = np.array([curve[episodes] for curve in run_curves if episodes in curve])
            q1, median, q3 = np.percentile(values, [25, 50, 75])
            rows.append(
                {
                    "group": group,
                    "to_episodes": int(episodes),
                    "median": float(median),
                    "q1": float(q1),
                    "q3": float(q3),
                    "runs": len(values),
                }
            )
    return rows


@dataclass
class CompareOutcome:
    """What ``grid-eval --compare`` computed and wrote."""

    region: str
    groups: dict[str, list[Path]]
    curves: dict[str, list[list[CurvePoint]]]
    rows: list[dict[str, Any]]
    files: dict[str, Path]

    def record(self) -> dict[str, Any]:
        """JSON summary."""
        return {
            "region": self.region,
            "groups": {g: [str(r) for r in runs] for g, runs in self.groups.items()},
            "evaluated": sum(
                1 for runs in self.curves.values() for points in runs for p in points if not p.cached
            ),
            "rows": self.rows,
            "files": {k: str(v) for k, v in self.files.items()},
        }


def compare_runs(
    groups: Mapping[str, Sequence[RunDir]],
    grid: GridSpec,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
    checkpoints_of: Callable[[RunDir], Collection[int]] | None = None,
) -> CompareOutcome:
    """Median and quartiles across runs of each group's region mean cost against TO episodes.

    ``checkpoints_of``: the checkpoints (numbers of updates) to evaluate of each run (default: all).
    """
    for members in groups.values():
        for run in members:
            grid.check(run.loaded, str(run.path))
            run.require_checkpoints()
    out = ensure_dir(Path(out_dir) if out_dir is not None else Path(f"compare_{safe_name(grid.region)}"))
    curves: dict[str, list[list[CurvePoint]]] = {}
    for group, members in groups.items():
        curves[group] = [
            learning_curve(
                run, grid, workers, progress, None if checkpoints_of is None else checkpoints_of(run)
            )
            for run in members
        ]
    rows = aggregate({g: [curve_by_episodes(points) for points in c] for g, c in curves.items()})
    title = f"{grid.region} region mean cost: median and quartiles across runs"
    files = write_compare(rows, out, title)
    paths = {name: [run.path for run in members] for name, members in groups.items()}
    return CompareOutcome(grid.region, paths, curves, rows, files)
