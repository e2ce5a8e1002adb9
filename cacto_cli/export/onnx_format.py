"""ONNX export through ``torch.onnx`` with a dynamic batch axis and the run's metadata properties.

The ``torch.export``-based exporter (needs ``onnxscript``) is used when it is installed; otherwise the
older TorchScript-based exporter, which torch still ships. onnxruntime evaluates the written file.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cacto_cli.errors import UserInputError
from cacto_cli.export.base import ExportFormat, ExportRequest

OPSET = 18
INSTALL_HINT = "pip install 'cacto[export]'"


def _require(module: str, purpose: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise UserInputError(f"{purpose} needs the Python package {module}: {INSTALL_HINT}")


def preferred_exporter() -> str:
    """``dynamo`` when onnxscript is importable, else ``torchscript`` (the legacy exporter)."""
    return "dynamo" if importlib.util.find_spec("onnxscript") is not None else "torchscript"


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the exporters' warnings and log lines (e.g. about torchvision being absent)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _export_dynamo(request: ExportRequest) -> Any:
    batch = torch.export.Dim("batch", min=1)
    program = torch.onnx.export(
        request.network,
        (request.example,),
        dynamo=True,
        opset_version=OPSET,
        input_names=[request.input_name],
        output_names=[request.output_name],
        dynamic_shapes=({0: batch},),
        external_data=False,
        verbose=False,
    )
    if program is None:  # torch returns None only for the legacy exporter
        raise RuntimeError("torch.onnx.export(dynamo=True) returned no program")
    return program.model_proto


def _export_legacy(request: ExportRequest) -> Any:
    import onnx

    buffer = io.BytesIO()
    torch.onnx.export(
        request.network,
        (request.example,),
        buffer,  # type: ignore[arg-type]  # a file object works; the annotation names paths only
        dynamo=False,
        opset_version=OPSET,
        input_names=[request.input_name],
        output_names=[request.output_name],
        dynamic_axes={request.input_name: {0: "batch"}, request.output_name: {0: "batch"}},
    )
    return onnx.load_from_string(buffer.getvalue())


def write(request: ExportRequest, exporter: str | None = None) -> dict[str, Any]:
    """Export, add ``request.metadata`` as metadata_props (non-strings as JSON), check, save one file."""
    _require("onnx", "ONNX export")
    _require("onnxruntime", "Checking an ONNX export")
    import onnx

    exporter = exporter or preferred_exporter()
    request.network.eval()
    with _quiet():
        model = (_export_dynamo if exporter == "dynamo" else _export_legacy)(request)
    del model.metadata_props[:]
    for key, value in request.metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value if isinstance(value, str) else json.dumps(value)
    onnx.checker.check_model(model)
    onnx.save_model(model, str(request.path))
    opset = max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
    return {"opset": int(opset), "exporter": exporter, "onnx_version": onnx.__version__}


def evaluate(path: Path, x_aug: np.ndarray) -> np.ndarray:
    """Run the model with onnxruntime (CPU) on a float32 batch."""
    _require("onnxruntime", "Checking an ONNX export")
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {session.get_inputs()[0].name: np.asarray(x_aug, dtype=np.float32)}
    return np.asarray(session.run(None, feed)[0])


FORMAT = ExportFormat(name="onnx", suffix=".onnx", write=write, evaluate=evaluate, batched=True)
