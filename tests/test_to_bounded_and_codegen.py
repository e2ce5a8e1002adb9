"""Every TO solve bounded by ``to.max_seconds`` in-process too (both solvers)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cacto_cli.config import load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import TIMEOUT_STATUS, TrajectoryOptimizer
from cacto_cli.to.runner import TIMEOUT_STATUS as POOL_TIMEOUT_STATUS
from cacto_cli.to.runner import OCPTask, TOPool

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
ARM_HORIZON = 100


@pytest.fixture(scope="module")
def arm() -> tuple:
    loaded = load_config(PLUGINS / "manipulator_3dof.yaml", [f"task.horizon={ARM_HORIZON}"])
    return loaded, OptimalControlProblem(loaded.system, loaded.cost)


def _hard_state(problem: OptimalControlProblem) -> np.ndarray:
    # A seeded arm state whose solve takes several seconds with either solver (> 100 iterations).
    return np.random.default_rng(0).uniform(-1.0, 1.0, problem.n)


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_in_process_solve_stops_at_max_seconds(arm: tuple, solver: str) -> None:
    loaded, problem = arm
    limit = 0.3
    optimizer = TrajectoryOptimizer(problem, {**loaded.data["to"], "solver": solver, "max_seconds": limit})
    optimizer.solver_for(ARM_HORIZON)  # the build is not part of the solve's limit
    start = time.perf_counter()
    result = optimizer.solve(_hard_state(problem), ARM_HORIZON)
    took = time.perf_counter() - start
    assert TIMEOUT_STATUS == POOL_TIMEOUT_STATUS  # what the pools and the counts understand
    assert result.status == TIMEOUT_STATUS and not result.success
    assert "to.max_seconds = 0.3 s" in result.message
    assert took < 10.0  # loosely: the unbounded solve takes ~6 s unloaded, longer on a busy machine
    assert result.wall_time >= limit * 0.9
    # The optimizer still serves: a short problem within the limit solves.
    quick = TrajectoryOptimizer(problem, {**loaded.data["to"], "solver": solver, "max_seconds": 30})
    assert quick.solve(np.full(problem.n, 0.1), 20).success


def test_forked_fatrop_solve_gives_the_in_process_numbers() -> None:
    loaded = load_config(PLUGINS / "dubins.yaml", ["task.horizon=30"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    forked = TrajectoryOptimizer(problem, loaded.data["to"])
    forked.fork_guard = True
    direct = TrajectoryOptimizer(problem, loaded.data["to"])
    direct.fork_guard = False
    x0 = np.array([6.0, -4.5, 0.3, 1.0, 0.0])
    a, b = forked.solve(x0, 30), direct.solve(x0, 30)
    assert a.success and a.status == b.status and a.iterations == b.iterations > 0
    assert a.total_cost == b.total_cost
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.multipliers, b.multipliers)


def test_pool_counts_a_solver_stopped_timeout(arm: tuple) -> None:
    # IPOPT stops itself at the limit inside the worker: a timeout result, counted, the worker kept.
    loaded, problem = arm
    spec = load_config(
        PLUGINS / "manipulator_3dof.yaml",
        [f"task.horizon={ARM_HORIZON}", "to.solver=ipopt", "to.max_seconds=0.5"],
    ).problem_spec
    tasks = [OCPTask(_hard_state(problem), ARM_HORIZON), OCPTask(np.full(problem.n, 0.1), 5)]
    with TOPool(spec, 1, progress="off") as pool:
        results = pool.solve_all(tasks, value_gradients=False)
    assert results[0].status == TIMEOUT_STATUS and not results[0].success
    assert results[1].success
    assert pool.last_phase.timeouts == 1
