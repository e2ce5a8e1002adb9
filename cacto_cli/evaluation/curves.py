"""Learning curves of runs (SPEC §8): every checkpoint's policy grid against the TO episodes used so far,
cached per checkpoint, and the comparison of several runs (the paper's Fig. 5: median and quartiles).

Each point has two means: over the points the policy's warm start solved (``mean``), and with the
naive solution where it failed (``fallback_mean``, what training's fallback gives a user; the naive
grid is computed for every curve anyway). The figures draw the second as the main line.

The points and outcomes are data (:mod:`~cacto_cli.evaluation.model`); their files are written by
:mod:`~cacto_cli.evaluation.outputs`.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.evaluation.comparison import fallback_summary, improvement
from cacto_cli.evaluation.grid import GridSpec, overrides_note, overrides_tag, safe_name
from cacto_cli.evaluation.model import CompareOutcome, CurveOutcome, CurvePoint, naive_as_fallback
from cacto_cli.evaluation.outputs import write_compare, write_learning_curve
from cacto_cli.evaluation.run_eval import LazyPool, naive_grid, policy_grid
from cacto_cli.evaluation.warm_starts import single_threaded_torch
from cacto_cli.files import ensure_dir
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import TrainingSettings, resolve_workers

# --------------------------------------------------------------------------------------------------
# All checkpoints: the learning curve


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
        points.append(
            CurvePoint(
                "naive", 0, 0, 0, "naive", naive.summary, None, naive_cached, naive_as_fallback(naive.summary)
            )
        )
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
                    fallback_summary(naive, result.result),
                )
            )
    return points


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
    stem = f"learning_curve_{safe_name(grid.region)}{grid.tag}{overrides_tag(run.to_overrides)}"
    out = Path(out_dir) if out_dir is not None else run.eval_dir
    title = f"{run.name}: {grid.region} region mean cost vs TO episodes{overrides_note(run.to_overrides)}"
    files = write_learning_curve(points, out, stem, title, run.to_overrides)
    return CurveOutcome(points, files, dict(run.to_overrides))


# --------------------------------------------------------------------------------------------------
# Several runs: the paper's Fig. 5


def default_group(training: TrainingSettings) -> str:
    """'CACTO (k_s=0)' for a run without the Sobolev term, else 'CACTO-SL (k_s=…)'."""
    k_s = training.k_s
    return f"CACTO (k_s={k_s:g})" if k_s == 0 else f"CACTO-SL (k_s={k_s:g})"


# What a curve point gives each measure of a learning curve (None: no value at that point).
CURVE_MEASURES: dict[str, Callable[[CurvePoint], float | None]] = {
    "mean": lambda p: p.summary.get("mean"),
    "fallback_mean": lambda p: (p.fallback or {}).get("mean"),
    "failures": lambda p: p.summary.get("failures"),
}


def curve_by_episodes(points: Sequence[CurvePoint], measure: str = "mean") -> dict[int, float | None]:
    """to_episodes -> ``measure`` (:data:`CURVE_MEASURES`) of the last checkpoint (most updates) with
    that count, None where it has no value (e.g. no point solved); the naive grid at 0."""
    value_of = CURVE_MEASURES[measure]
    curve: dict[int, float | None] = {}
    for point in sorted(points, key=lambda p: (p.to_episodes, p.updates)):
        value = value_of(point)
        curve[point.to_episodes] = None if value is None else float(value)
    return curve


def value_at(curve: Mapping[int, float | None], episodes: int) -> float | None:
    """The curve's value at its latest count at or before ``episodes``; None before its first count,
    after its last (a run contributes only inside its own span) or where that count has no value."""
    counts = [e for e in curve if e <= episodes]
    if not counts or episodes > max(curve):
        return None
    return curve[max(counts)]


def aggregate(curves: Mapping[str, Sequence[Mapping[int, float | None]]]) -> list[dict[str, Any]]:
    """Per group and episode count (every count of any of its runs): median, quartiles and largest value
    across the runs, each at its latest count at or before it (runs may have different checkpoint
    counts); ``runs``: how many had a value there."""
    rows = []
    for group, run_curves in curves.items():
        for episodes in sorted({e for curve in run_curves for e in curve}):
            found = [value_at(curve, episodes) for curve in run_curves]
            values = np.array([v for v in found if v is not None])
            if not values.size:
                continue
            q1, median, q3 = np.percentile(values, [25, 50, 75])
            rows.append(
                {
                    "group": group,
                    "to_episodes": int(episodes),
                    "median": float(median),
                    "q1": float(q1),
                    "q3": float(q3),
                    "runs": len(values),
                    "max": float(values.max()),
                }
            )
    return rows


def compare_rows(curves: Mapping[str, Sequence[Sequence[CurvePoint]]]) -> list[dict[str, Any]]:
    """The rows of compare.csv: per group and episode count the median and quartiles across runs of the
    solved-points mean (``median``, ``q1``, ``q3``), of the mean with fallback (``fallback_*``) and the
    median and largest number of policy failures."""
    by_measure = {
        measure: {
            (r["group"], r["to_episodes"]): r
            for r in aggregate(
                {g: [curve_by_episodes(p, measure) for p in runs] for g, runs in curves.items()}
            )
        }
        for measure in CURVE_MEASURES
    }
    rows = []
    keys = sorted(
        {key for found in by_measure.values() for key in found},
        key=lambda key: (list(curves).index(key[0]), key[1]),
    )
    for group, episodes in keys:
        solved = by_measure["mean"].get((group, episodes))
        fallback = by_measure["fallback_mean"].get((group, episodes))
        failures = by_measure["failures"].get((group, episodes))
        rows.append(
            {
                "group": group,
                "to_episodes": episodes,
                **{k: None if solved is None else solved[k] for k in ("median", "q1", "q3")},
                "runs": max(r["runs"] for r in (solved, fallback, failures) if r is not None),
                **{
                    f"fallback_{k}": None if fallback is None else fallback[k] for k in ("median", "q1", "q3")
                },
                "failures_median": None if failures is None else failures["median"],
                "failures_max": None if failures is None else int(failures["max"]),
            }
        )
    return rows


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
    overrides: dict[str, Any] = {}
    for members in groups.values():
        for run in members:
            grid.check(run.loaded, str(run.path))
            run.require_checkpoints()
            overrides.update(run.to_overrides)
    default_out = Path(f"compare_{safe_name(grid.region)}{overrides_tag(overrides)}")
    out = ensure_dir(Path(out_dir) if out_dir is not None else default_out)
    curves: dict[str, list[list[CurvePoint]]] = {}
    for group, members in groups.items():
        curves[group] = [
            learning_curve(
                run, grid, workers, progress, None if checkpoints_of is None else checkpoints_of(run)
            )
            for run in members
        ]
    rows = compare_rows(curves)
    title = f"{grid.region} region mean cost: median and quartiles across runs{overrides_note(overrides)}"
    files = write_compare(rows, out, title)
    paths = {name: [run.path for run in members] for name, members in groups.items()}
    return CompareOutcome(grid.region, paths, curves, rows, files, overrides)
