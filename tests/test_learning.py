"""Sobolev learning and the actor step, on problems whose answer is known in closed form."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from cacto_cli.contracts import Cost, System
from cacto_cli.learning.networks import Actor, Critic, value_and_state_gradient
from cacto_cli.learning.schedules import updates_for_iteration
from cacto_cli.learning.targets import critic_loss
from cacto_cli.learning.update_rule import actor_q_values, actor_regularization, regularized_gradients
from cacto_cli.problem import OptimalControlProblem


def smooth_value(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V(x) = sin(x1)·cos(x2) + 0.3·x1² on [-2, 2]², and its gradient."""
    v = np.sin(x[:, 0]) * np.cos(x[:, 1]) + 0.3 * x[:, 0] ** 2
    g = np.stack([np.cos(x[:, 0]) * np.cos(x[:, 1]) + 0.6 * x[:, 0], -np.sin(x[:, 0]) * np.sin(x[:, 1])], 1)
    return v, g


def fit_critic(kind: str, k_s: float, updates: int = 400, seed: int = 0) -> float:
    """Train a critic on samples of smooth_value; return the RMS gradient error on fresh points."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    critic = Critic(2, [2.0, 2.0], 1.0, kind=kind, hidden=(32, 32, 32), omega0=3.0)
    target = Critic(2, [2.0, 2.0], 1.0, kind=kind, hidden=(32, 32, 32), omega0=3.0)
    optimizer = torch.optim.Adam(critic.parameters(), lr=2e-3)
    train_x = rng.uniform(-2, 2, size=(256, 2))
    v, g = smooth_value(train_x)
    states = np.concatenate([train_x, np.zeros((256, 1))], 1)
    for _ in range(updates):
        idx = rng.integers(0, 256, size=64)
        batch = {
            "state": torch.tensor(states[idx], dtype=torch.float32),
            "cost_to_go": torch.tensor(v[idx], dtype=torch.float32),
            "next_state": torch.zeros(64, 3),
            "value_gradient": torch.tensor(g[idx], dtype=torch.float32),
            "done": torch.ones(64, dtype=torch.bool),
            "terminal": torch.ones(64, dtype=torch.bool),
        }
        loss = critic_loss(critic, target, batch, k_s)
        optimizer.zero_grad()
        loss.total.backward()
        optimizer.step()
    test_x = np.random.default_rng(99).uniform(-1.8, 1.8, size=(500, 2))
    _, g_true = smooth_value(test_x)
    x_aug = torch.tensor(np.concatenate([test_x, np.zeros((500, 1))], 1), dtype=torch.float32)
    _, g_net = value_and_state_gradient(critic, x_aug, create_graph=False)
    return float(np.sqrt(np.mean((g_net.numpy() - g_true) ** 2)))


def test_sobolev_term_lowers_gradient_error() -> None:
    plain = fit_critic("sine", k_s=0.0)
    sobolev = fit_critic("sine", k_s=1.0)
    assert sobolev < 0.7 * plain, (sobolev, plain)


def test_siren_beats_relu_on_gradient_error() -> None:
    siren = fit_critic("sine", k_s=1.0)
    relu = fit_critic("relu", k_s=1.0)
    assert siren < relu, (siren, relu)


class QuadraticValue(torch.nn.Module):
    """A stand-in critic with V(x, t) = x² exactly, so Q has a closed-form minimizer."""

    n_state = 1

    def forward(self, x_aug: torch.Tensor) -> torch.Tensor:
        return x_aug[:, 0] ** 2


def integrator_problem(dt: float, w_u: float) -> OptimalControlProblem:
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    system = System(
        name="line",
        state_names=("x",),
        control_names=("u",),
        dt=dt,
        horizon=10,
        dynamics=ca.Function("f", [x, u], [x + dt * u]),
        end_effector=ca.Function("p", [x], [ca.vertcat(x, 0)]),
        sampling_low=np.array([-1.0]),
        sampling_high=np.array([1.0]),
        state_scale=np.array([1.0]),
        control_max=np.array([10.0]),
    )
    cost = Cost("quadratic", ca.Function("l", [x, u], [w_u * u**2]), ca.Function("lT", [x], [0 * x]))
    return OptimalControlProblem(system, cost)


def test_actor_step_lowers_q_towards_known_optimum() -> None:
    dt, w_u = 0.5, 0.25
    problem = integrator_problem(dt, w_u)
    torch.manual_seed(0)
    actor = Actor(1, 1, [1.0], 5.0, hidden=(32, 32))
    optimizer = torch.optim.Adam(actor.parameters(), lr=3e-3)
    states = torch.tensor(np.stack([np.linspace(-1, 1, 64), np.full(64, 1.0)], 1), dtype=torch.float32)
    critic = QuadraticValue()
    q_start = float(actor_q_values(actor, critic, problem, states).mean().detach())
    for _ in range(400):
        loss = actor_q_values(actor, critic, problem, states).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    q_end = float(actor_q_values(actor, critic, problem, states).mean().detach())
    # Q(x, a) = w_u a² + (x + dt a)² is minimized by a* = −dt·x / (w_u + dt²).
    x = states[:, 0].numpy()
    a_star = -dt * x / (w_u + dt**2)
    q_star = float(np.mean(w_u * a_star**2 + (x + dt * a_star) ** 2))
    with torch.no_grad():
        a = actor(states)[:, 0].numpy()
    assert q_end < q_start
    assert q_end == pytest.approx(q_star, abs=2e-3)
    assert np.max(np.abs(a - a_star)) < 0.05


def test_actor_q_gradient_matches_finite_differences() -> None:
    problem = integrator_problem(0.3, 0.7)
    critic = QuadraticValue()

    class Fixed(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.a = torch.nn.Parameter(torch.tensor([[0.4], [-1.2]]))

        def forward(self, x_aug: torch.Tensor) -> torch.Tensor:
            return self.a

    actor = Fixed()
    states = torch.tensor([[0.5, 1.0], [-0.8, 2.0]])
    q = actor_q_values(actor, critic, problem, states)
    (grad,) = torch.autograd.grad(q.sum(), actor.a)
    x, a = states[:, 0].numpy().astype(float), actor.a.detach().numpy()[:, 0].astype(float)
    expected = 2 * 0.7 * a + 2 * (x + 0.3 * a) * 0.3
    assert np.allclose(grad.numpy()[:, 0], expected, atol=1e-5)


def test_actor_regularization_sums_l1_and_l2() -> None:
    actor = Actor(1, 1, [1.0], 1.0, hidden=(4,))
    params = torch.cat([p.detach().flatten() for p in actor.parameters()])
    expected = 0.1 * params.abs().sum() + 0.2 * (params**2).sum()
    assert float(actor_regularization(actor, 0.1, 0.2).detach()) == pytest.approx(float(expected), rel=1e-6)


def test_update_schedule_repeats_last_entry() -> None:
    schedule = [1000, 4000, 7000]
    assert [updates_for_iteration(schedule, i) for i in range(5)] == [1000, 4000, 7000, 7000, 7000]


def test_closed_form_regularization_gradient_equals_autograd() -> None:
    torch.manual_seed(1)
    actor = Actor(2, 1, [1.0, 1.0], 1.0, hidden=(8, 8))
    expected = torch.autograd.grad(actor_regularization(actor, 0.3, 0.05), list(actor.parameters()))
    parameters = list(actor.parameters())
    closed_form = regularized_gradients(parameters, [torch.zeros_like(p) for p in parameters], 0.3, 0.05)
    for got, grad in zip(closed_form, expected, strict=True):
        assert torch.allclose(got, grad, atol=1e-7)
