"""HDF5 storage helpers: atomic writes, tensors, optimizer and RNG states, config hashes.

Everything is stored as HDF5 datasets and JSON attributes, so loading a file never executes code.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import random
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from cacto_cli.errors import UserInputError
from cacto_cli.files import crash_point, fsync_dir, temporary_file

__all__ = [
    "atomic_h5_write",
    "capture_rng_states",
    "config_hash",
    "corrupt_file_error",
    "file_digest",
    "load_optimizer_state",
    "read_dataset",
    "read_h5",
    "read_json_attr",
    "read_optimizer_state",
    "read_rng_states",
    "read_tensor_dict",
    "restore_rng_states",
    "write_dataset",
    "write_json_attr",
    "write_optimizer_state",
    "write_rng_states",
    "write_tensor_dict",
]

# Errors that reading a damaged or foreign HDF5 file can raise; they become one-line UserInputErrors.
_READ_ERRORS = (OSError, KeyError, ValueError, TypeError, IndexError, RuntimeError, AttributeError)


@contextlib.contextmanager
def atomic_h5_write(path: str | os.PathLike[str]) -> Iterator[h5py.File]:
    """Yield an HDF5 file that replaces ``path`` only once the block has finished without error.

    The data goes to a temporary file in the same directory (so ``os.replace`` is atomic), is
    fsynced, then renamed over ``path``. On an exception the temporary file is removed and any
    previous file at ``path`` is left untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = temporary_file(target)  # the umask's mode, not mkstemp's 0600
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with h5py.File(tmp, "w") as handle:
            yield handle
        crash_point(f"write {target.name}")
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(target.parent)


def corrupt_file_error(path: str | os.PathLike[str], what: str, detail: object) -> UserInputError:
    """Build the one-line error for a file that exists but cannot be read as ``what``."""
    # KeyError's str() wraps the message in quotes; the bare message reads better.
    raw = detail.args[0] if isinstance(detail, KeyError) and detail.args else detail
    text = " ".join(str(raw).split()) or type(detail).__name__
    return UserInputError(f"{path}: not a valid {what} file ({text})")


@contextlib.contextmanager
def read_h5(path: str | os.PathLike[str], what: str) -> Iterator[h5py.File]:
    """Open ``path`` for reading; a missing file or any read failure inside the block becomes a
    one-line :class:`UserInputError` naming the file and ``what`` it should have been."""
    file_path = Path(path)
    if not file_path.is_file():
        raise UserInputError(f"{file_path}: {what} file not found")
    try:
        handle = h5py.File(file_path, "r")
    except _READ_ERRORS as exc:
        raise corrupt_file_error(file_path, what, exc) from exc
    try:
        with handle:
            yield handle
    except UserInputError:
        raise
    except _READ_ERRORS as exc:
        raise corrupt_file_error(file_path, what, exc) from exc


def write_json_attr(obj: h5py.Group | h5py.Dataset, name: str, value: Any) -> None:
    """Store ``value`` as a JSON string attribute."""
    obj.attrs[name] = json.dumps(value, sort_keys=True, allow_nan=True)


def read_json_attr(obj: h5py.Group | h5py.Dataset, name: str) -> Any:
    """Read a JSON string attribute written by :func:`write_json_attr`."""
    raw = obj.attrs[name]
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8")
    if not isinstance(raw, str):
        raise TypeError(f"attribute {name!r} of {obj.name} is not a JSON string")
    return json.loads(raw)


# The attribute that holds a dataset's SHA-256: HDF5 itself has no checksums, so a flipped byte in
# the weights or the buffer would otherwise load silently.
CHECKSUM_ATTR = "sha256"
# Refuse datasets larger than this when reading (a crafted file may declare any shape).
MAX_DATASET_BYTES = 2**34


def _data_digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def write_dataset(group: h5py.Group, name: str, data: Any) -> h5py.Dataset:
    """A dataset holding ``data``, with the SHA-256 of its bytes as an attribute."""
    array = np.asarray(data)
    dataset = group.create_dataset(name, data=array)
    dataset.attrs[CHECKSUM_ATTR] = _data_digest(array)
    return dataset


