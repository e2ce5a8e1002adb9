"""Tests of the ring replay buffer: wrap-around, sampling, priorities and HDF5 round trips."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from cacto_cli.errors import UserInputError
from cacto_cli.learning.replay_buffer import ReplayBuffer

N_STATE = 2


def _records(ids: list[int] | np.ndarray) -> dict[str, np.ndarray]:
    # Every field encodes the record id so slots can be traced back to what was added.
    values = np.asarray(ids, dtype=np.float64)
    count = values.shape[0]
    return {
        "state": np.repeat(values[:, None], N_STATE + 1, axis=1),
        "cost_to_go": values.copy(),
        "next_state": np.repeat(-values[:, None], N_STATE + 1, axis=1),
        "value_gradient": np.repeat(10 * values[:, None], N_STATE, axis=1),
        "done": values.astype(int) % 2 == 0,
        "terminal": np.arange(count) == count - 1,
    }


def test_wrap_around_overwrites_oldest() -> None:
    buf = ReplayBuffer(capacity=5, n_state=N_STATE)
    buf.add(_records([0, 1, 2]))
    assert (buf.size, buf.position, buf.total_added) == (3, 3, 3)
    buf.add(_records([3, 4, 5, 6]))
    assert (buf.size, buf.position, buf.total_added) == (5, 2, 7)
    np.testing.assert_array_equal(buf.data["cost_to_go"], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.data["state"][:, 0], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.data["value_gradient"][:, 1], [50, 60, 20, 30, 40])
    np.testing.assert_array_equal(buf.data["done"], [False, True, True, False, True])


def test_single_add_larger_than_capacity() -> None:
    buf = ReplayBuffer(capacity=5, n_state=N_STATE)
    buf.add(_records([100]))
    buf.add(_records(list(range(12))))
    # 13 records in all; as if added one by one: slot s holds the last id written there.
    assert (buf.size, buf.position, buf.total_added) == (5, 3, 13)
    np.testing.assert_array_equal(buf.data["cost_to_go"], [9, 10, 11, 7, 8])


def test_add_rejects_wrong_shapes() -> None:
    buf = ReplayBuffer(capacity=5, n_state=N_STATE)
    recs = _records([1, 2])
    recs["value_gradient"] = np.zeros((2, N_STATE + 1))
    with pytest.raises(ValueError, match="value_gradient"):
        buf.add(recs)
    assert buf.size == 0


def test_uniform_sampling_uses_only_filled_slots() -> None:
    buf = ReplayBuffer(capacity=10, n_state=N_STATE)
    buf.add(_records([7, 8, 9]))
    rng = np.random.default_rng(0)
    batch, indices, weights = buf.sample(500, rng)
    assert indices.min() >= 0 and indices.max() <= 2
    assert set(indices.tolist()) == {0, 1, 2}
    np.testing.assert_array_equal(batch["cost_to_go"], 7 + indices)
    np.testing.assert_array_equal(batch["next_state"][:, 1], -(7 + indices))
    np.testing.assert_array_equal(weights, np.ones(500))
    with pytest.raises(ValueError):
        ReplayBuffer(capacity=3, n_state=N_STATE).sample(1, rng)


def test_prioritized_probabilities_and_weights() -> None:
    alpha, beta, eps = 0.6, 0.4, 1e-6
    buf = ReplayBuffer(4, N_STATE, prioritized=True, alpha=alpha, beta=beta, epsilon=eps)
    buf.add(_records([0, 1, 2, 3]))
    td = np.array([0.0, -1.0, 2.0, 3.0])
    buf.update_priorities(np.arange(4), td)
    p = np.abs(td) + eps
    expected = p**alpha / np.sum(p**alpha)
    np.testing.assert_allclose(buf.probabilities(), expected, rtol=1e-12)

    draws = 200_000
    rng = np.random.default_rng(123)
    _, indices, weights = buf.sample(draws, rng)
    freq = np.bincount(indices, minlength=4) / draws
    sigma = np.sqrt(expected * (1 - expected) / draws)
    assert np.all(np.abs(freq - expected) < 5 * sigma)

    all_weights = (4 * expected) ** -beta
    np.testing.assert_allclose(weights, all_weights[indices] / all_weights.max(), rtol=1e-12)
    assert weights.max() <= 1.0
    # The normalizer is the largest weight over the whole buffer, not over the batch.
    _, small_idx, small_w = buf.sample(20, np.random.default_rng(5))
    assert 0 not in small_idx
    np.testing.assert_allclose(small_w, all_weights[small_idx] / all_weights[0], rtol=1e-12)


def test_new_records_get_max_priority() -> None:
    buf = ReplayBuffer(4, N_STATE, prioritized=True)
    buf.add(_records([0, 1]))
    np.testing.assert_array_equal(buf.priorities[:2], [1.0, 1.0])
    buf.update_priorities(np.array([0, 1]), np.array([5.0, 0.5]))
    buf.add(_records([2]))
    assert buf.priorities[2] == pytest.approx(5.0 + 1e-6)
    with pytest.raises(ValueError):
        buf.update_priorities(np.array([3]), np.array([1.0]))  # slot 3 is not filled yet


def _assert_same(a: ReplayBuffer, b: ReplayBuffer) -> None:
    for key in ("capacity", "n_state", "size", "position", "total_added", "prioritized"):
        assert getattr(a, key) == getattr(b, key), key
    for key in ("alpha", "beta", "epsilon", "max_priority"):
        assert getattr(a, key) == getattr(b, key), key
    for name in a.data:
        assert a.data[name].dtype == b.data[name].dtype
        np.testing.assert_array_equal(a.data[name][: a.size], b.data[name][: b.size])
    np.testing.assert_array_equal(a.priorities[: a.size], b.priorities[: b.size])


@pytest.mark.parametrize("prioritized", [False, True])
def test_hdf5_round_trip(tmp_path: Path, prioritized: bool) -> None:
    buf = ReplayBuffer(5, N_STATE, prioritized=prioritized, alpha=0.7, beta=0.5)
    buf.add(_records([0, 1, 2]))
    buf.add(_records([3, 4, 5, 6]))
    if prioritized:
        buf.update_priorities(np.array([0, 3]), np.array([0.25, -4.0]))
    path = tmp_path / "buffer.h5"
    buf.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["buffer.h5"]
    loaded = ReplayBuffer.load(path)
    _assert_same(buf, loaded)

    with h5py.File(path, "r") as handle:
        assert handle["state"].attrs["units"]
        assert handle["state"].attrs["shape"] == "(size, n_state + 1)"

    # Identical behaviour afterwards: same samples, next record lands in the same slot.
    out_a = buf.sample(16, np.random.default_rng(9))
    out_b = loaded.sample(16, np.random.default_rng(9))
    np.testing.assert_array_equal(out_a[1], out_b[1])
    np.testing.assert_array_equal(out_a[2], out_b[2])
    buf.add(_records([42]))
    loaded.add(_records([42]))
    _assert_same(buf, loaded)
    assert loaded.data["cost_to_go"][2] == 42


def test_partial_buffer_round_trip(tmp_path: Path) -> None:
    buf = ReplayBuffer(100, N_STATE)
    buf.add(_records([1, 2]))
    buf.save(tmp_path / "buffer.h5")
    loaded = ReplayBuffer.load(tmp_path / "buffer.h5")
    _assert_same(buf, loaded)
    assert loaded.data["state"].shape == (100, N_STATE + 1)


def test_corrupt_or_missing_file_is_user_error(tmp_path: Path) -> None:
    bad = tmp_path / "buffer.h5"
    bad.write_bytes(b"definitely not hdf5" * 10)
    with pytest.raises(UserInputError, match=re.escape(str(bad))) as info:
        ReplayBuffer.load(bad)
    assert "\n" not in str(info.value)

    with pytest.raises(UserInputError, match="not found"):
        ReplayBuffer.load(tmp_path / "missing.h5")

    # Valid HDF5 with a dataset removed.
    good = ReplayBuffer(5, N_STATE)
    good.add(_records([1, 2]))
    good.save(bad)
    with h5py.File(bad, "a") as handle:
        del handle["cost_to_go"]
    with pytest.raises(UserInputError, match="cost_to_go"):
        ReplayBuffer.load(bad)

    # Truncated file (a crash of a non-atomic writer).
    good.save(bad)
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserInputError, match=re.escape(str(bad))):
        ReplayBuffer.load(bad)
