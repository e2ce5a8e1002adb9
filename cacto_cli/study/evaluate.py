"""The evaluation of one finished run of a study: the grid on its final checkpoint and its learning
curve over the chosen checkpoints, both through the run's evaluation cache (a rerun solves nothing).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cacto_cli.evaluation.curves import CurvePoint, learning_curve_run
from cacto_cli.evaluation.grid import GridSpec, safe_name
from cacto_cli.evaluation.run_eval import LazyPool, grid_eval_run
from cacto_cli.learning.metrics import MetricsLog
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import resolve_workers
from cacto_cli.study.spec import CheckpointChoice, StudyEvaluation


def first_at_or_after(available: Sequence[int], targets: Sequence[int]) -> list[int]:
    """For each target, the smallest available count ≥ it (targets past the last one are dropped)."""
    ordered = sorted(available)
    chosen = []
    for target in targets:
        match = next((count for count in ordered if count >= target), None)
        if match is not None:
            chosen.append(match)
    return chosen


def select_checkpoints(run: RunDir, choice: CheckpointChoice) -> list[int]:
    """The updates of the checkpoints the learning curve evaluates (the final one always included)."""
    found = [updates for updates, _path in run.require_checkpoints()]
    last = found[-1]
    if choice.rule == "all":
        return found
    if choice.rule == "updates":
        assert isinstance(choice.value, tuple)
        picked = first_at_or_after(found, choice.value)
    elif choice.rule == "every":
        assert isinstance(choice.value, int)
        picked = first_at_or_after(found, range(choice.value, last + 1, choice.value))
    else:  # every_episodes: iteration ends, where a TO-episode count has its last checkpoint
        assert isinstance(choice.value, int)
        ends = [
            (int(r["to_episodes"]), int(r["updates"]))
            for r in MetricsLog(run.metrics_path).read()
            if r.get("type") == "iteration" and int(r["updates"]) in found
        ]
        picked = []
        step = choice.value
        for target in range(step, (ends[-1][0] if ends else 0) + 1, step):
            match = next((updates for episodes, updates in ends if episodes >= target), None)
            if match is not None:
                picked.append(match)
    return sorted({*picked, last})


@dataclass
class RunEvaluation:
    """A finished run's evaluation: its learning curve (naive first, the final checkpoint last)."""

    run_dir: Path
    points: list[CurvePoint]
    final_grid_dir: Path

    @property
    def solved_grids(self) -> int:
        """Grids solved by this call (the rest came from the cache)."""
        return sum(1 for point in self.points if not point.cached)


def final_grid_dir(run: RunDir, grid: GridSpec) -> Path:
    """Where grid-eval writes the final checkpoint's outputs (``eval/<checkpoint>/<region><tag>/``)."""
    latest = run.require_checkpoints()[-1][1]
    return run.eval_dir / latest.stem / f"{safe_name(grid.region)}{grid.tag}"


def _grid_done(folder: Path, warm_start: str) -> bool:
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(summary, dict) and summary.get("warm_start") == warm_start


def evaluate_run(
    run: RunDir,
    evaluation: StudyEvaluation,
    checkpoints: CheckpointChoice | None = None,
    workers: int | None = None,
    progress: str = "auto",
) -> RunEvaluation:
    """``grid-eval --warm-start both`` on the final checkpoint (once) and the learning curve over
    ``checkpoints`` (default: the evaluation's), both through the run's cache."""
    grid = GridSpec(evaluation.region, evaluation.mesh, dict(evaluation.fix))
    folder = final_grid_dir(run, grid)
    solved_here: tuple[bool, bool] | None = None  # (naive, policy) solved by the final grid-eval
    updates = select_checkpoints(run, checkpoints or evaluation.checkpoints)
    spec = run.loaded.problem_spec
    executor = run.settings.executor
    with LazyPool(spec, executor, resolve_workers(executor, workers), progress) as pool:
        if not _grid_done(folder, evaluation.warm_start):
            # Its results go into the cache, where the learning curve finds them.
            final = grid_eval_run(run, grid, evaluation.warm_start, "latest", workers, None, progress, pool)
            solved_here = (final.naive is not None and not final.naive_cached, True)
        points = learning_curve_run(run, grid, workers, None, progress, updates, pool).points
    if solved_here is not None:
        # Solved just above rather than read from the cache: count them as solved by this call.
        points[0].cached = points[0].cached and not solved_here[0]
        points[-1].cached = False
    return RunEvaluation(run.path, points, folder)
