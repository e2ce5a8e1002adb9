"""The TO engine (cached multiple-shooting solvers) and the TO-phase runner."""

from __future__ import annotations

import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from cacto_cli.config import load_config
from cacto_cli.errors import UserInputError
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import TrajectoryOptimizer, solve_ocp
from cacto_cli.to.runner import OCPTask, TOPool

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
HORIZON = 40


@pytest.fixture(scope="module")
def di() -> tuple:
    loaded = load_config(PLUGINS / "double_integrator.yaml", [f"task.horizon={HORIZON}"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    return loaded, problem, TrajectoryOptimizer(problem, loaded.data["to"])


@pytest.fixture(scope="module")
def dubins() -> tuple:
    loaded = load_config(PLUGINS / "dubins.yaml", [f"task.horizon={HORIZON}"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    return loaded, problem, TrajectoryOptimizer(problem, loaded.data["to"])


def test_solution_shapes_costs_and_constraints(di: tuple) -> None:
    _, problem, optimizer = di
    x0 = np.array([10.0, 1.0, 0.0, 0.0])
    result = optimizer.solve(x0, HORIZON)
    assert result.success and result.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert result.states.shape == (HORIZON + 1, 4) and result.controls.shape == (HORIZON, 2)
    assert result.node_costs.shape == (HORIZON + 1,) and result.multipliers.shape == (HORIZON + 1, 4)
    assert result.total_cost == pytest.approx(result.node_costs.sum(), rel=1e-12)
    terminal = float(problem.terminal_cost(result.states[-1]))
    assert result.node_costs[-1] == pytest.approx(terminal, rel=1e-12)
    np.testing.assert_allclose(result.states[0], x0, atol=1e-9)
    rolled = problem.step(result.states[:-1], result.controls)
    np.testing.assert_allclose(result.states[1:], rolled, atol=1e-7)
    assert result.iterations > 0 and result.wall_time > 0


def test_solver_cached_per_horizon(di: tuple) -> None:
    _, _, optimizer = di
    first = optimizer.solver_for(HORIZON)
    assert optimizer.solver_for(HORIZON) is first
    optimizer.solve(np.array([5.0, 0.0, 0.0, 0.0]), 10)
    assert {10, HORIZON} <= set(optimizer.cached_horizons)
    assert optimizer.solver_for(10) is not first


def test_warm_start_from_solution_converges_at_once(dubins: tuple) -> None:
    _, _, optimizer = dubins
    x0 = np.array([10.0, 2.0, 0.3, 0.0, 0.0])
    cold = optimizer.solve(x0, HORIZON)
    warm = optimizer.solve(x0, HORIZON, cold.states, cold.controls, cold.multipliers)
    assert cold.success and warm.success
    assert warm.iterations < cold.iterations
    assert warm.total_cost == pytest.approx(cold.total_cost, rel=1e-6)


def test_max_iter_one_fails_without_raising_and_caller_continues(di: tuple) -> None:
    loaded, problem, optimizer = di
    limited = TrajectoryOptimizer(problem, {**loaded.data["to"], "max_iter": 1})
    x0 = np.array([12.0, -2.0, 0.0, 0.0])
    failed = limited.solve(x0, HORIZON)
    assert not failed.success
    assert failed.status == "Maximum_Iterations_Exceeded"
    assert "Maximum_Iterations_Exceeded" in failed.message
    assert optimizer.solve(x0, HORIZON).success  # the run goes on


@pytest.mark.parametrize("where", ["states", "controls"])
def test_nan_warm_start_rejected_before_solving(di: tuple, where: str) -> None:
    _, _, optimizer = di
    x0 = np.array([3.0, 0.0, 0.0, 0.0])
    states, controls = np.tile(x0, (HORIZON + 1, 1)), np.zeros((HORIZON, 2))
    (states if where == "states" else controls)[5, 1] = np.nan
    with pytest.raises(UserInputError, match=rf"warm-start {where} are not finite .*node 5"):
        optimizer.solve(x0, HORIZON, states, controls)


def test_bad_inputs_are_user_errors(di: tuple) -> None:
    _, problem, optimizer = di
    with pytest.raises(UserInputError, match="4 components"):
        optimizer.solve(np.zeros(3), HORIZON)
    with pytest.raises(UserInputError, match="not finite"):
        optimizer.solve(np.array([np.inf, 0, 0, 0]), HORIZON)
    with pytest.raises(UserInputError, match="shape"):
        optimizer.solve(np.zeros(4), HORIZON, warm_states=np.zeros((HORIZON, 4)))
    with pytest.raises(UserInputError, match="horizon"):
        optimizer.solve(np.zeros(4), 0)
    with pytest.raises(UserInputError, match=r"to\.solver"):
        TrajectoryOptimizer(problem, {"solver": "snopt"})


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_hard_control_bounds(di: tuple, solver: str) -> None:
    loaded, problem, _ = di
    bounded = TrajectoryOptimizer(problem, {**loaded.data["to"], "control_bounds": "hard", "solver": solver})
    result = bounded.solve(np.array([14.0, 0.0, 0.0, 0.0]), HORIZON)
    assert result.success
    assert np.all(np.abs(result.controls) <= loaded.system.control_max + 1e-6)


def test_solve_ocp_matches_optimizer(di: tuple) -> None:
    loaded, problem, optimizer = di
    x0 = np.array([8.0, 3.0, 0.0, 0.0])
    one = solve_ocp(problem, loaded.data["to"], x0, HORIZON)
    assert one.total_cost == pytest.approx(optimizer.solve(x0, HORIZON).total_cost, rel=1e-9)


def test_fatrop_matches_ipopt(di: tuple) -> None:
    loaded, problem, optimizer = di
    fatrop = TrajectoryOptimizer(problem, {**loaded.data["to"], "solver": "fatrop"})
    x0 = np.array([10.0, 0.0, 0.0, 0.0])
    a, b = optimizer.solve(x0, HORIZON), fatrop.solve(x0, HORIZON)
    assert a.success and b.success
    assert b.total_cost == pytest.approx(a.total_cost, rel=1e-5)
    np.testing.assert_allclose(b.multipliers, a.multipliers, rtol=1e-3, atol=1e-5)
    limited = TrajectoryOptimizer(problem, {"solver": "fatrop", "max_iter": 1}).solve(x0, HORIZON)
    assert not limited.success and limited.status == "Maximum_Iterations_Exceeded"


# --- runner -------------------------------------------------------------------------------------


def _tasks(count: int, seed: int = 0) -> list[OCPTask]:
    rng = np.random.default_rng(seed)
    tasks = []
    for i in range(count):
        x0 = np.r_[rng.uniform(-15, 15, 2), rng.uniform(-2, 2, 2)]
        tasks.append(OCPTask(x0, int(rng.integers(5, HORIZON + 1)), point=100 + i))
    return tasks


def test_runner_same_costs_with_one_and_two_workers(di: tuple) -> None:
    loaded, _, _ = di
    tasks = _tasks(16)
    with TOPool(loaded.problem_spec, 1, progress="off") as pool:
        serial = pool.solve_all(tasks)
    with TOPool(loaded.problem_spec, 2, progress="off") as pool:
        parallel = pool.solve_all(tasks)
        again = pool.solve_all(tasks[:4], value_gradients=False)  # the pool serves several phases
    assert [r.point for r in serial] == [r.point for r in parallel] == [t.point for t in tasks]
    assert all(r.success for r in serial + parallel)
    np.testing.assert_allclose([r.total_cost for r in parallel], [r.total_cost for r in serial], rtol=1e-9)
    for task, r in zip(tasks, parallel, strict=True):
        assert r.horizon == task.horizon and r.value_gradient.shape == (task.horizon + 1, 4)
        np.testing.assert_allclose(r.x_init, task.x_init)
    assert all(r.value_gradient is None for r in again)


def test_runner_bad_warm_start_fails_only_that_task(di: tuple, capsys: pytest.CaptureFixture) -> None:
    loaded, _, _ = di
    x0 = np.array([4.0, 1.0, 0.0, 0.0])
    bad_states = np.full((11, 4), np.nan)
    tasks = [OCPTask(x0, 10), OCPTask(x0, 10, bad_states, np.zeros((10, 2))), OCPTask(x0, 12)]
    with TOPool(loaded.problem_spec, 1, progress="line") as pool:
        results = pool.solve_all(tasks, label="TO test")
    assert [r.success for r in results] == [True, False, True]
    assert results[1].status == "Diverged_Warm_Start" and "not finite" in results[1].message
    assert math.isnan(results[1].total_cost) and results[1].value_gradient is None
    line = capsys.readouterr().err.strip().splitlines()
    assert len(line) == 1 and line[0].startswith("TO test: 3 problems, 2 solved, 1 failed")


def test_a_killed_worker_is_replaced_and_the_phase_completes_with_the_same_results() -> None:
    loaded = load_config("plugins/double_integrator.yaml", ["task.horizon=10"])
    tasks = [OCPTask(x_init=np.array([5.0 + i, 1.0, 0.0, 0.0]), horizon=10) for i in range(6)]
    with TOPool(loaded.problem_spec, workers=2, progress="off") as pool:
        before = pool.solve_all(tasks, value_gradients=False)
        victim = pool.worker_pids[0]
        os.kill(victim, signal.SIGKILL)
        after = pool.solve_all(tasks, value_gradients=False)
        assert victim not in pool.worker_pids and len(pool.worker_pids) == 2
        assert pool.last_phase.worker_deaths == 1
    assert [r.total_cost for r in after] == [r.total_cost for r in before]
