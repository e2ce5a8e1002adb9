"""Tests of the critic/actor networks, input normalization and value gradients."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
import torch

from cacto_cli.learning.networks import (
    CRITIC_KINDS,
    Actor,
    Critic,
    InputNormalization,
    actor_from_spec,
    critic_from_spec,
    value_and_state_gradient,
)

SCALE = [15.0, 15.0, 6.0, 6.0]
HORIZON = 200 * 0.05


def _inputs(batch: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    x = (torch.rand(batch, 4, generator=gen) * 2 - 1) * torch.tensor(SCALE)
    t = torch.rand(batch, 1, generator=gen) * HORIZON
    return torch.cat([x, t], dim=1)


def test_siren_initialization_ranges() -> None:
    torch.manual_seed(0)
    omega0 = 30.0
    critic = Critic(4, SCALE, HORIZON, kind="sine", omega0=omega0)
    first = critic.linears[0]
    bound_first = 1.0 / first.in_features
    assert first.in_features == 5
    for tensor in (first.weight, first.bias):
        assert tensor.abs().max().item() <= bound_first
    # The draw spans the range, so a narrower (wrong) init would be noticed too.
    assert first.weight.abs().max().item() > 0.8 * bound_first
    for layer in critic.linears[1:]:
        bound = math.sqrt(6.0 / layer.in_features) / omega0
        for tensor in (layer.weight, layer.bias):
            assert tensor.abs().max().item() <= bound
        assert layer.weight.abs().max().item() > 0.9 * bound


def test_sine_elu_uses_siren_only_in_first_half() -> None:
    torch.manual_seed(1)
    critic = Critic(4, SCALE, HORIZON, kind="sine-elu")
    assert critic.layer_kinds == ("sine", "sine", "elu", "elu")
    later = critic.linears[1]
    assert later.weight.abs().max().item() <= math.sqrt(6.0 / later.in_features) / 30.0


def test_normalization_maps_box_and_time_to_unit_interval() -> None:
    norm = InputNormalization(SCALE, HORIZON)
    scale = torch.tensor(SCALE)
    x_aug = torch.stack(
        [
            torch.cat([scale, torch.tensor([0.0])]),
            torch.cat([-scale, torch.tensor([HORIZON])]),
            torch.cat([0.5 * scale, torch.tensor([HORIZON / 2])]),
        ]
    )
    out = norm(x_aug)
    expected = torch.tensor(
        [
            [1.0, 1.0, 1.0, 1.0, -1.0],
            [-1.0, -1.0, -1.0, -1.0, 1.0],
            [0.5, 0.5, 0.5, 0.5, 0.0],
        ]
    )
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", CRITIC_KINDS)
def test_value_gradient_matches_central_differences(kind: str) -> None:
    torch.manual_seed(2)
    critic = copy.deepcopy(Critic(4, SCALE, HORIZON, kind=kind, hidden=(16, 16, 16, 16))).double()
    x_aug = _inputs(6).double()
    values, grad = value_and_state_gradient(critic, x_aug, create_graph=False)
    assert values.shape == (6,) and grad.shape == (6, 4)
    torch.testing.assert_close(values, critic(x_aug))
    eps = 1e-6
    fd = torch.empty(6, 4, dtype=torch.float64)
    with torch.no_grad():
        for j in range(4):
            step = torch.zeros_like(x_aug)
            step[:, j] = eps
            fd[:, j] = (critic(x_aug + step) - critic(x_aug - step)) / (2 * eps)
    torch.testing.assert_close(grad, fd, rtol=1e-5, atol=1e-8)


def test_value_gradient_graph_reaches_parameters() -> None:
    torch.manual_seed(3)
    critic = Critic(4, SCALE, HORIZON, hidden=(8, 8))
    _, grad = value_and_state_gradient(critic, _inputs(5), create_graph=True)
    grad.square().sum().backward()
    assert critic.linears[0].weight.grad is not None
    assert critic.linears[0].weight.grad.abs().sum().item() > 0


def _manual_critic(critic: Critic, x_aug: torch.Tensor) -> torch.Tensor:
    # Independent forward pass from the raw parameters and the documented activations.
    h = torch.cat([x_aug[:, :4] / torch.tensor(SCALE), 2 * x_aug[:, 4:] / HORIZON - 1], dim=1)
    for layer, layer_kind in zip(critic.linears, critic.layer_kinds, strict=True):
        z = h @ layer.weight.T + layer.bias
        if layer_kind == "sine":
            h = torch.sin(critic.omega0 * z)
        elif layer_kind == "elu":
            h = torch.where(z > 0, z, torch.exp(z) - 1)
        else:
            h = torch.where(z > 0, z, 0.01 * z)
    return (h @ critic.output.weight.T + critic.output.bias).squeeze(-1)


@pytest.mark.parametrize("kind", CRITIC_KINDS)
def test_all_kinds_run_and_match_manual_forward(kind: str) -> None:
    torch.manual_seed(4)
    critic = Critic(4, SCALE, HORIZON, kind=kind)
    assert all(p.dtype == torch.float32 for p in critic.parameters())
    x_aug = _inputs(7)
    values = critic(x_aug)
    assert values.shape == (7,)
    assert torch.all(torch.isfinite(values))
    with torch.no_grad():
        torch.testing.assert_close(values, _manual_critic(critic, x_aug), rtol=1e-5, atol=1e-5)
    expected_kind = {"sine": "sine", "elu": "elu", "relu": "relu"}.get(kind)
    if expected_kind is not None:
        assert set(critic.layer_kinds) == {expected_kind}


def test_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="tanh"):
        Critic(4, SCALE, HORIZON, kind="tanh")


@pytest.mark.parametrize("kind", CRITIC_KINDS)
def test_critic_spec_round_trip(kind: str) -> None:
    torch.manual_seed(5)
    critic = Critic(4, SCALE, HORIZON, kind=kind, hidden=(8, 16, 8), omega0=20.0)
    spec = json.loads(json.dumps(critic.spec()))
    rebuilt = critic_from_spec(spec)
    assert rebuilt.spec() == critic.spec()
    assert rebuilt.layer_kinds == critic.layer_kinds
    rebuilt.load_state_dict(critic.state_dict())
    x_aug = _inputs(9)
    assert torch.equal(rebuilt(x_aug), critic(x_aug))


def test_actor_forward_spec_round_trip() -> None:
    torch.manual_seed(6)
    actor = Actor(4, 2, SCALE, HORIZON, hidden=(32, 32))
    x_aug = _inputs(5)
    out = actor(x_aug)
    assert out.shape == (5, 2)
    h = torch.cat([x_aug[:, :4] / torch.tensor(SCALE), 2 * x_aug[:, 4:] / HORIZON - 1], dim=1)
    for layer in actor.linears:
        z = h @ layer.weight.T + layer.bias
        h = torch.where(z > 0, z, 0.01 * z)
    manual = h @ actor.output.weight.T + actor.output.bias
    torch.testing.assert_close(out, manual, rtol=1e-5, atol=1e-6)

    rebuilt = actor_from_spec(json.loads(json.dumps(actor.spec())))
    rebuilt.load_state_dict(actor.state_dict())
    assert torch.equal(rebuilt(x_aug), out)
    assert np.allclose(rebuilt.normalization.state_scale.numpy(), SCALE)


def test_bounded_actor_is_u_max_tanh_and_round_trips() -> None:
    from cacto_cli.learning.networks import Actor, actor_from_spec

    torch.manual_seed(0)
    actor = Actor(2, 2, [1.0, 1.0], 1.0, hidden=(8,), output_bound=[2.0, 0.5])
    with torch.no_grad():
        actor.output.weight.mul_(100.0)
    x = torch.rand(64, 3) * 2 - 1
    out = actor(x)
    h = actor.normalization(x)
    raw = actor.output(torch.nn.functional.leaky_relu(actor.linears[0](h), 0.01))
    assert torch.allclose(out, torch.tensor([2.0, 0.5]) * torch.tanh(raw))
    assert bool((out.abs() <= torch.tensor([2.0, 0.5])).all())
    rebuilt = actor_from_spec(actor.spec())
    rebuilt.load_state_dict(actor.state_dict())
    assert torch.equal(rebuilt(x), out)
