"""Tests of checkpoints and the HDF5 storage helpers (atomic writes, optimizers, RNG states)."""

from __future__ import annotations

import hashlib
import json
import random
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from cacto_cli.errors import UserInputError
from cacto_cli.learning.checkpoint import (
    checkpoint_path,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.storage import (
    atomic_h5_write,
    capture_rng_states,
    config_hash,
    read_rng_states,
    restore_rng_states,
    write_rng_states,
)

SCALE = [15.0, 6.0]
HORIZON = 10.0


class Setup:
    """A small actor/critic pair with Adam optimizers that have taken a few steps."""

    def __init__(self, seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.actor = Actor(2, 1, SCALE, HORIZON, hidden=(16, 16))
        self.critic = Critic(2, SCALE, HORIZON, hidden=(8, 8, 16, 16))
        self.target = Critic(2, SCALE, HORIZON, hidden=(8, 8, 16, 16))
        self.target.load_state_dict(self.critic.state_dict())
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-3)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=5e-4)
        for step in range(3):
            self.step(_batch(step))

    def step(self, x: torch.Tensor) -> None:
        step(self.actor, self.critic, self.actor_opt, self.critic_opt, x)


def _batch(seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(100 + seed)
    return torch.rand(32, 3, generator=gen) * torch.tensor([30.0, 12.0, HORIZON]) - torch.tensor(
        [15.0, 6.0, 0.0]
    )


def step(
    actor: Actor,
    critic: Critic,
    actor_opt: torch.optim.Optimizer,
    critic_opt: torch.optim.Optimizer,
    x: torch.Tensor,
) -> None:
    critic_opt.zero_grad()
    critic(x).square().mean().backward()
    critic_opt.step()
    actor_opt.zero_grad()
    actor(x).square().mean().backward()
    actor_opt.step()


def _save(path: Path, setup: Setup, **overrides: object) -> None:
    kwargs: dict[str, object] = {
        "actor": setup.actor,
        "critic": setup.critic,
        "target_critic": setup.target,
        "actor_optimizer": setup.actor_opt,
        "critic_optimizer": setup.critic_opt,
        "rng_states": capture_rng_states(np.random.default_rng(5)),
        "counters": {"updates": 3, "to_episodes": 40, "iteration": 1},
        "config_hash": "abc123",
        "metadata": {"system": "double_integrator", "seed": 7},
    }
    kwargs.update(overrides)
    save_checkpoint(path, **kwargs)  # type: ignore[arg-type]


def test_round_trip_resumes_bit_identically(tmp_path: Path) -> None:
    setup = Setup()
    path = checkpoint_path(tmp_path, 3)
    _save(path, setup)
    ckpt = load_checkpoint(path)

    assert ckpt.counters == {"updates": 3, "to_episodes": 40, "iteration": 1}
    assert ckpt.config_hash == "abc123"
    assert ckpt.metadata == {"system": "double_integrator", "seed": 7}
    assert ckpt.critic.spec() == setup.critic.spec()
    assert ckpt.actor.spec() == setup.actor.spec()
    for original, loaded in (
        (setup.actor, ckpt.actor),
        (setup.critic, ckpt.critic),
        (setup.target, ckpt.target_critic),
    ):
        for (name_a, a), (name_b, b) in zip(
            original.state_dict().items(), loaded.state_dict().items(), strict=True
        ):
            assert name_a == name_b and torch.equal(a, b)

    actor_opt = torch.optim.Adam(ckpt.actor.parameters(), lr=0.1)  # lr restored from the file
    critic_opt = torch.optim.Adam(ckpt.critic.parameters(), lr=0.1)
    ckpt.restore_optimizers(actor_opt, critic_opt)
    assert actor_opt.param_groups[0]["lr"] == 1e-3
    assert actor_opt.param_groups[0]["betas"] == (0.9, 0.999)

    for k in range(2):
        x = _batch(10 + k)
        setup.step(x)
        step(ckpt.actor, ckpt.critic, actor_opt, critic_opt, x)
    for original, loaded in ((setup.actor, ckpt.actor), (setup.critic, ckpt.critic)):
        for a, b in zip(original.parameters(), loaded.parameters(), strict=True):
            assert torch.equal(a, b)
    # Without the restored moments the same step differs, so the check above can fail.
    unrestored = load_checkpoint(path)
    plain_actor = torch.optim.Adam(unrestored.actor.parameters(), lr=1e-3)
    plain_critic = torch.optim.Adam(unrestored.critic.parameters(), lr=5e-4)
    reference = load_checkpoint(path)
    ref_actor = torch.optim.Adam(reference.actor.parameters(), lr=1e-3)
    ref_critic = torch.optim.Adam(reference.critic.parameters(), lr=5e-4)
    reference.restore_optimizers(ref_actor, ref_critic)
    x = _batch(10)
    step(unrestored.actor, unrestored.critic, plain_actor, plain_critic, x)
    step(reference.actor, reference.critic, ref_actor, ref_critic, x)
    assert not torch.equal(unrestored.critic.output.weight, reference.critic.output.weight)


def _draw(np_rng: np.random.Generator) -> tuple[object, ...]:
    return (
        random.random(),
        random.gauss(0.0, 1.0),
        float(np.random.rand()),
        float(np.random.randn()),
        np_rng.random(3).tolist(),
        int(np_rng.integers(0, 2**62)),
        torch.rand(3).tolist(),
    )


def test_rng_states_round_trip(tmp_path: Path) -> None:
    random.seed(1)
    np.random.seed(2)
    torch.manual_seed(3)
    np_rng = np.random.default_rng(4)
    random.gauss(0.0, 1.0)  # leaves a cached Gaussian in Python's state
    np.random.randn()
    states = capture_rng_states(np_rng)
    path = tmp_path / "rng.h5"
    with atomic_h5_write(path) as handle:
        write_rng_states(handle.create_group("rng"), states)
    expected = _draw(np_rng)

    with h5py.File(path, "r") as handle:
        loaded = read_rng_states(handle["rng"])
    with h5py.File(path, "r") as handle:
        generator_json = json.loads(handle["rng"].attrs["generator"])
    # The 128-bit PCG64 words are stored as decimal strings, not JSON numbers.
    assert isinstance(generator_json["state"]["state"]["__int__"], str)
    other = np.random.default_rng(999)
    restore_rng_states(loaded, other)
    assert _draw(other) == expected


def test_rng_states_in_checkpoint(tmp_path: Path) -> None:
    setup = Setup()
    np_rng = np.random.default_rng(11)
    np_rng.random(5)
    states = capture_rng_states(np_rng)
    _save(tmp_path / "c.h5", setup, rng_states=states)
    expected = _draw(np_rng)
    ckpt = load_checkpoint(tmp_path / "c.h5")
    fresh = np.random.default_rng(0)
    restore_rng_states(ckpt.rng_states, fresh)
    assert _draw(fresh) == expected


def test_atomic_write_keeps_previous_file(tmp_path: Path) -> None:
    setup = Setup()
    path = checkpoint_path(tmp_path, 3)
    _save(path, setup)
    original = path.read_bytes()

    with pytest.raises(RuntimeError, match="killed"), atomic_h5_write(path) as handle:
        handle.create_dataset("partial", data=np.zeros(10))
        raise RuntimeError("killed mid-write")
    # A writer that fails inside save_checkpoint (metadata JSON cannot hold an object).
    with pytest.raises(TypeError):
        _save(path, Setup(seed=1), metadata={"bad": object()})

    assert path.read_bytes() == original
    assert load_checkpoint(path).counters["updates"] == 3
    assert sorted(p.name for p in path.parent.iterdir()) == ["0000003.h5"]


def test_corrupt_or_missing_checkpoint_is_user_error(tmp_path: Path) -> None:
    path = checkpoint_path(tmp_path, 5)
    with pytest.raises(UserInputError, match="not found"):
        load_checkpoint(path)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"\x00garbage" * 50)
    with pytest.raises(UserInputError, match=re.escape(str(path))) as info:
        load_checkpoint(path)
    assert "\n" not in str(info.value)

    _save(path, Setup())
    with h5py.File(path, "a") as handle:
        del handle["critic/output.weight"]
    with pytest.raises(UserInputError, match=re.escape(str(path))):
        load_checkpoint(path)

    _save(path, Setup())
    with h5py.File(path, "a") as handle:
        handle["actor"].attrs["spec"] = "{not json"
    with pytest.raises(UserInputError, match="checkpoint"):
        load_checkpoint(path)


def test_list_checkpoints_sorted(tmp_path: Path) -> None:
    assert list_checkpoints(tmp_path) == []
    assert latest_checkpoint(tmp_path) is None
    for updates in (200, 5, 12000):
        path = checkpoint_path(tmp_path, updates)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
    (tmp_path / "checkpoints" / ".0000300.h5.abc.tmp").write_bytes(b"")
    (tmp_path / "checkpoints" / "notes.txt").write_bytes(b"")
    found = list_checkpoints(tmp_path)
    assert [u for u, _ in found] == [5, 200, 12000]
    assert found[0][1].name == "0000005.h5"
    assert latest_checkpoint(tmp_path) == tmp_path / "checkpoints" / "0012000.h5"


def test_config_hash_is_sha256_of_canonical_json() -> None:
    config = {"b": [1, 2.5], "a": {"y": True, "x": None}}
    reordered = {"a": {"x": None, "y": True}, "b": [1, 2.5]}
    canonical = '{"a":{"x":null,"y":true},"b":[1,2.5]}'
    assert config_hash(config) == hashlib.sha256(canonical.encode()).hexdigest()
    assert config_hash(reordered) == config_hash(config)
    assert config_hash({**config, "b": [1, 2.6]}) != config_hash(config)
