"""Replay records from TO solutions, critic targets and the (Sobolev) critic loss (SPEC §5)."""

from __future__ import annotations

from typing import NamedTuple, overload

import numpy as np
import torch
from torch import nn

from cacto_cli.learning.networks import Critic, value_and_state_gradient

__all__ = [
    "RECORD_FIELDS",
    "CriticLoss",
    "critic_loss",
    "critic_targets",
    "logsym",
    "soft_update",
    "transition_records",
]

RECORD_FIELDS = ("state", "cost_to_go", "next_state", "value_gradient", "done", "terminal")


@overload
def logsym(z: torch.Tensor) -> torch.Tensor: ...
@overload
def logsym(z: np.ndarray) -> np.ndarray: ...
def logsym(z: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
    """sign(z)·log(1 + |z|): compresses the range of value gradients for the Sobolev term."""
    if isinstance(z, torch.Tensor):
        return torch.sign(z) * torch.log1p(torch.abs(z))
    z = np.asarray(z)
    return np.sign(z) * np.log1p(np.abs(z))


def transition_records(
    states: np.ndarray,
    running_costs: np.ndarray,
    terminal_cost: float,
    value_gradients: np.ndarray,
    t0_step: int,
    dt: float,
    td_steps: int,
    monte_carlo: bool = False,
) -> dict[str, np.ndarray]:
    """One replay record per node t = 0..H of a TO solution.

    ``states`` (H+1, n), ``running_costs`` (H,), ``value_gradients`` (H+1, n); the first node
    sits at time ``t0_step * dt``. Partial cost-to-go c_t = Σ_{k=t}^{min(t+L, H)} l_k with
    l_H = ``terminal_cost`` and L = ``td_steps``; the bootstrap state is x̃_{t+L+1} when t+L < H,
    otherwise the record is ``done`` (zeros stored). ``monte_carlo`` uses the full cost-to-go.
    """
    x = np.asarray(states, dtype=np.float64)
    costs = np.asarray(running_costs, dtype=np.float64)
    grads = np.asarray(value_gradients, dtype=np.float64)
    if x.ndim != 2 or costs.ndim != 1 or x.shape[0] != costs.shape[0] + 1:
        raise ValueError(f"states must be (H+1, n) and running_costs (H,), got {x.shape} and {costs.shape}")
    if grads.shape != x.shape:
        raise ValueError(f"value_gradients must have shape {x.shape}, got {grads.shape}")
    if td_steps < 0:
        raise ValueError("td_steps must be >= 0")
    if t0_step < 0:
        raise ValueError("t0_step must be >= 0")
    horizon = costs.shape[0]
    node = np.arange(horizon + 1)

    per_node = np.append(costs, float(terminal_cost))
    # to_go[k] = Σ_{j>=k} l_j with to_go[H+1] = 0; windows are differences of it.
    to_go = np.zeros(horizon + 2)
    to_go[:-1] = np.cumsum(per_node[::-1])[::-1]

    times = (t0_step + node).astype(np.float64) * dt
    x_aug = np.concatenate([x, times[:, None]], axis=1)

    if monte_carlo:
        cost_to_go = to_go[:-1].copy()
        done = np.ones(horizon + 1, dtype=bool)
    else:
        last = np.minimum(node + td_steps, horizon)
        cost_to_go = to_go[node] - to_go[last + 1]
        done = node + td_steps >= horizon
    next_state = np.zeros_like(x_aug)
    bootstrap = ~done
    next_state[bootstrap] = x_aug[node[bootstrap] + td_steps + 1]

    return {
        "state": x_aug,
        "cost_to_go": cost_to_go,
        "next_state": next_state,
        "value_gradient": grads.copy(),
        "done": done,
        "terminal": node == horizon,
    }


def critic_targets(cost_to_go: torch.Tensor, next_values: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """V̄ = c + (1 - done)·V_target(x̃_next); done entries ignore ``next_values`` entirely."""
    return cost_to_go + torch.where(done.bool(), torch.zeros_like(next_values), next_values)


class CriticLoss(NamedTuple):
    """Critic loss terms; ``total = value_loss + k_s * gradient_loss``."""

    total: torch.Tensor
    value_loss: torch.Tensor
    gradient_loss: torch.Tensor
    td_errors: torch.Tensor


def critic_loss(
    critic: Critic,
    target_critic: Critic,
    batch: dict[str, torch.Tensor],
    k_s: float,
    weights: torch.Tensor | None = None,
) -> CriticLoss:
    """Value loss mean(w·(V̄ - V)²) plus ``k_s`` times the Sobolev term
    mean((logsym(V_x) - logsym(∇_x V))²); with ``k_s == 0`` no double backward is built."""
    dtype = next(critic.parameters()).dtype
    state = batch["state"].to(dtype)
    with torch.no_grad():
        next_values = target_critic(batch["next_state"].to(dtype))
        target = critic_targets(batch["cost_to_go"].to(dtype), next_values, batch["done"])
    if k_s != 0.0:
        values, state_grad = value_and_state_gradient(critic, state, create_graph=True)
        diff = logsym(batch["value_gradient"].to(dtype)) - logsym(state_grad)
        gradient_loss = torch.mean(diff * diff)
    else:
        values = critic(state)
        gradient_loss = torch.zeros((), dtype=dtype)
    td = target - values
    squared = td * td
    value_loss = torch.mean(squared if weights is None else weights.to(dtype) * squared)
    total = value_loss + k_s * gradient_loss if k_s != 0.0 else value_loss
    return CriticLoss(total, value_loss, gradient_loss, td.detach())


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """θ' ← τθ + (1 - τ)θ' for every parameter, in place; buffers are copied."""
    if not 0.0 <= tau <= 1.0:
        raise ValueError("tau must be in [0, 1]")
    with torch.no_grad():
        for target_param, source_param in zip(target.parameters(), source.parameters(), strict=True):
            target_param.mul_(1.0 - tau).add_(source_param, alpha=tau)
        for target_buffer, source_buffer in zip(target.buffers(), source.buffers(), strict=True):
            target_buffer.copy_(source_buffer)
