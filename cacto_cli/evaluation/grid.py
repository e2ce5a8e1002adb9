"""Region-grid evaluation (SPEC §8): solve TO from every grid point of a region.

A grid is a :class:`GridSpec` (region, mesh, fixed components), which also keys the evaluation
cache. A warm start is any callable mapping initial states (B, n) to (states (B, H+1, n), controls
(B, H, m)); ``None`` is the naive warm start (states x_init, controls 0), which needs no policy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from cacto_cli.config import LoadedConfig
from cacto_cli.contracts import MAX_GRID_POINTS, Region, System
from cacto_cli.errors import InternalFailure, InvalidArgument, RegionError, UserInputError
from cacto_cli.evaluation.results import GridResult, summarize
from cacto_cli.to.executor import Executor, make_executor
from cacto_cli.to.tasks import OCPTask

WarmStartFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
WarmStart = Literal["naive", "policy", "both"]
WARM_STARTS: tuple[WarmStart, ...] = ("naive", "policy", "both")


def check_warm_start(warm_start: str) -> WarmStart:
    """One of :data:`WARM_STARTS` (an :class:`InvalidArgument` ``warm_start`` otherwise)."""
    if warm_start not in WARM_STARTS:
        raise InvalidArgument("warm_start", f"must be one of {', '.join(WARM_STARTS)}, got {warm_start!r}")
    return warm_start


def check_region(loaded: LoadedConfig, region_name: str, where: str = "") -> Region:
    """The named region; an unknown name is a :class:`RegionError` naming the valid ones."""
    if region_name not in loaded.regions:
        raise RegionError(region_name, list(loaded.regions), where)
    return loaded.regions[region_name]


@dataclass(frozen=True)
class GridSpec:
    """Which grid: a region of the system, optionally at another ``mesh``, with components ``fix``ed."""

    region: str
    mesh: float | None = None
    fix: Mapping[str, float] = field(default_factory=dict)

    def check(self, loaded: LoadedConfig, where: str = "") -> Region:
        """The region, after checking the region name, the mesh and the fixed components."""
        region = check_region(loaded, self.region, where)
        if self.mesh is not None and not (math.isfinite(self.mesh) and self.mesh > 0):
            raise InvalidArgument("mesh", f"must be a positive number, got {self.mesh}")
        points = region.point_count(self.mesh)
        if points > MAX_GRID_POINTS:
            limit = f"more than {MAX_GRID_POINTS}"
            raise InvalidArgument(
                "mesh", f"{self.mesh:g} gives {points} points in region {self.region!r}, {limit}"
            )
        for name in self.fix:
            if name in region.axes:
                raise InvalidArgument("fix", f"{name!r} is a grid axis of region {self.region!r}", item=name)
        return region

    @property
    def tag(self) -> str:
        """'' for the region's own grid, else e.g. ``_mesh5_vx0.5`` (keeps output names apart)."""
        parts = [] if self.mesh is None else [f"mesh{self.mesh:g}"]
        parts += [f"{safe_name(k)}{self.fix[k]:g}" for k in sorted(self.fix)]
        return "".join(f"_{p}" for p in parts)


def safe_name(text: str) -> str:
    """``text`` with everything but letters, digits and ``_.=-`` replaced, for file names."""
    import re

    return re.sub(r"[^A-Za-z0-9_.=-]", "_", text)


def override_texts(to_overrides: Mapping[str, Any]) -> list[str]:
    """The TO overrides of an evaluation as ``to.KEY=VALUE`` texts, in the order given."""
    return [f"to.{k}={v:g}" if isinstance(v, float) else f"to.{k}={v}" for k, v in to_overrides.items()]


def overrides_tag(to_overrides: Mapping[str, Any]) -> str:
    """'' without TO overrides, else e.g. ``_to.max_iter=1``: an evaluation with other TO settings
    writes its default outputs beside those of the run's own, not over them."""
    return "".join(f"_{safe_name(text)}" for text in override_texts(to_overrides))


def overrides_note(to_overrides: Mapping[str, Any]) -> str:
    """'' without TO overrides, else e.g. `` (to.max_iter=1)``, for a title."""
    return f" ({', '.join(override_texts(to_overrides))})" if to_overrides else ""


def region_horizon(system: System, t0: float) -> int:
    """H = T − t0/dt for a region starting at time t0 (which must lie on the dt grid)."""
    steps = t0 / system.dt
    if abs(steps - round(steps)) > 1e-6 or not 0 <= round(steps) <= system.horizon - 1:
        raise UserInputError(f"region t0 {t0} is not a multiple of dt={system.dt} in [0, (T-1)·dt]")
    return system.horizon - round(steps)


def evaluate_grid(
    loaded: LoadedConfig,
    grid: GridSpec,
    warm_start_fn: WarmStartFn | None = None,
    workers: int = 1,
    warm_start_label: str | None = None,
    progress: str = "auto",
    pool: Executor | None = None,
) -> GridResult:
    """Solve TO from every point of the grid (full horizon from the region's t0).

    ``pool``: an open executor of this configuration to reuse (e.g. across checkpoints); by default
    the one ``executor.kind`` names is started for this call, with ``workers`` (0: one per CPU).
    ``solutions`` of the result keeps each point's (states, controls).
    """
    region = grid.check(loaded)
    fix = dict(grid.fix)
    system = loaded.system
    initial_states = region.initial_states(system.state_names, grid.mesh, fix)
    horizon = region_horizon(system, region.t0)
    t0_step = system.horizon - horizon
    if warm_start_fn is None:
        tasks = [OCPTask(x, horizon, t0_step=t0_step, point=i) for i, x in enumerate(initial_states)]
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
            OCPTask(x, horizon, warm_states[i], warm_controls[i], t0_step=t0_step, point=i)
            for i, x in enumerate(initial_states)
        ]
        label = warm_start_label or "custom"
    start = time.perf_counter()
    owned = (
        make_executor(loaded.problem_spec, loaded.settings.executor, workers, progress)
        if pool is None
        else nullcontext(pool)
    )
    with owned as active:
        results = active.solve_all(tasks, value_gradients=False, label=f"grid {grid.region} ({label})")
        workers = active.workers
    wall = time.perf_counter() - start
    costs = np.array([r.total_cost for r in results], dtype=float)
    successes = np.array([r.success for r in results], dtype=bool)
    times = np.array([r.wall_time for r in results], dtype=float)
    return GridResult(
        config_path=loaded.path,
        system=system.name,
        cost_name=loaded.cost.name,
        region=grid.region,
        warm_start=label,
        axes=tuple(region.axes),
        axis_values=region.axis_values(grid.mesh),
        mesh=float(grid.mesh if grid.mesh is not None else region.mesh),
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
