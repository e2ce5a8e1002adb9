"""Tests of replay records, critic targets, the critic loss and the soft update."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from cacto_cli.learning import targets
from cacto_cli.learning.networks import Critic
from cacto_cli.learning.targets import (
    critic_loss,
    critic_targets,
    logsym,
    soft_update,
    transition_records,
)

# H = 4, n = 2, first node at step 3 of a dt = 0.1 grid.
STATES = np.array([[1.0, -1.0], [2.0, -2.0], [3.0, -3.0], [4.0, -4.0], [5.0, -5.0]])
RUNNING = np.array([1.0, 2.0, 3.0, 4.0])
TERMINAL = 10.0
GRADS = np.arange(10.0).reshape(5, 2)
TIMES = [0.3, 0.4, 0.5, 0.6, 0.7]


def _records(td_steps: int, monte_carlo: bool = False) -> dict[str, np.ndarray]:
    return transition_records(
        STATES, RUNNING, TERMINAL, GRADS, t0_step=3, dt=0.1, td_steps=td_steps,
        monte_carlo=monte_carlo,
    )  # fmt: skip


def test_logsym_values() -> None:
    z = np.array([-math.e + 1, -1.0, 0.0, 1.0, 9.0])
    expected = np.array([-1.0, -math.log(2.0), 0.0, math.log(2.0), math.log(10.0)])
    np.testing.assert_allclose(logsym(z), expected, rtol=1e-12, atol=1e-15)
    out = logsym(torch.tensor(z))
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-12, atol=1e-15)


def test_records_one_step_lookahead() -> None:
    rec = _records(td_steps=1)
    # c_t = l_t + l_{t+1}, capped at H with l_H = 10.
    np.testing.assert_allclose(rec["cost_to_go"], [3.0, 5.0, 7.0, 14.0, 10.0])
    np.testing.assert_array_equal(rec["done"], [False, False, False, True, True])
    np.testing.assert_array_equal(rec["terminal"], [False, False, False, False, True])
    np.testing.assert_allclose(rec["state"][:, :2], STATES)
    np.testing.assert_allclose(rec["state"][:, 2], TIMES, rtol=1e-12)
    expected_next = np.array([[3.0, -3.0, 0.5], [4.0, -4.0, 0.6], [5.0, -5.0, 0.7], [0, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(rec["next_state"], expected_next, rtol=1e-12)
    np.testing.assert_array_equal(rec["value_gradient"], GRADS)


def test_records_two_step_lookahead() -> None:
    rec = _records(td_steps=2)
    np.testing.assert_allclose(rec["cost_to_go"], [6.0, 9.0, 17.0, 14.0, 10.0])
    np.testing.assert_array_equal(rec["done"], [False, False, True, True, True])
    expected_next = np.zeros((5, 3))
    expected_next[0] = [4.0, -4.0, 0.6]
    expected_next[1] = [5.0, -5.0, 0.7]
    np.testing.assert_allclose(rec["next_state"], expected_next, rtol=1e-12)


def test_records_zero_lookahead_bootstraps_next_node() -> None:
    rec = _records(td_steps=0)
    np.testing.assert_allclose(rec["cost_to_go"], [1.0, 2.0, 3.0, 4.0, 10.0])
    np.testing.assert_array_equal(rec["done"], [False, False, False, False, True])
    np.testing.assert_allclose(rec["next_state"][3], [5.0, -5.0, 0.7])


def test_records_monte_carlo() -> None:
    rec = _records(td_steps=1, monte_carlo=True)
    np.testing.assert_allclose(rec["cost_to_go"], [20.0, 19.0, 17.0, 14.0, 10.0])
    assert rec["done"].all()
    assert not rec["next_state"].any()
    np.testing.assert_array_equal(rec["terminal"], [False, False, False, False, True])


def test_records_shape_mismatch_is_refused() -> None:
    with pytest.raises(ValueError):
        transition_records(STATES, RUNNING[:3], TERMINAL, GRADS, 0, 0.1, 1)


def test_critic_targets() -> None:
    out = critic_targets(
        torch.tensor([1.0, 2.0, 3.0]), torch.tensor([10.0, float("nan"), 30.0]),
        torch.tensor([False, True, False]),
    )  # fmt: skip
    torch.testing.assert_close(out, torch.tensor([11.0, 2.0, 33.0]))


def _batch(seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return {
        "state": torch.rand(6, 3, generator=gen, dtype=torch.float64) * 2,
        "cost_to_go": torch.rand(6, generator=gen, dtype=torch.float64) * 5,
        "next_state": torch.rand(6, 3, generator=gen, dtype=torch.float64) * 2,
        "value_gradient": torch.randn(6, 2, generator=gen, dtype=torch.float64) * 10,
        "done": torch.tensor([False, True, False, False, True, False]),
    }


def _critics() -> tuple[Critic, Critic]:
    torch.manual_seed(0)
    critic = Critic(2, [2.0, 2.0], 2.0, kind="elu", hidden=(8, 8))
    target = Critic(2, [2.0, 2.0], 2.0, kind="elu", hidden=(8, 8))
    return critic, target


def test_critic_loss_without_sobolev_matches_hand_computation(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    critic, target = _critics()
    batch = _batch()

    def no_double_backward(*args: object, **kwargs: object) -> None:
        raise AssertionError("k_s = 0 must not compute the value gradient")

    monkeypatch.setattr(targets, "value_and_state_gradient", no_double_backward)
    weights = torch.tensor([1.0, 0.5, 2.0, 1.0, 0.25, 1.0])
    loss = critic_loss(critic, target, batch, k_s=0.0, weights=weights)

    with torch.no_grad():
        v = critic(batch["state"].float()).double()
        v_next = target(batch["next_state"].float()).double()
    not_done = (~batch["done"]).double()
    y = batch["cost_to_go"] + not_done * v_next
    expected = torch.mean(weights.double() * (y - v) ** 2)
    assert loss.gradient_loss.item() == 0.0
    assert loss.total.item() == pytest.approx(expected.item(), rel=1e-5)
    assert loss.value_loss.item() == pytest.approx(expected.item(), rel=1e-5)
    np.testing.assert_allclose(loss.td_errors.numpy(), (y - v).numpy(), rtol=1e-5, atol=1e-6)
    loss.total.backward()
    assert critic.output.weight.grad is not None
    # The target critic is a constant in the loss.
    assert target.output.weight.grad is None


def test_critic_loss_sobolev_term_matches_finite_differences() -> None:
    critic, target = _critics()
    critic64 = copy.deepcopy(critic).double()
    target64 = copy.deepcopy(target).double()
    batch = _batch(1)
    k_s = 3.0
    loss = critic_loss(critic64, target64, batch, k_s=k_s)

    eps = 1e-6
    fd = torch.empty(6, 2, dtype=torch.float64)
    with torch.no_grad():
        for j in range(2):
            step = torch.zeros(6, 3, dtype=torch.float64)
            step[:, j] = eps
            fd[:, j] = (critic64(batch["state"] + step) - critic64(batch["state"] - step)) / (2 * eps)
    vg = batch["value_gradient"].numpy()
    g = fd.numpy()
    expected = np.mean((np.sign(vg) * np.log1p(np.abs(vg)) - np.sign(g) * np.log1p(np.abs(g))) ** 2)
    assert loss.gradient_loss.item() == pytest.approx(expected, rel=1e-6)
    assert loss.total.item() == pytest.approx(loss.value_loss.item() + k_s * expected, rel=1e-6)
    loss.total.backward()
    assert critic64.linears[0].weight.grad is not None


def test_soft_update_formula() -> None:
    critic, target = _critics()
    tau = 0.1
    before = {k: v.clone() for k, v in target.state_dict().items()}
    source = {k: v.clone() for k, v in critic.state_dict().items()}
    soft_update(target, critic, tau)
    for name, _ in critic.named_parameters():
        expected = tau * source[name] + (1 - tau) * before[name]
        torch.testing.assert_close(target.state_dict()[name], expected, rtol=1e-6, atol=1e-7)
    # The source is untouched.
    for name, value in critic.state_dict().items():
        assert torch.equal(value, source[name])
    soft_update(target, critic, 1.0)
    for name, value in critic.state_dict().items():
        assert torch.equal(target.state_dict()[name], value)
