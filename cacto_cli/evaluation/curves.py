"""Learning curves of runs (SPEC §8): every checkpoint's policy grid against the TO episodes used so far,
cached per checkpoint, and the comparison of several runs (the paper's Fig. 5: median and quartiles).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.config import LoadedConfig
from cacto_cli.errors import UserInputError
from cacto_cli.evaluation.grid import check_region
from cacto_cli.evaluation.policy import (
    LazyPool,
    improvement,
    make_dir,
    naive_grid,
    open_run,
    policy_grid,
    read_policy,
    require_checkpoints,
    resolve_workers,
    safe_name,
    single_threaded_torch,
    variant_tag,
)
from cacto_cli.learning.run_dir import EVAL_DIR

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
    run_dir: str | Path,
    region: str = "hard",
    mesh: float | None = None,
    fix: Mapping[str, float] | None = None,
    workers: int | None = None,
    progress: str = "auto",
) -> list[CurvePoint]:
    """The naive reference (0 episodes) and one point per checkpoint; cached results are reused."""
    single_threaded_torch()
    run = Path(run_dir)
    loaded = open_run(run)
    check_region(loaded, region, str(run))
    found = require_checkpoints(run)
    fixed = dict(fix or {})
    points: list[CurvePoint] = []
    with LazyPool(loaded.data, resolve_workers(loaded, workers), progress) as pool:
        naive, naive_cached = naive_grid(loaded, run, region, mesh, fixed, pool)
        points.append(CurvePoint("naive", 0, 0, 0, "naive", naive.summary, None, naive_cached))
        for _updates, path in found:
            checkpoint = read_policy(path, loaded)
            grid = policy_grid(loaded, run, checkpoint, region, mesh, fixed, pool)
            points.append(
                CurvePoint(
                    checkpoint.name,
                    checkpoint.updates,
                    checkpoint.to_episodes,
                    int(checkpoint.counters.get("iteration", 0)),
                    "policy",
                    grid.result.summary,
                    improvement(naive, grid.result),
                    grid.cached,
                )
            )
    return points


def _csv_value(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return repr(value)
    return value


def write_learning_curve(
    points: Sequence[CurvePoint], out_dir: Path, stem: str, title: str
) -> dict[str, Path]:
    """``{stem}.csv``, ``{stem}.json`` and the ``{stem}.png`` figure of a learning curve."""
    from cacto_cli.evaluation.figures import plot_learning_curve

    make_dir(out_dir)
    paths = {"csv": out_dir / f"{stem}.csv", "json": out_dir / f"{stem}.json", "png": out_dir / f"{stem}.png"}
    rows = [p.row() for p in points]
    with paths["csv"].open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(v) for k, v in row.items()})
    paths["json"].write_text(json.dumps({"title": title, "points": rows}, indent=2))
    plot_learning_curve(points, paths["png"], title)
    return paths


def learning_curve_run(
    run_dir: str | Path,
    region: str = "hard",
    mesh: float | None = None,
    fix: Mapping[str, float] | None = None,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
) -> tuple[list[CurvePoint], dict[str, Path]]:
    """``grid-eval RUN_DIR --all-checkpoints``: the learning curve, written to ``RUN_DIR/eval/``."""
    run = Path(run_dir)
    points = learning_curve(run, region, mesh, fix, workers, progress)
    stem = f"learning_curve_{safe_name(region)}{variant_tag(mesh, dict(fix or {}))}"
    out = Path(out_dir) if out_dir is not None else run / EVAL_DIR
    title = f"{run.name}: {region} region mean cost vs TO episodes"
    return points, write_learning_curve(points, out, stem, title)


# --------------------------------------------------------------------------------------------------
# Several runs: the paper's Fig. 5


def parse_labels(items: Sequence[str] | None) -> list[tuple[str, Path]]:
    """``NAME=RUN[,NAME=RUN…]`` (repeatable) -> [(group name, run directory)]."""
    pairs: list[tuple[str, Path]] = []
    for item in items or []:
        for part in item.split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise UserInputError(f"--label {part.strip()!r}: expected NAME=RUN, e.g. CACTO-SL=runs/s0")
            name, raw = (p.strip() for p in part.split("=", 1))
            if not name or not raw:
                raise UserInputError(f"--label {part.strip()!r}: expected NAME=RUN with both parts non-empty")
            pairs.append((name, Path(raw)))
    return pairs


def default_group(loaded: LoadedConfig) -> str:
    """'CACTO (k_s=0)' for a run without the Sobolev term, else 'CACTO-SL (k_s=…)'."""
    k_s = float(loaded.data["training"]["k_s"])
    return f"CACTO (k_s={k_s:g})" if k_s == 0 else f"CACTO-SL (k_s={k_s:g})"


def group_runs(runs: Sequence[Path], labels: Sequence[str] | None) -> dict[str, list[Path]]:
    """Groups of runs: labelled runs by their label, the others by their k_s value (first-seen order)."""
    pairs = parse_labels(labels)
    labelled: dict[Path, str] = {}
    for name, run in pairs:
        previous = labelled.setdefault(run.resolve(), name)
        if previous != name:
            raise UserInputError(f"--label: {run} is given two labels ({previous!r} and {name!r})")
    given: dict[Path, Path] = {}  # resolved path -> the path as given, in first-seen order
    for run in [*runs, *(run for _name, run in pairs)]:
        given.setdefault(run.resolve(), run)
    if not given:
        raise UserInputError("--compare: give the run directories to compare")
    if len(given) < 2 and not pairs:
        raise UserInputError(
            "--compare needs at least two run directories (or --label NAME=RUN to name the groups)"
        )
    groups: dict[str, list[Path]] = {}
    for key, run in given.items():
        groups.setdefault(labelled.get(key) or default_group(open_run(run)), []).append(run)
    return groups


def curve_by_episodes(points: Sequence[CurvePoint]) -> dict[int, float]:
    """to_episodes -> mean cost of the last checkpoint (most updates) with that count; naive at 0."""
    curve: dict[int, float] = {}
    for point in sorted(points, key=lambda p: (p.to_episodes, p.updates)):
        if point.summary.get("mean") is not None:
            curve[point.to_episodes] = float(point.summary["mean"])
    return curve


COMPARE_COLUMNS = ("group", "to_episodes", "median", "q1", "q3", "runs")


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
    runs: Sequence[str | Path],
    labels: Sequence[str] | None = None,
    region: str = "hard",
    mesh: float | None = None,
    fix: Mapping[str, float] | None = None,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
) -> CompareOutcome:
    """Median and quartiles across runs of each group's region mean cost against TO episodes."""
    from cacto_cli.evaluation.figures import plot_compare

    groups = group_runs([Path(r) for r in runs], labels)
    for members in groups.values():
        for run in members:
            loaded = open_run(run)
            check_region(loaded, region, str(run))
            require_checkpoints(run)
    out = make_dir(Path(out_dir) if out_dir is not None else Path(f"compare_{safe_name(region)}"))
    curves: dict[str, list[list[CurvePoint]]] = {}
    for group, members in groups.items():
        curves[group] = [learning_curve(run, region, mesh, fix, workers, progress) for run in members]
    rows = aggregate({g: [curve_by_episodes(points) for points in c] for g, c in curves.items()})
    files = {"csv": out / "compare.csv", "png": out / "compare.png"}
    with files["csv"].open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(COMPARE_COLUMNS))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row[k]) for k in COMPARE_COLUMNS})
    title = f"{region} region mean cost: median and quartiles across runs"
    plot_compare(rows, files["png"], title)
    return CompareOutcome(region, groups, curves, rows, files)
