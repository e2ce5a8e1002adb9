"""Angle states enter the networks as (sin θ, cos θ): periodicity, gradients, checkpoints, the switch.

The Dubins car (state x, y, θ, v, a) declares θ as an angle. Rollouts that loop carry θ far outside
the sampling range [−π, π], so the value and the policy must be 2π-periodic in θ.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.nn import functional

from cacto_cli.config import load_config, read_yaml, resolve_config
from cacto_cli.contract_checks import validate_system
from cacto_cli.contracts import PluginContractError
from cacto_cli.learning.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from cacto_cli.learning.loop import TrainingLoop
from cacto_cli.learning.networks import (
    CRITIC_KINDS,
    LEAKY_SLOPE,
    Actor,
    Critic,
    InputNormalization,
    actor_from_spec,
    critic_from_spec,
    value_and_state_gradient,
)
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import RunDir
from cacto_cli.storage import capture_rng_states, read_json_attr

DUBINS = Path(__file__).resolve().parents[1] / "plugins" / "dubins.yaml"
SCALE = [15.0, 15.0, math.pi, 10.0, 3.0]  # the car's sampling half-widths
HORIZON = 500 * 0.05
THETA = 2
EPS32 = float(torch.finfo(torch.float32).eps)
SHIFTS = range(-20, 21)  # θ + 2πk reaches ±41π ≈ ±129 rad, the range measured in a real buffer


def car_states(count: int = 256, seed: int = 0, theta_turns: float = 0.0) -> np.ndarray:
    """Raw x̃ (float64) in the car's sampling box; θ drawn in ±(π + 2π·theta_turns)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(count, 5)) * np.asarray(SCALE)
    x[:, THETA] = rng.uniform(-1.0, 1.0, size=count) * math.pi * (1.0 + 2.0 * theta_turns)
    t = rng.uniform(0.0, HORIZON, size=(count, 1))
    return np.concatenate([x, t], axis=1)


def trained_like_critic(kind: str, angles: tuple[int, ...] = (THETA,)) -> Critic:
    """A critic with values O(100) and slopes O(100) in θ, as a trained car critic has."""
    torch.manual_seed(0)
    critic = Critic(5, SCALE, HORIZON, kind=kind, omega0=10.0, angle_indices=angles)
    with torch.no_grad():
        critic.output.weight.mul_(300.0)
    return critic


def trained_like_actor(bounded: bool, angles: tuple[int, ...] = (THETA,)) -> Actor:
    torch.manual_seed(1)
    actor = Actor(5, 2, SCALE, HORIZON, output_bound=[2.0, 1.0] if bounded else None, angle_indices=angles)
    with torch.no_grad():
        actor.output.weight.mul_(30.0)
    return actor


def theta_slopes(network: Critic | Actor, x_aug: torch.Tensor) -> torch.Tensor:
    """|∂output/∂θ| per sample and output, shape (B, outputs), by autograd in the network's dtype."""
    inputs = x_aug.clone().requires_grad_(True)
    outputs = network(inputs).reshape(x_aug.shape[0], -1)
    columns = []
    for j in range(outputs.shape[1]):
        (grad,) = torch.autograd.grad(outputs[:, j].sum(), inputs, retain_graph=True)
        columns.append(grad[:, THETA].abs())
    return torch.stack(columns, dim=1).detach().double()


