"""The files of an evaluation: CSV and JSON tables next to their figures.

Reporting only: every function here takes results already computed (:mod:`~cacto_cli.evaluation.results`,
:mod:`~cacto_cli.evaluation.model`) and writes them; none solves or compares.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.evaluation.figures import plot_compare, plot_grid, plot_learning_curve
from cacto_cli.evaluation.model import CurvePoint
from cacto_cli.evaluation.results import GridResult, PolicyGrid, grid_record
from cacto_cli.files import atomic_text_file, atomic_write_text, ensure_dir

# median, q1, q3: of the mean over the solved points (the original columns); fallback_*: of the mean
# with the naive cost where the policy's warm start failed; failures: the policy's, per run.
COMPARE_COLUMNS = (
    "group",
    "to_episodes",
    "median",
    "q1",
    "q3",
    "runs",
    "fallback_median",
    "fallback_q1",
    "fallback_q3",
    "failures_median",
    "failures_max",
)


def csv_value(value: Any) -> Any:
    """A CSV cell: '' for None, 0/1 for booleans, the exact repr of a float."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return repr(value)
    return value


def write_grid_outputs(result: GridResult, out_dir: str | Path, stem: str = "grid") -> dict[str, Path]:
    """Write ``{stem}.csv``, ``{stem}.json`` and the ``{stem}.png`` heat map; returns their paths."""
    out = ensure_dir(out_dir)
    paths = {"csv": out / f"{stem}.csv", "json": out / f"{stem}.json", "png": out / f"{stem}.png"}
    with atomic_text_file(paths["csv"]) as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", *result.state_names, "cost", "success", "status", "iterations", "time_s"])
        for i in range(result.points):
            writer.writerow(
                [
                    i,
                    *(repr(float(v)) for v in result.initial_states[i]),
                    repr(float(result.costs[i])),
                    int(result.successes[i]),
                    result.statuses[i],
                    int(result.iterations[i]),
                    f"{result.times[i]:.6f}",
                ]
            )
    atomic_write_text(paths["json"], json.dumps(grid_record(result), indent=2))
    plot_grid(result, paths["png"])
    return paths


def write_comparison_csv(
    path: Path,
    naive: GridResult,
    policy: PolicyGrid,
    outcomes: Sequence[str],
    with_fallback: np.ndarray,
) -> Path:
    """Per point: state, naive and policy costs, their difference, the outcome, the rollout cost and
    the cost with fallback (the policy's where it solved, else the naive one; nan where both failed).

    ``outcomes`` and ``with_fallback``: per point, as computed by
    :func:`~cacto_cli.evaluation.comparison.point_outcomes` and
    :func:`~cacto_cli.evaluation.comparison.fallback_costs`.
    """
    with atomic_text_file(path) as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "index",
                *naive.state_names,
                "naive_cost",
                "naive_success",
                "policy_cost",
                "policy_success",
                "difference",
                "outcome",
                "improved",
                "rollout_cost",
                "fallback_cost",
            ]
        )
        for i in range(naive.points):
            diff = policy.result.costs[i] - naive.costs[i]
            writer.writerow(
                [
                    i,
                    *(repr(float(v)) for v in naive.initial_states[i]),
                    repr(float(naive.costs[i])),
                    int(naive.successes[i]),
                    repr(float(policy.result.costs[i])),
                    int(policy.result.successes[i]),
                    repr(float(diff)),
                    outcomes[i],
                    int(outcomes[i] == "improved"),
                    repr(float(policy.rollout_costs[i])),
                    repr(float(with_fallback[i])),
                ]
            )
    return path


def write_learning_curve(
    points: Sequence[CurvePoint],
    out_dir: Path,
    stem: str,
    title: str,
    to_overrides: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """``{stem}.csv``, ``{stem}.json`` and the ``{stem}.png`` figure of a learning curve;
    ``to_overrides``: the run's TO settings the evaluation changed (named in the JSON)."""
    ensure_dir(out_dir)
    paths = {"csv": out_dir / f"{stem}.csv", "json": out_dir / f"{stem}.json", "png": out_dir / f"{stem}.png"}
    rows = [p.row() for p in points]
    with atomic_text_file(paths["csv"]) as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: csv_value(v) for k, v in row.items()})
    document: dict[str, Any] = {"title": title, "points": rows}
    if to_overrides:
        document["to_overrides"] = dict(to_overrides)
    atomic_write_text(paths["json"], json.dumps(document, indent=2))
    plot_learning_curve(points, paths["png"], title)
    return paths


def write_compare(
    rows: Sequence[Mapping[str, Any]],
    out: Path,
    title: str,
    reference_lines: Mapping[str, float] | None = None,
) -> dict[str, Path]:
    """``compare.csv`` (columns :data:`COMPARE_COLUMNS`) and ``compare.png`` in ``out``.

    ``reference_lines``: horizontal lines of the figure by label (e.g. the naive mean).
    """
    files = {"csv": out / "compare.csv", "png": out / "compare.png"}
    with atomic_text_file(files["csv"]) as handle:
        writer = csv.DictWriter(handle, fieldnames=list(COMPARE_COLUMNS))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: csv_value(row.get(k)) for k in COMPARE_COLUMNS})
    plot_compare(rows, files["png"], title, reference_lines)
    return files


def write_json(path: Path, record: Mapping[str, Any]) -> Path:
    """An outcome's JSON summary (``summary.json``, ``evaluate.json``), indented, replaced whole."""
    atomic_write_text(path, json.dumps(record, indent=2))
    return path


def write_evaluate_csv(path: Path, state_names: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """``evaluate.csv``: per initial state (:meth:`~cacto_cli.evaluation.model.EvaluateOutcome.rows`)
    the state, the rollout cost, the TO costs from the rollout and from the naive guess, their statuses."""
    with atomic_text_file(path) as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", *state_names, "rollout_cost", "to_policy_cost", "to_policy_status",
                         "to_naive_cost", "to_naive_status"])  # fmt: skip
        for row in rows:
            writer.writerow(
                [
                    row["index"],
                    *(repr(v) for v in row["x0"]),
                    *("" if row[k] is None else repr(row[k]) for k in ("rollout_cost", "to_policy_cost")),
                    row["to_policy_status"],
                    "" if row["to_naive_cost"] is None else repr(row["to_naive_cost"]),
                    row["to_naive_status"],
                ]
            )
    return path


def write_columns_csv(path: Path, columns: Mapping[str, np.ndarray]) -> Path:
    """Equal-length float columns as a CSV with a header, every value its exact repr (``toy.csv``)."""
    count = len(next(iter(columns.values()))) if columns else 0
    with atomic_text_file(path) as handle:
        writer = csv.writer(handle)
        writer.writerow(list(columns))
        for i in range(count):
            writer.writerow([repr(float(columns[k][i])) for k in columns])
    return path
