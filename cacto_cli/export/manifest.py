"""The JSON manifest written next to each exported file, and the metadata embedded in the file."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from cacto_cli import __version__
from cacto_cli.export.base import INPUT_NAME, OUTPUT_NAMES, RunInfo
from cacto_cli.learning.networks import Actor, Critic

MANIFEST_VERSION = 1
NORMALIZATION_FORMULA = "[x / state_scale, 2 t / horizon_time - 1]"
EMBEDDING_FORMULA = (
    "[x_i / state_scale_i for the other states, sin(x_a) for each angle state a, "
    "cos(x_a) for each angle state a, 2 t / horizon_time - 1]"
)


def manifest_path(model_path: Path) -> Path:
    """``critic.onnx`` → ``critic.onnx.json``."""
    return model_path.with_name(model_path.name + ".json")


def problem_fields(info: RunInfo) -> dict[str, Any]:
    """The system and cost a network was trained on, shared by the manifest and embedded metadata."""
    return {
        "system": info.system,
        "cost": info.cost,
        "state_names": list(info.state_names),
        "control_names": list(info.control_names),
        "dt": float(info.dt),
        "horizon": int(info.horizon),
    }


def embedded_metadata(info: RunInfo, what: str, fmt: str) -> dict[str, Any]:
    """Key/value pairs for formats with a metadata store (ONNX metadata_props, torch extra files)."""
    return {
        "producer": f"cacto {__version__}",
        "format": fmt,
        "network": what,
        **problem_fields(info),
        "horizon_time": float(info.horizon_time),
        "config_hash": info.config_hash,
        "checkpoint_updates": int(info.updates),
        "input": INPUT_NAME,
        "output": OUTPUT_NAMES[what],
    }


def io_shapes(network: Actor | Critic, what: str, batched: bool) -> tuple[list[int | str], list[int | str]]:
    """Input and output shapes of one call; ``"batch"`` marks the dynamic batch axis."""
    n1 = network.n_state + 1
    m = network.n_control if isinstance(network, Actor) else 1
    if batched:
        return ["batch", n1], (["batch"] if what == "critic" else ["batch", m])
    return [n1, 1], [m, 1]


def normalization_fields(network: Actor | Critic, info: RunInfo) -> dict[str, Any]:
    """How the file maps the raw x̃ to the first layer's input (it does so itself)."""
    normalization = network.normalization
    angles = normalization.angle_indices
    return {
        "formula": EMBEDDING_FORMULA if angles else NORMALIZATION_FORMULA,
        "state_scale": [float(v) for v in normalization.state_scale.tolist()],
        "horizon_time": float(normalization.horizon_time.item()),
        "angle_states": [info.state_names[i] for i in angles],
        "features": normalization.feature_names(info.state_names),
    }


def build_manifest(
    *,
    fmt: str,
    what: str,
    file: Path,
    network: Actor | Critic,
    info: RunInfo,
    batched: bool,
    verification: dict[str, Any],
    details: dict[str, Any],
) -> dict[str, Any]:
    """Everything needed to use ``file`` without cacto: shapes, names, normalization, provenance."""
    input_shape, output_shape = io_shapes(network, what, batched)
    spec = network.spec()
    outputs = list(info.control_names) if what == "actor" else ["value"]
    return {
        "manifest_version": MANIFEST_VERSION,
        "producer": f"cacto {__version__}",
        "format": fmt,
        "what": what,
        "file": file.name,
        "input": {
            "name": INPUT_NAME,
            "shape": input_shape,
            "dtype": "float32" if batched else "float64",
            "components": [*info.state_names, "t"],
        },
        "output": {
            "name": OUTPUT_NAMES[what],
            "shape": output_shape,
            "dtype": "float32" if batched else "float64",
            "components": outputs,
        },
        **problem_fields(info),
        "normalization": normalization_fields(network, info),
        "network": spec,
        "checkpoint": {"path": str(info.checkpoint), "updates": int(info.updates), "network": what},
        "config_hash": info.config_hash,
        "verification": verification,
        "details": details,
    }


def write_manifest(path: Path, manifest: dict[str, Any]) -> None:
    """Write the manifest as indented JSON, atomically."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(tmp, path)