def assert_periodic_in_float32(network: Critic | Actor) -> None:
    """network(θ + 2πk) = network(θ) for |k| ≤ 20, up to float32 round-off.

    θ + 2πk is not representable in float32: the network sees θ' whose offset from θ differs from
    2πk by d (|d| ≤ half an ulp of 129 ≈ 7.6e-6, measured exactly in float64). An exactly periodic
    network then moves by |slope|·|d| to first order (factor 2 for the slope's change over d), plus
    the float32 evaluation error of the forward pass itself, a few ε·max|output| (16 ε allowed).
    """
    base64 = car_states()
    base = torch.from_numpy(base64).float()
    with torch.no_grad():
        reference = network(base).reshape(base.shape[0], -1).double()
    slopes = theta_slopes(network, base)
    noise = 16.0 * EPS32 * float(reference.abs().max())
    for k in SHIFTS:
        shifted64 = base64.copy()
        shifted64[:, THETA] += 2.0 * math.pi * k
        shifted = torch.from_numpy(shifted64).float()
        offset = (shifted[:, THETA].double() - base[:, THETA].double()) - 2.0 * math.pi * k
        with torch.no_grad():
            values = network(shifted).reshape(base.shape[0], -1).double()
        tolerance = 2.0 * slopes * offset.abs().unsqueeze(1) + noise
        excess = (values - reference).abs() - tolerance
        assert float(excess.max()) <= 0.0, f"k={k}: off by {float(excess.max())} beyond the round-off"


@pytest.mark.parametrize("kind", CRITIC_KINDS)
def test_critic_is_periodic_in_the_angle(kind: str) -> None:
    assert_periodic_in_float32(trained_like_critic(kind))


@pytest.mark.parametrize("bounded", [False, True], ids=["linear", "tanh"])
def test_actor_is_periodic_in_the_angle(bounded: bool) -> None:
    assert_periodic_in_float32(trained_like_actor(bounded))


def test_raw_input_is_not_periodic() -> None:
    # The check above can fail: without the embedding one turn moves V by O(max |V|).
    critic = trained_like_critic("sine", angles=())
    base = torch.from_numpy(car_states()).float()
    shifted = base.clone()
    shifted[:, THETA] += 2.0 * math.pi
    with torch.no_grad():
        change = (critic(shifted) - critic(base)).abs().max()
        size = critic(base).abs().max()
    assert change > 0.1 * size


def test_features_are_scaled_states_then_sines_then_cosines_then_time() -> None:
    norm = InputNormalization(SCALE, HORIZON, angle_indices=[THETA])
    assert norm.n_features == 7
    assert norm.feature_names(["x", "y", "theta", "v", "a"]) == [
        "x/scale", "y/scale", "v/scale", "a/scale", "sin(theta)", "cos(theta)", "t",
    ]  # fmt: skip
    states = car_states(16, theta_turns=10.0)
    expected = np.column_stack(
        [
            states[:, [0, 1, 3, 4]] / np.asarray(SCALE)[[0, 1, 3, 4]],
            np.sin(states[:, THETA]),
            np.cos(states[:, THETA]),
            2.0 * states[:, 5] / HORIZON - 1.0,
        ]
    )
    got = norm.double()(torch.from_numpy(states)).numpy()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_angle_indices_are_checked() -> None:
    with pytest.raises(ValueError, match=r"0\.\.4"):
        InputNormalization(SCALE, HORIZON, angle_indices=[5])
    with pytest.raises(ValueError, match="repeat"):
        InputNormalization(SCALE, HORIZON, angle_indices=[2, 2])


@pytest.mark.parametrize("kind", CRITIC_KINDS)
def test_value_gradient_through_the_embedding_matches_central_differences(kind: str) -> None:
    # ∂V/∂θ reaches the raw θ through the chain rule of sin and cos, also far outside [−π, π].
    torch.manual_seed(2)
    critic = copy.deepcopy(Critic(5, SCALE, HORIZON, kind=kind, hidden=(16, 16, 16, 16), angle_indices=[2]))
    critic = critic.double()
    x_aug = torch.from_numpy(car_states(8, seed=3, theta_turns=20.0))
    assert float(x_aug[:, THETA].abs().max()) > 20 * math.pi
    values, grad = value_and_state_gradient(critic, x_aug, create_graph=False)
    assert grad.shape == (8, 5)
    torch.testing.assert_close(values, critic(x_aug))
    eps = 1e-6
    fd = torch.empty(8, 5, dtype=torch.float64)
    with torch.no_grad():
        for j in range(5):
            step = torch.zeros_like(x_aug)
            step[:, j] = eps
            fd[:, j] = (critic(x_aug + step) - critic(x_aug - step)) / (2 * eps)
    torch.testing.assert_close(grad, fd, rtol=1e-5, atol=1e-8)
    assert float(grad[:, THETA].abs().min()) > 0  # θ does reach the value


