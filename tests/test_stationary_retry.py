"""Stationary naive guesses (`to.stationary_retry`): a naive-warm-started solve that stops after 0 or
1 iterations is solved again from seeded perturbed controls, and the lower cost is kept.

The system is the example pendulum with its tip's target straight down: hanging at rest with zero
torque is the minimum, upright at rest is an equilibrium where the naive guess is stationary but
not a minimum (a saddle of the NLP).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cacto_cli.config import LoadedConfig, load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import TrajectoryOptimizer
from cacto_cli.to.runner import OCPTask, TOPool
from cacto_cli.to.stationary import PERTURBATION_SCALE, perturbed_controls

REPO = Path(__file__).resolve().parents[1]
H = 30
UPRIGHT = np.array([np.pi, 0.0])
HANGING = np.array([0.0, 0.0])


@pytest.fixture
def pendulum(pendulum_plugin: Path) -> LoadedConfig:
    """The example pendulum, goal hanging down."""
    return load_config(pendulum_plugin, [f"task.horizon={H}", "cost.goal=[0.0, -1.0]"])


def _optimizer(loaded: LoadedConfig, retry: bool) -> TrajectoryOptimizer:
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    optimizer = TrajectoryOptimizer(problem, {**loaded.data["to"], "stationary_retry": retry})
    optimizer.fork_guard = False  # no forked child per solve: the numbers are the same
    return optimizer


def test_a_saddle_is_left_for_a_strictly_lower_cost(pendulum: LoadedConfig) -> None:
    stuck = _optimizer(pendulum, retry=False).solve(UPRIGHT, H)
    # Today's behaviour: "converged" where it started, the cost of hanging upright for 1.5 s.
    assert stuck.success and stuck.iterations == 0 and not stuck.stationary_check
    problem = OptimalControlProblem(pendulum.system, pendulum.cost)
    at_rest = problem.trajectory_costs(np.tile(UPRIGHT, (H + 1, 1)), np.zeros((H, 1))).sum()
    assert stuck.total_cost == pytest.approx(at_rest, rel=1e-12)
    result = _optimizer(pendulum, retry=True).solve(UPRIGHT, H)
    assert result.success and result.stationary_check and result.stationary_retry
    assert result.iterations > 1
    assert result.total_cost < 0.9 * stuck.total_cost  # it falls and swings down: much cheaper
    # The returned trajectory is a solution: its cost is the cost of its states and controls.
    assert result.total_cost == pytest.approx(problem.trajectory_costs(result.states, result.controls).sum())
    assert np.allclose(result.states[0], UPRIGHT)


def test_a_true_minimum_keeps_the_first_result(pendulum: LoadedConfig) -> None:
    plain = _optimizer(pendulum, retry=False).solve(HANGING, H)
    result = _optimizer(pendulum, retry=True).solve(HANGING, H)
    assert plain.success and plain.iterations == 0
    assert result.stationary_check and not result.stationary_retry
    assert result.total_cost == plain.total_cost and result.iterations == 0
    assert np.array_equal(result.states, plain.states) and np.array_equal(result.controls, plain.controls)


def test_warm_started_solves_are_never_retried(pendulum: LoadedConfig) -> None:
    result = _optimizer(pendulum, retry=True).solve(UPRIGHT, H, warm_controls=np.zeros((H, 1)))
    assert result.iterations == 0 and not result.stationary_check


def test_the_perturbation_is_seeded_by_the_problem_and_small() -> None:
    u_max = [5.0]
    first = perturbed_controls(UPRIGHT, H, u_max)
    assert first.shape == (H, 1)
    assert np.array_equal(first, perturbed_controls(UPRIGHT.copy(), H, u_max))
    assert not np.array_equal(first, perturbed_controls(UPRIGHT, H - 1, u_max)[: H - 1])
    assert not np.array_equal(first, perturbed_controls(HANGING, H, u_max))
    assert np.all(np.abs(first) <= PERTURBATION_SCALE * 5.0) and np.abs(first).max() > 0.0
    assert np.all(np.abs(perturbed_controls(UPRIGHT, H, [np.inf])) <= PERTURBATION_SCALE)


def test_the_pool_counts_the_kept_retries(pendulum: LoadedConfig) -> None:
    tasks = [OCPTask(UPRIGHT, H), OCPTask(HANGING, H), OCPTask(np.array([1.0, 0.5]), H)]
    with TOPool(pendulum.problem_spec, 1, progress="off") as pool:
        results = pool.solve_all(tasks)
        stats = pool.last_phase
    assert [r.stationary_retry for r in results] == [True, False, False]
    assert stats.stationary_retries == 1 and stats.solved == 3
    assert results[0].value_gradient is not None  # V_x of the kept solution
