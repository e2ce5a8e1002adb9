"""Region-grid evaluation (SPEC §8): solve TO from every grid point of a region and summarize.

Plain functions so that callers other than ``cacto grid-eval CONFIG`` can reuse them: a warm start is
any callable mapping initial states (B, n) to (states (B, H+1, n), controls (B, H, m)); ``None`` is
the naive warm start (states x_init, controls 0), which needs no policy.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.config import LoadedConfig
from cacto_cli.contracts import Region
from cacto_cli.errors import InternalFailure, UserInputError
from cacto_cli.learning.run_dir import CONFIG_FILE
from cacto_cli.to.runner import DIVERGED_STATUS, TIMEOUT_STATUS, OCPTask, TOPool

WarmStartFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
WARM_STARTS = ("naive", "policy", "both")


def is_run_dir(path: Path) -> bool:
    """Whether ``path`` is a training run directory (a folder holding config.yaml) rather than a CONFIG."""
    return path.is_dir() and (path / CONFIG_FILE).is_file()


def check_region(loaded: LoadedConfig, region_name: str, where: str = "") -> Region:
    """The named region; an unknown name is a UserInputError naming the valid ones (``where``: prefix)."""
    if region_name not in loaded.regions:
        valid = ", ".join(sorted(loaded.regions)) or "none"
        prefix = f"{where}: " if where else ""
        raise UserInputError(f"{prefix}--region: unknown region {region_name!r}; valid regions: {valid}")
    return loaded.regions[region_name]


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
    cost: Any = field(default=None, repr=False)
    solutions: list[tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)

    @property
    def points(self) -> int:
        """Number of grid points."""
        return len(self.costs)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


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


def parse_fix(items: list[str] | None, state_names: tuple[str, ...]) -> dict[str, float]:
    """``NAME=VALUE`` strings -> {state name: value}; unknown names and non-numbers are UserInputErrors."""
    fixed: dict[str, float] = {}
    for item in items or []:
        if "=" not in item:
            raise UserInputError(f"--fix {item!r}: expected NAME=VALUE, e.g. vx=0")
        name, raw = (part.strip() for part in item.split("=", 1))
        if name not in state_names:
            raise UserInputError(
                f"--fix {item!r}: unknown state {name!r}; states are {', '.join(state_names)}"
            )
        try:
            value = float(raw)
        except ValueError:
            raise UserInputError(f"--fix {item!r}: {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise UserInputError(f"--fix {item!r}: the value must be finite")
        fixed[name] = value
    return fixed


def region_horizon(loaded: LoadedConfig, t0: float) -> int:
    """H = T − t0/dt for a region starting at time t0 (which must lie on the dt grid)."""
    system = loaded.system
    steps = t0 / system.dt
    if abs(steps - round(steps)) > 1e-6 or not 0 <= round(steps) <= system.horizon - 1:
        raise UserInputError(f"region t0 {t0} is not a multiple of dt={system.dt} in [0, (T-1)·dt]")
    return system.horizon - round(steps)


def evaluate_grid(
    loaded: LoadedConfig,
    region_name: str,
    warm_start_fn: WarmStartFn | None = None,
    mesh: float | None = None,
    fix: Mapping[str, float] | None = None,
    workers: int = 1,
    warm_start_label: str | None = None,
    progress: str = "auto",
    pool: TOPool | None = None,
) -> GridResult:
    """Solve TO from every point of the region's grid (full horizon from the region's t0).

    ``pool``: an open TOPool of this configuration to reuse (e.g. across checkpoints); by default one
    is started for this call. ``solutions`` of the result keeps each point's (states, controls).
    """
    region = check_region(loaded, region_name)
    if mesh is not None and not (math.isfinite(mesh) and mesh > 0):
        raise UserInputError(f"--mesh: must be a positive number, got {mesh}")
    fix = dict(fix or {})
    for name in fix:
        if name in region.axes:
            raise UserInputError(f"--fix {name}: {name!r} is a grid axis of region {region_name!r}")
    system = loaded.system
    initial_states = region.initial_states(system.state_names, mesh, fix)
    horizon = region_horizon(loaded, region.t0)
    if warm_start_fn is None:
        tasks = [OCPTask(x, horizon, tag=i) for i, x in enumerate(initial_states)]
        label = warm_start_label or "naive"
    else:
        warm_states, warm_controls = (np.asarray(a, dtype=float) for a in warm_start_fn(initial_states))
        points = len(initial_states)
        expected = ((points, horizon + 1, system.n), (points, horizon, system.m))
        if (warm_states.shape, warm_controls.shape) != expected:
            raise InternalFailure(
                f"warm start returned states {warm_states.shape} and controls {warm_controls.shape}, "
                f"expected {expected[0]} and {expected[1]}"
            )
        tasks = [
            OCPTask(x, horizon, warm_states[i], warm_controls[i], tag=i) for i, x in enumerate(initial_states)
        ]
        label = warm_start_label or "custom"
    start = time.perf_counter()
    owned = TOPool(loaded.data, workers, progress=progress) if pool is None else nullcontext(pool)
    with owned as active:
        results = active.solve_all(tasks, value_gradients=False, label=f"grid {region_name} ({label})")
    wall = time.perf_counter() - start
    costs = np.array([r.total_cost for r in results], dtype=float)
    successes = np.array([r.success for r in results], dtype=bool)
    times = np.array([r.wall_time for r in results], dtype=float)
    return GridResult(
        config_path=loaded.path,
        system=system.name,
        cost_name=loaded.cost.name,
        region=region_name,
        warm_start=label,
        axes=tuple(region.axes),
        axis_values=region.axis_values(mesh),
        mesh=float(mesh if mesh is not None else region.mesh),
        fix=fix,
        state_names=tuple(system.state_names),
        t0=float(region.t0),
        horizon=horizon,
        workers=workers,
        initial_states=initial_states,
        costs=costs,
        successes=successes,
        statuses=[r.status for r in results],
        iterations=np.array([r.iterations for r in results], dtype=int),
        times=times,
        wall_time=wall,
        summary=summarize(costs, successes, times, [r.status for r in results]),
        cost=loaded.cost,
        solutions=[(r.states, r.controls) for r in results],
    )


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
                "cost": _finite_or_none(result.costs[i]),
                "success": bool(result.successes[i]),
                "status": result.statuses[i],
                "iterations": int(result.iterations[i]),
                "time_s": float(result.times[i]),
            }
        )
    return {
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


def write_grid_outputs(result: GridResult, out_dir: str | Path, stem: str = "grid") -> dict[str, Path]:
    """Write ``{stem}.csv``, ``{stem}.json`` and the ``{stem}.png`` heat map; returns their paths."""
    from cacto_cli.evaluation.plots import plot_grid

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserInputError(f"--out {out}: cannot create the directory ({exc.strerror})") from None
    paths = {"csv": out / f"{stem}.csv", "json": out / f"{stem}.json", "png": out / f"{stem}.png"}
    with paths["csv"].open("w", newline="") as handle:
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
    paths["json"].write_text(json.dumps(grid_record(result), indent=2))
    plot_grid(result, paths["png"])
    return paths