def test_sobolev_graph_reaches_the_first_layer_through_the_embedding() -> None:
    torch.manual_seed(3)
    critic = Critic(5, SCALE, HORIZON, hidden=(8, 8), angle_indices=[THETA])
    _, grad = value_and_state_gradient(critic, torch.from_numpy(car_states(5)).float(), create_graph=True)
    grad[:, THETA].square().sum().backward()
    first = critic.linears[0].weight.grad
    assert first is not None and first.shape == (8, 7)
    assert float(first[:, 4:6].abs().sum()) > 0  # the sin θ and cos θ columns get gradient


def test_spec_round_trip_keeps_the_embedding() -> None:
    critic = Critic(5, SCALE, HORIZON, kind="elu", hidden=(8, 8), angle_indices=[THETA])
    actor = Actor(5, 2, SCALE, HORIZON, hidden=(8,), angle_indices=[THETA])
    assert critic.spec()["angle_indices"] == [THETA] and actor.spec()["angle_indices"] == [THETA]
    assert critic_from_spec(critic.spec()).normalization.angle_indices == (THETA,)
    assert actor_from_spec(actor.spec()).linears[0].in_features == 7
    assert "angle_indices" not in Critic(5, SCALE, HORIZON, hidden=(8,)).spec()


# --- networks.embed_angles -----------------------------------------------------------------------


def car_trainer(tmp_path: Path, embed: bool) -> TrainingLoop:
    overrides = [
        f"networks.embed_angles={str(embed).lower()}",
        "networks.critic_hidden=[16, 16]",
        "networks.actor_hidden=[16, 16]",
    ]
    loaded = load_config(DUBINS, overrides)
    return TrainingLoop(RunDir.create(tmp_path, loaded.settings, loaded), Reporter(quiet=True), seed=4)


def test_embed_angles_defaults_to_true() -> None:
    assert resolve_config(read_yaml(DUBINS), "x")["networks"]["embed_angles"] is True


def test_embed_angles_builds_networks_with_sin_cos_inputs(tmp_path: Path) -> None:
    trainer = car_trainer(tmp_path, embed=True)
    for network in (trainer.state.critic, trainer.state.target_critic, trainer.state.actor):
        assert network.normalization.angle_indices == (THETA,)
        assert network.linears[0].in_features == 5 + 1 + 1


def _raw_input_forward(network: Critic | Actor, x_aug: torch.Tensor) -> torch.Tensor:
    # The network as it was before angle states: [x / scale, 2 t / T - 1] into the first layer.
    h = torch.cat([x_aug[:, :5] / torch.tensor(SCALE), 2.0 * x_aug[:, 5:] / HORIZON - 1.0], dim=1)
    kinds = network.layer_kinds if isinstance(network, Critic) else ("relu",) * len(network.linears)
    for layer, kind in zip(network.linears, kinds, strict=True):
        z = functional.linear(h, layer.weight, layer.bias)
        if kind == "sine":
            h = torch.sin(network.omega0 * z)
        elif kind == "elu":
            h = functional.elu(z)
        else:
            h = functional.leaky_relu(z, LEAKY_SLOPE)
    out = functional.linear(h, network.output.weight, network.output.bias)
    return out.squeeze(-1) if isinstance(network, Critic) else out


