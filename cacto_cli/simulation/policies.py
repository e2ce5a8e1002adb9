"""A policy as closed-loop simulation calls it: u = π(x, t) for a batch, from a checkpoint's actor or
from an exported ONNX file (with the configuration it was trained on)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cacto_cli.config import LoadedConfig
from cacto_cli.errors import InvalidArgument, UserInputError
from cacto_cli.learning.networks import Actor

#: states (B, n) and times (B,) -> controls (B, m)
Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]


def torch_policy(actor: Actor) -> Policy:
    """The actor of a checkpoint (eval mode, float32 as in training)."""
    actor.eval()

    def act(states: np.ndarray, times: np.ndarray) -> np.ndarray:
        x_aug = np.concatenate([states, np.asarray(times, dtype=float)[:, None]], axis=1)
        with torch.no_grad():
            return actor(torch.as_tensor(x_aug, dtype=torch.float32)).double().numpy()

    return act


def _manifest(onnx: Path) -> dict:
    path = onnx.with_name(onnx.name + ".json")
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UserInputError(f"{path}: not a JSON manifest ({exc.msg})") from None
    return manifest if isinstance(manifest, dict) else {}


def onnx_policy(onnx: Path, loaded: LoadedConfig) -> tuple[Policy, list[str]]:
    """The actor of an exported ONNX file, checked against the configuration's system (its manifest's
    state and control names, time step and horizon); also notes on what could not be checked."""
    if not onnx.is_file():
        raise InvalidArgument("onnx", f"{onnx}: file not found")
    try:
        import onnxruntime
    except ImportError:
        raise UserInputError(
            "simulating an ONNX file needs onnxruntime: pip install 'cacto[export]'"
        ) from None
    try:
        session = onnxruntime.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for unreadable files
        raise InvalidArgument("onnx", f"{onnx}: not a readable ONNX model ({exc})") from None
    system = loaded.system
    (model_input,) = session.get_inputs()
    outputs = session.get_outputs()
    width = model_input.shape[-1]
    if width != system.n + 1 or len(outputs) != 1 or outputs[0].shape[-1] != system.m:
        raise InvalidArgument(
            "onnx",
            f"{onnx}: maps {width} inputs to {outputs[0].shape[-1]} outputs, but {loaded.path}'s system "
            f"{system.name!r} needs an actor of {system.n + 1} inputs (x, t) and {system.m} outputs",
        )
    notes = []
    manifest = _manifest(onnx)
    if not manifest:
        notes.append(f"{onnx}: no manifest next to it; only the input and output sizes were checked")
    else:
        if manifest.get("what") not in (None, "actor"):
            raise InvalidArgument("onnx", f"{onnx}: a {manifest['what']}, not an actor")
        expected = {
            "state_names": list(system.state_names),
            "control_names": list(system.control_names),
            "dt": float(system.dt),
            "horizon": int(system.horizon),
        }
        for key, value in expected.items():
            if key in manifest and manifest[key] != value:
                raise InvalidArgument(
                    "onnx",
                    f"{onnx}: trained with {key} {manifest[key]}, but {loaded.path} gives {value}",
                )
        from cacto_cli.run_dir import run_config_hash

        if manifest.get("config_hash") not in (None, run_config_hash(loaded.settings.to_dict())):
            notes.append(f"{onnx}: trained with another configuration than {loaded.path} (its hash differs)")
    batched = model_input.shape[0] != width  # [batch, n+1] rather than [n+1, 1]
    name = model_input.name

    def act(states: np.ndarray, times: np.ndarray) -> np.ndarray:
        x_aug = np.concatenate([states, np.asarray(times, dtype=float)[:, None]], axis=1)
        if batched:
            (out,) = session.run(None, {name: x_aug.astype(np.float32)})
            return np.asarray(out, dtype=float).reshape(len(states), system.m)
        rows = [session.run(None, {name: row.reshape(-1, 1)})[0] for row in x_aug]
        return np.asarray(rows, dtype=float).reshape(len(states), system.m)

    return act, notes
