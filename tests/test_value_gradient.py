"""V_x from the DDP backward pass against IPOPT's multipliers and finite differences of the optimum.

Sign convention (see cacto_cli.to.engine): constraints x_0 − x_init and x_{t+1} − f(x_t, u_t) with the
Lagrangian J + λᵀg, so V_x(t) = −λ_t, and V_x(0) = dJ*/dx_init.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cacto_cli.config import load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import TrajectoryOptimizer
from cacto_cli.to.value_gradient import terminal_derivatives, value_gradient

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
HORIZON = 40
TIGHT = {"tol": 1e-11, "acceptable_tol": 1e-11, "max_iter": 3000}
RTOL = 1e-4

CASES = {
    "double_integrator": [
        [10.0, 0.0, 0.0, 0.0],
        [6.0, -3.0, 0.5, 1.0],
        [-10.0, 8.0, -1.0, 0.0],
    ],
    "dubins": [
        [10.0, 2.0, 0.3, 0.0, 0.0],
        [4.0, -6.0, 2.0, 1.0, 0.5],
        [-9.0, 9.0, -1.2, 0.0, 0.0],
    ],
}


@pytest.fixture(scope="module", params=sorted(CASES))
def setup(request: pytest.FixtureRequest) -> tuple:
    loaded = load_config(PLUGINS / f"{request.param}.yaml", [f"task.horizon={HORIZON}"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    optimizer = TrajectoryOptimizer(problem, {**loaded.data["to"], **TIGHT})
    return request.param, problem, optimizer


def _close(actual: np.ndarray, expected: np.ndarray) -> None:
    """Equal to RTOL relative, measured against the largest component (some are exactly zero)."""
    scale = max(float(np.abs(expected).max()), 1e-12)
    np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=RTOL * scale)


@pytest.mark.parametrize("case", range(3))
def test_value_gradient_equals_multipliers_and_finite_differences(setup: tuple, case: int) -> None:
    name, problem, optimizer = setup
    x0 = np.array(CASES[name][case])
    result = optimizer.solve(x0, HORIZON)
    assert result.success, result.status
    v_x = value_gradient(problem, result.states, result.controls)
    assert v_x.shape == (HORIZON + 1, problem.n)
    # Every node: V_x(t) = −λ_t (λ_0 of x_0 − x_init, λ_t of x_t − f(x_{t−1}, u_{t−1})).
    for t in range(HORIZON + 1):
        _close(v_x[t], -result.multipliers[t])
    # Central differences of the optimal cost, warm-started from the solution to stay in its minimum.
    step = 1e-4
    derivative = np.empty(problem.n)
    for i in range(problem.n):
        costs = []
        for sign in (1.0, -1.0):
            shifted = x0.copy()
            shifted[i] += sign * step
            r = optimizer.solve(shifted, HORIZON, result.states, result.controls, result.multipliers)
            assert r.success, r.status
            costs.append(r.total_cost)
        derivative[i] = (costs[0] - costs[1]) / (2 * step)
    _close(v_x[0], derivative)


def test_terminal_node_is_terminal_cost_gradient(setup: tuple) -> None:
    name, problem, optimizer = setup
    result = optimizer.solve(np.array(CASES[name][0]), HORIZON)
    v_x = value_gradient(problem, result.states, result.controls)
    grad = np.asarray(problem.terminal_gradient(result.states[-1])).ravel()
    np.testing.assert_allclose(v_x[-1], grad, rtol=1e-12, atol=1e-14)
    assert terminal_derivatives(problem) is terminal_derivatives(problem)  # built once per problem


def test_shape_mismatch_is_an_error(setup: tuple) -> None:
    _, problem, _ = setup
    with pytest.raises(ValueError, match="value_gradient needs"):
        value_gradient(problem, np.zeros((5, problem.n)), np.zeros((5, problem.m)))
