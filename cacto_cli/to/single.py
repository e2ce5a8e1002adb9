"""One TO problem from x0 at time t0 with the naive warm start, as a plain record (``cacto solve``).

The solve runs in a worker process (a Ray actor with ``executor.kind: ray``), so ``to.max_seconds``
holds whatever the solver does.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cacto_cli.config import LoadedConfig
from cacto_cli.contracts import System
from cacto_cli.errors import InvalidArgument
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor import make_executor
from cacto_cli.to.tasks import OCPTask


def horizon_from_t0(system: System, t0: float) -> int:
    """H = T − t0/dt, for t0 on the dt grid in [0, (T−1)·dt]."""
    last = (system.horizon - 1) * system.dt
    if not math.isfinite(t0) or t0 < -1e-9 or t0 > last + 1e-9:
        raise InvalidArgument("t0", f"must lie in [0, {last:g}] seconds ((T-1)·dt), got {t0:g}")
    steps = t0 / system.dt
    if abs(steps - round(steps)) > 1e-6:
        raise InvalidArgument("t0", f"{t0:g} s is not on the time grid (a multiple of dt = {system.dt:g} s)")
    return system.horizon - round(steps)


def solve_one(
    loaded: LoadedConfig,
    x_init: np.ndarray,
    t0: float = 0.0,
    warm: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[SolveResult, dict[str, Any]]:
    """Solve from ``x_init`` at ``t0`` (``warm``: warm-start states and controls, else the naive
    warm start); returns the result and its JSON record (without the config)."""
    system = loaded.system
    horizon = horizon_from_t0(system, float(t0))
    states, controls = (None, None) if warm is None else warm
    task = OCPTask(x_init, horizon, states, controls, t0_step=system.horizon - horizon)
    with make_executor(loaded.problem_spec, loaded.settings.executor, 1, progress="off") as pool:
        (result,) = pool.solve_all([task], value_gradients=True, label="solve")
    v_x = result.value_gradient
    record: dict[str, Any] = {
        "system": system.name,
        "cost": loaded.cost.name,
        "solver": loaded.settings.to.solver,
        "x0": np.asarray(x_init, dtype=float).tolist(),
        "t0": float(t0),
        "horizon": horizon,
        "total_cost": result.total_cost if math.isfinite(result.total_cost) else None,
        "success": result.success,
        "status": result.status,
        "iterations": result.iterations,
        "solve_time_s": result.wall_time,
        "build_time_s": result.build_time,
        "value_gradient_0": None if v_x is None else v_x[0].tolist(),
        "message": result.message,
        "diagnosis": result.diagnosis,
        "solver_output": result.solver_output,
        "state_names": list(system.state_names),
        "control_names": list(system.control_names),
        "states": result.states.tolist(),
        "controls": result.controls.tolist(),
        "node_costs": [c if math.isfinite(c) else None for c in result.node_costs.tolist()],
    }
    return result, record