def test_embed_angles_false_is_the_raw_normalized_input_exactly(tmp_path: Path) -> None:
    trainer = car_trainer(tmp_path, embed=False)
    x_aug = torch.from_numpy(car_states(64, theta_turns=20.0)).float()
    for network in (trainer.state.critic, trainer.state.actor):
        assert network.normalization.angle_indices == ()
        assert network.linears[0].in_features == 6
        assert "angle_indices" not in network.spec()
        with torch.no_grad():
            assert torch.equal(network(x_aug), _raw_input_forward(network, x_aug))


# --- checkpoints ---------------------------------------------------------------------------------


def write_checkpoint(path: Path, actor: Actor, critic: Critic) -> None:
    save_checkpoint(
        path,
        actor=actor,
        critic=critic,
        target_critic=critic,
        actor_optimizer=torch.optim.Adam(actor.parameters()),
        critic_optimizer=torch.optim.Adam(critic.parameters()),
        rng_states=capture_rng_states(np.random.default_rng(0)),
        counters={"updates": 10},
        config_hash="0" * 64,
        metadata={"system": "dubins"},
    )


def test_checkpoint_round_trip_keeps_the_embedding(tmp_path: Path) -> None:
    critic, actor = trained_like_critic("sine"), trained_like_actor(bounded=True)
    path = checkpoint_path(tmp_path, 10)
    write_checkpoint(path, actor, critic)
    loaded = load_checkpoint(path)
    x_aug = torch.from_numpy(car_states(64, theta_turns=20.0)).float()
    for before, after in ((critic, loaded.critic), (critic, loaded.target_critic), (actor, loaded.actor)):
        assert after.normalization.angle_indices == (THETA,)
        with torch.no_grad():
            assert torch.equal(after(x_aug), before(x_aug))


OLD_SPEC_KEYS = {
    "actor": {"network", "hidden", "n_state", "n_control", "state_scale", "horizon_time", "output_bound"},
    "critic": {"network", "kind", "hidden", "omega0", "n_state", "state_scale", "horizon_time"},
}


def test_checkpoint_written_before_angle_states_loads_without_embedding(tmp_path: Path) -> None:
    critic, actor = trained_like_critic("elu", angles=()), trained_like_actor(bounded=False, angles=())
    path = checkpoint_path(tmp_path, 10)
    write_checkpoint(path, actor, critic)
    with h5py.File(path) as handle:
        # The file is what the code before angle states wrote: the spec keys of then and the
        # normalization's two buffers (the index tensors are never stored).
        for name, kind in (("actor", "actor"), ("critic", "critic"), ("target_critic", "critic")):
            assert set(read_json_attr(handle[name], "spec")) == OLD_SPEC_KEYS[kind]
            assert sorted(k for k in handle[name] if k.startswith("normalization")) == [
                "normalization.horizon_time",
                "normalization.state_scale",
            ]
    loaded = load_checkpoint(path)
    x_aug = torch.from_numpy(car_states(64, theta_turns=20.0)).float()
    for network in (loaded.actor, loaded.critic, loaded.target_critic):
        assert network.normalization.angle_indices == () and network.linears[0].in_features == 6
        with torch.no_grad():
            assert torch.equal(network(x_aug), _raw_input_forward(network, x_aug))


# --- the contract --------------------------------------------------------------------------------


def car_system():
    return load_config(DUBINS).system


def test_dubins_declares_its_heading() -> None:
    system = car_system()
    assert system.angle_states == ("theta",) and system.angle_indices == (THETA,)


@pytest.mark.parametrize(
    ("angles", "message"),
    [
        (("phi",), "angle_states names unknown state 'phi' (states: x, y, theta, v, a)"),
        (("theta", "theta"), "angle_states names a state twice"),
        ("theta", "angle_states must be a tuple of state names"),
    ],
)
def test_contract_refuses_bad_angle_states(angles: object, message: str) -> None:
    with pytest.raises(PluginContractError) as info:
        validate_system(dataclasses.replace(car_system(), angle_states=angles))
    assert message in str(info.value)
