"""The actor step's batch terms against per-instance CasADi calls and finite differences of Q.

The actor's gradient dQ/da = l_u + (∂f/∂u)ᵀ ∇V(f(x, a)) is assembled from one mapped CasADi call per
batch. These tests take the shipped configurations (one and two controls) and check the batch terms
instance by instance, and the whole gradient against central differences of Q computed without the
batch code. With two controls a wrong reshape of the mapped ∂f/∂u once gave both components the same
column of ∂f/∂u, which the one-control tests in test_learning.py cannot see.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cacto_cli.config import load_config
from cacto_cli.learning.networks import Critic
from cacto_cli.learning.update_rule import actor_q_values
from cacto_cli.problem import OptimalControlProblem

REPO = Path(__file__).resolve().parents[1]
CONFIGS = ["double_integrator.yaml", "dubins.yaml", "single_integrator_1d.yaml"]


def problem_of(config: str) -> OptimalControlProblem:
    loaded = load_config(REPO / "plugins" / config)
    return OptimalControlProblem(loaded.system, loaded.cost)


def random_batch(problem: OptimalControlProblem, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    system = problem.system
    states = rng.uniform(system.sampling_low, system.sampling_high, size=(count, problem.n))
    controls = rng.uniform(-1.5, 1.5, size=(count, problem.m)) * np.asarray(system.control_max)
    return states, controls


@pytest.mark.parametrize("config", CONFIGS)
def test_actor_batch_matches_one_call_per_instance(config: str) -> None:
    problem = problem_of(config)
    states, controls = random_batch(problem, 7, seed=1)
    x_next, cost, jac_u, cost_u = problem.actor_batch(states, controls)
    for k in range(len(states)):
        single = problem.actor_terms(states[k], controls[k])
        assert np.allclose(x_next[k], np.asarray(single[0]).ravel(), rtol=1e-12, atol=1e-12)
        assert cost[k] == pytest.approx(float(single[1]), rel=1e-12, abs=1e-12)
        assert np.allclose(jac_u[k], np.asarray(single[2]), rtol=1e-12, atol=1e-12)
        assert np.allclose(cost_u[k], np.asarray(single[3]).ravel(), rtol=1e-12, atol=1e-12)


class FixedActions(torch.nn.Module):
    """An 'actor' whose output is a free parameter, so dQ/da is a parameter gradient."""

    def __init__(self, actions: np.ndarray) -> None:
        super().__init__()
        self.actions = torch.nn.Parameter(torch.as_tensor(actions, dtype=torch.float64))

    def forward(self, x_aug: torch.Tensor) -> torch.Tensor:
        return self.actions


@pytest.mark.parametrize("config", CONFIGS)
def test_actor_q_gradient_matches_central_differences(config: str) -> None:
    problem = problem_of(config)
    system = problem.system
    torch.manual_seed(0)
    critic = Critic(problem.n, system.state_scale, system.horizon * system.dt, hidden=(32, 32)).double()
    states, controls = random_batch(problem, 5, seed=2)
    times = np.full((len(states), 1), 3 * system.dt)
    x_aug = torch.as_tensor(np.concatenate([states, times], axis=1), dtype=torch.float64)
    actor = FixedActions(controls)
    q = actor_q_values(actor, critic, problem, x_aug)
    (gradient,) = torch.autograd.grad(q.sum(), actor.actions)

    def q_exact(k: int, action: np.ndarray) -> float:
        # Q(x, a) = l(x, a) + V(f(x, a), t + dt), one CasADi call per evaluation.
        x_next = np.asarray(problem.dynamics(states[k], action)).ravel()
        cost = float(problem.running_cost(states[k], action))
        x_aug_next = torch.as_tensor(np.append(x_next, times[k, 0] + system.dt), dtype=torch.float64)
        with torch.no_grad():
            return cost + float(critic(x_aug_next[None, :]))

    step = 1e-6
    for k in range(len(states)):
        for j in range(problem.m):
            plus, minus = controls[k].copy(), controls[k].copy()
            plus[j] += step
            minus[j] -= step
            expected = (q_exact(k, plus) - q_exact(k, minus)) / (2 * step)
            assert float(gradient[k, j]) == pytest.approx(expected, rel=1e-5, abs=1e-7), (k, j)