def read_dataset(group: h5py.Group, name: str) -> np.ndarray:
    """A dataset's array, after checking it is plain: contiguous or chunked storage inside the file
    (no external files, no virtual sources), no filters (a crafted filter pipeline can expand a few
    bytes into gigabytes), a bounded size, and the SHA-256 attribute where it was written."""
    dataset = group[name]
    if not isinstance(dataset, h5py.Dataset):
        raise TypeError(f"{group.name}/{name} is not a dataset")
    where = dataset.name
    if dataset.external or dataset.is_virtual:
        raise ValueError(f"dataset {where} refers to data outside the file")
    if dataset.id.get_create_plist().get_nfilters() > 0:
        raise ValueError(f"dataset {where} is filtered (compressed); cacto writes plain datasets")
    if dataset.size * dataset.dtype.itemsize > MAX_DATASET_BYTES:
        raise ValueError(f"dataset {where} declares {dataset.shape}, larger than any cacto writes")
    array = np.array(dataset[()], copy=True)
    expected = dataset.attrs.get(CHECKSUM_ATTR)
    if expected is not None:
        if isinstance(expected, bytes):
            expected = expected.decode()
        if _data_digest(array) != expected:
            raise ValueError(f"dataset {where} is damaged (its SHA-256 does not match)")
    return array


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_tensor_dict(group: h5py.Group, state_dict: Mapping[str, torch.Tensor]) -> None:
    """Write every tensor as a dataset named by its key; the key order goes into ``keys``."""
    keys = list(state_dict)
    for key in keys:
        if "/" in key or key in ("", ".", ".."):
            raise ValueError(f"tensor name {key!r} cannot be an HDF5 dataset name")
        tensor = state_dict[key]
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"{key!r} is not a tensor")
        write_dataset(group, key, tensor.detach().cpu().numpy())
    write_json_attr(group, "keys", keys)


def read_tensor_dict(group: h5py.Group) -> dict[str, torch.Tensor]:
    """Read tensors written by :func:`write_tensor_dict`, in their original order."""
    keys = read_json_attr(group, "keys")
    if not isinstance(keys, list):
        raise TypeError(f"{group.name}: 'keys' attribute is not a list")
    out: dict[str, torch.Tensor] = {}
    for key in keys:
        out[str(key)] = torch.from_numpy(read_dataset(group, str(key)))
    return out


def write_optimizer_state(group: h5py.Group, optimizer: torch.optim.Optimizer) -> None:
    """Write an optimizer's ``state_dict``: per-parameter tensors as datasets, hyperparameters as
    a JSON attribute (floats survive JSON exactly, so a resumed optimizer steps bit-identically)."""
    state_dict = optimizer.state_dict()
    write_json_attr(group, "param_groups", state_dict["param_groups"])
    write_json_attr(group, "optimizer", type(optimizer).__name__)
    state_group = group.create_group("state")
    param_ids = []
    for param_id, param_state in state_dict["state"].items():
        param_ids.append(int(param_id))
        sub = state_group.create_group(str(param_id))
        scalars: dict[str, Any] = {}
        tensors: dict[str, torch.Tensor] = {}
        for name, value in param_state.items():
            if isinstance(value, torch.Tensor):
                tensors[name] = value
            else:
                scalars[name] = value
        write_tensor_dict(sub, tensors)
        write_json_attr(sub, "scalars", scalars)
    write_json_attr(state_group, "param_ids", param_ids)


def read_optimizer_state(group: h5py.Group) -> dict[str, Any]:
    """Read an optimizer ``state_dict`` written by :func:`write_optimizer_state`."""
    param_groups = read_json_attr(group, "param_groups")
    if not isinstance(param_groups, list):
        raise TypeError(f"{group.name}: 'param_groups' is not a list")
    for param_group in param_groups:
        for key, value in param_group.items():
            # JSON turned tuples (e.g. Adam's betas) into lists; "params" is a list in torch too.
            if key != "params" and isinstance(value, list):
                param_group[key] = tuple(value)
    state_group = group["state"]
    state: dict[int, dict[str, Any]] = {}
    for param_id in read_json_attr(state_group, "param_ids"):
        sub = state_group[str(int(param_id))]
        entry: dict[str, Any] = dict(read_tensor_dict(sub))
        entry.update(read_json_attr(sub, "scalars"))
        state[int(param_id)] = entry
    return {"state": state, "param_groups": param_groups}


def load_optimizer_state(group: h5py.Group, optimizer: torch.optim.Optimizer) -> None:
    """Load the state written by :func:`write_optimizer_state` into ``optimizer``."""
    optimizer.load_state_dict(read_optimizer_state(group))


