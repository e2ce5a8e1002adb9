"""TorchScript (``torch.jit.save`` of a traced module) and ``torch.export`` (``.pt2``) exports.

Both files load with plain torch (``torch.jit.load`` / ``torch.export.load``), without cacto, and
carry the export metadata as the extra file ``cacto.json``.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cacto_cli.export.base import ExportFormat, ExportRequest

EXTRA_FILE = "cacto.json"


def _metadata_json(request: ExportRequest) -> str:
    return json.dumps(request.metadata, sort_keys=True)


def write_torchscript(request: ExportRequest) -> dict[str, Any]:
    """Trace the network on the example batch and save it with ``torch.jit.save``."""
    network = request.network.eval()
    with warnings.catch_warnings():
        # The shape check in forward() is constant for traced inputs; TorchScript's deprecation
        # notice is not news to someone who asked for TorchScript.
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(network, (request.example,))
        torch.jit.save(traced, str(request.path), _extra_files={EXTRA_FILE: _metadata_json(request)})
    return {"torch_version": torch.__version__, "method": "torch.jit.trace"}


def evaluate_torchscript(path: Path, x_aug: np.ndarray) -> np.ndarray:
    """Run a saved TorchScript module on a float32 batch."""
    module = torch.jit.load(str(path))
    with torch.no_grad():
        return module(torch.as_tensor(x_aug, dtype=torch.float32)).numpy()


def write_pt2(request: ExportRequest) -> dict[str, Any]:
    """``torch.export.export`` with a dynamic batch dimension, saved with ``torch.export.save``."""
    network = request.network.eval()
    batch = torch.export.Dim("batch", min=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.export.export(network, (request.example,), dynamic_shapes=({0: batch},))
        torch.export.save(program, str(request.path), extra_files={EXTRA_FILE: _metadata_json(request)})
    return {"torch_version": torch.__version__, "method": "torch.export.export"}


def evaluate_pt2(path: Path, x_aug: np.ndarray) -> np.ndarray:
    """Run a saved ExportedProgram on a float32 batch."""
    module = torch.export.load(str(path)).module()
    with torch.no_grad():
        return module(torch.as_tensor(x_aug, dtype=torch.float32)).numpy()


TORCHSCRIPT = ExportFormat(
    name="torchscript",
    suffix=".torchscript.pt",
    write=write_torchscript,
    evaluate=evaluate_torchscript,
    batched=True,
)
PT2 = ExportFormat(name="pt2", suffix=".pt2", write=write_pt2, evaluate=evaluate_pt2, batched=True)
