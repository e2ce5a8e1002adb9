"""Results of a region-grid evaluation as data: per-point outcomes, their summary, their JSON record."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cacto_cli.contracts import Cost, Region
from cacto_cli.to.tasks import DIVERGED_STATUS, TIMEOUT_STATUS


def finite_or_none(value: float) -> float | None:
    """``value`` as a float, or None where it is NaN or infinite (JSON has no NaN)."""
    return float(value) if math.isfinite(value) else None


@dataclass
class GridResult:
    """Per-point outcome of one grid evaluation plus what is needed to write and plot it."""

    config_path: str
    system: str
    cost_name: str
    region: str
    warm_start: str
    axes: tuple[str, ...]
    axis_values: list[np.ndarray]
    mesh: float
    fix: dict[str, float]
    state_names: tuple[str, ...]
    t0: float
    horizon: int
    workers: int
    initial_states: np.ndarray
    costs: np.ndarray
    successes: np.ndarray
    statuses: list[str]
    iterations: np.ndarray
    times: np.ndarray
    wall_time: float
    summary: dict[str, Any]
    cost: Cost | None = field(default=None, repr=False)
    solutions: list[tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)
    # The run's TO settings this evaluation changed (``--set to.KEY=VALUE``), by key.
    to_overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def points(self) -> int:
        """Number of grid points."""
        return len(self.costs)


@dataclass
class PolicyGrid:
    """A policy-warm-started grid with the pure rollouts' costs (and trajectories when just solved)."""

    result: GridResult
    rollout_costs: np.ndarray
    rollout_states: np.ndarray | None
    cached: bool


def summarize(
    costs: np.ndarray,
    successes: np.ndarray,
    times: np.ndarray | None = None,
    statuses: list[str] | None = None,
) -> dict[str, Any]:
    """Points, failures and cost statistics over the solved points (None where nothing was solved).

    With ``statuses``, the failures that were timeouts and diverged warm starts are counted too.
    """
    costs = np.asarray(costs, dtype=float)
    ok = np.asarray(successes, dtype=bool) & np.isfinite(costs)
    solved = costs[ok]
    summary: dict[str, Any] = {
        "points": int(costs.size),
        "solved": int(ok.sum()),
        "failures": int((~ok).sum()),
    }
    if statuses is not None:
        summary["timeouts"] = statuses.count(TIMEOUT_STATUS)
        summary["diverged_warm_starts"] = statuses.count(DIVERGED_STATUS)
    if solved.size:
        q1, median, q3 = np.percentile(solved, [25, 50, 75])
        stats = {
            "mean": solved.mean(),
            "median": median,
            "q1": q1,
            "q3": q3,
            "min": solved.min(),
            "max": solved.max(),
        }
        summary.update({k: float(v) for k, v in stats.items()})
    else:
        summary.update(dict.fromkeys(("mean", "median", "q1", "q3", "min", "max")))
    if times is not None:
        times = np.asarray(times, dtype=float)
        summary["mean_solve_time_s"] = float(times.mean()) if times.size else None
    return summary


def grid_record(result: GridResult) -> dict[str, Any]:
    """The JSON document of a grid evaluation: metadata, summary and one entry per point."""
    points = []
    for i in range(result.points):
        points.append(
            {
                "index": i,
                "state": {
                    name: float(v)
                    for name, v in zip(result.state_names, result.initial_states[i], strict=True)
                },
                "cost": finite_or_none(result.costs[i]),
                "success": bool(result.successes[i]),
                "status": result.statuses[i],
                "iterations": int(result.iterations[i]),
                "time_s": float(result.times[i]),
            }
        )
    record: dict[str, Any] = {
        "config": result.config_path,
        "system": result.system,
        "cost": result.cost_name,
        "region": result.region,
        "warm_start": result.warm_start,
        "axes": list(result.axes),
        "shape": [len(v) for v in result.axis_values],
        "mesh": result.mesh,
        "fix": result.fix,
        "t0": result.t0,
        "horizon": result.horizon,
        "workers": result.workers,
        "wall_time_s": result.wall_time,
        "summary": result.summary,
        "points": points,
    }
    if result.to_overrides:  # only then: the record of a grid with the run's own settings is unchanged
        record["to_overrides"] = dict(result.to_overrides)
    return record


def result_from_record(
    record: Mapping[str, Any], region: Region, state_names: tuple[str, ...], cost: Cost | None
) -> GridResult:
    """Rebuild a GridResult (without solutions) from its JSON record."""
    points = record["points"]
    return GridResult(
        config_path=str(record["config"]),
        system=str(record["system"]),
        cost_name=str(record["cost"]),
        region=str(record["region"]),
        warm_start=str(record["warm_start"]),
        axes=tuple(record["axes"]),
        axis_values=region.axis_values(float(record["mesh"])),
        mesh=float(record["mesh"]),
        fix={str(k): float(v) for k, v in record["fix"].items()},
        state_names=state_names,
        t0=float(record["t0"]),
        horizon=int(record["horizon"]),
        workers=int(record["workers"]),
        initial_states=np.array([[float(p["state"][n]) for n in state_names] for p in points]).reshape(
            -1, len(state_names)
        ),
        costs=np.array([math.nan if p["cost"] is None else float(p["cost"]) for p in points]),
        successes=np.array([bool(p["success"]) for p in points], dtype=bool),
        statuses=[str(p["status"]) for p in points],
        iterations=np.array([int(p["iterations"]) for p in points], dtype=int),
        times=np.array([float(p["time_s"]) for p in points]),
        wall_time=float(record["wall_time_s"]),
        summary=dict(record["summary"]),
        cost=cost,
        to_overrides=dict(record.get("to_overrides", {})),
    )