def capture_rng_states(np_rng: np.random.Generator) -> dict[str, Any]:
    """Capture Python ``random``, NumPy's legacy global RNG, ``np_rng`` and torch's CPU RNG."""
    return {
        "python": random.getstate(),
        "numpy_global": np.random.get_state(legacy=True),
        "generator": np_rng.bit_generator.state,
        "torch": torch.get_rng_state(),
    }


def _encode(value: Any) -> Any:
    # Tags keep ints and arrays exact: 128-bit PCG64 words would not survive JSON readers that
    # parse numbers as doubles.
    if isinstance(value, bool) or value is None or isinstance(value, (float, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return {"__int__": str(int(value))}
    if isinstance(value, np.ndarray):
        flat = value.ravel()
        items = [str(int(v)) for v in flat] if value.dtype.kind in "iu" else flat.tolist()
        return {"__ndarray__": items, "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, dict):
        return {str(k): _encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_encode(v) for v in value]
    raise TypeError(f"cannot store RNG state component of type {type(value).__name__}")


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if "__int__" in value:
            return int(value["__int__"])
        if "__ndarray__" in value:
            dtype = np.dtype(value["dtype"])
            flat = value["__ndarray__"]
            data = [int(v) for v in flat] if dtype.kind in "iu" else flat
            return np.array(data, dtype=dtype).reshape(value["shape"])
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value


def write_rng_states(group: h5py.Group, states: Mapping[str, Any]) -> None:
    """Write states from :func:`capture_rng_states` (arrays as datasets, the rest as JSON)."""
    version, internal, gauss_next = states["python"]
    write_json_attr(group, "python", {"version": version, "gauss_next": gauss_next})
    write_dataset(group, "python_internal", np.asarray(internal, dtype=np.uint64))

    name, keys, pos, has_gauss, cached_gaussian = states["numpy_global"]
    write_json_attr(
        group,
        "numpy_global",
        {
            "name": name,
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached_gaussian),
        },
    )
    write_dataset(group, "numpy_global_keys", np.asarray(keys, dtype=np.uint32))

    write_json_attr(group, "generator", _encode(states["generator"]))
    torch_state = states["torch"]
    write_dataset(group, "torch_cpu", torch_state.cpu().numpy().astype(np.uint8))


def read_rng_states(group: h5py.Group) -> dict[str, Any]:
    """Read states written by :func:`write_rng_states`, in the form :func:`capture_rng_states`
    returns them."""
    py = read_json_attr(group, "python")
    internal = tuple(int(v) for v in read_dataset(group, "python_internal").ravel())
    gauss_next = py["gauss_next"]
    npg = read_json_attr(group, "numpy_global")
    keys = np.array(read_dataset(group, "numpy_global_keys"), dtype=np.uint32)
    torch_state = torch.from_numpy(np.array(read_dataset(group, "torch_cpu"), dtype=np.uint8))
    # Sizes of this Python, NumPy and torch: a state of another size is refused here, on load,
    # rather than when it is put back.
    legacy = np.random.get_state(legacy=True)  # ("MT19937", keys, pos, has_gauss, cached)
    sizes = {
        "python_internal": (len(internal), len(random.getstate()[1])),
        "numpy_global_keys": (keys.size, len(legacy[1]) if isinstance(legacy, tuple) else keys.size),
        "torch_cpu": (torch_state.numel(), torch.get_rng_state().numel()),
    }
    for name, (found, expected) in sizes.items():
        if found != expected:
            raise ValueError(f"RNG state {name} has {found} entries, expected {expected}")
    return {
        "python": (int(py["version"]), internal, None if gauss_next is None else float(gauss_next)),
        "numpy_global": (
            str(npg["name"]),
            keys,
            int(npg["pos"]),
            int(npg["has_gauss"]),
            float(npg["cached"]),
        ),
        "generator": _decode(read_json_attr(group, "generator")),
        "torch": torch_state,
    }


def restore_rng_states(states: Mapping[str, Any], np_rng: np.random.Generator) -> None:
    """Put every RNG back into a captured state; ``np_rng`` must use the same bit generator."""
    version, internal, gauss_next = states["python"]
    random.setstate((version, tuple(internal), gauss_next))
    np.random.set_state(states["numpy_global"])
    np_rng.bit_generator.state = states["generator"]
    torch.set_rng_state(states["torch"])


def config_hash(config: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of ``config``: sorted keys, compact separators."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
