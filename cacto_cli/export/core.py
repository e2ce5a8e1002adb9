"""``export_run``: pick a checkpoint of a run, write its networks in one format, verify, add manifests."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cacto_cli.errors import CactoError, InternalFailure, InvalidArgument, UserInputError
from cacto_cli.export import casadi_format, onnx_format
from cacto_cli.export.base import ExportFormat, ExportRequest, RunInfo
from cacto_cli.export.manifest import build_manifest, embedded_metadata, manifest_path, write_manifest
from cacto_cli.export.torch_formats import PT2, TORCHSCRIPT
from cacto_cli.files import ensure_dir
from cacto_cli.learning.checkpoint import Checkpoint
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.plugins import suggest
from cacto_cli.run_dir import RunDir

__all__ = ["FORMATS", "WHAT", "export_run", "verification_states"]

FORMATS: dict[str, ExportFormat] = {
    f.name: f for f in (onnx_format.FORMAT, TORCHSCRIPT, PT2, casadi_format.FORMAT)
}
WHAT = {"actor": ("actor",), "critic": ("critic",), "both": ("actor", "critic")}
VERIFY_SAMPLES = 1000
VERIFY_SEED = 0
TRACE_BATCH = 8


def _choice(value: str, table: dict[str, Any], argument: str) -> str:
    if value not in table:
        message = f"unknown value {value!r}{suggest(value, table)}; choose one of {', '.join(table)}"
        raise InvalidArgument(argument, message)
    return value


def verification_states(
    low: np.ndarray,
    high: np.ndarray,
    horizon_time: float,
    count: int = VERIFY_SAMPLES,
    seed: int = VERIFY_SEED,
) -> np.ndarray:
    """``count`` raw states x̃ = [x, t], x uniform in [low, high], t uniform in [0, horizon_time]."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(np.asarray(low, dtype=float), np.asarray(high, dtype=float), size=(count, len(low)))
    t = rng.uniform(0.0, horizon_time, size=(count, 1))
    return np.concatenate([x, t], axis=1).astype(np.float32)


def _run_info(run: RunDir, path: Path, checkpoint: Checkpoint) -> RunInfo:
    system = run.loaded.system
    meta = checkpoint.metadata
    return RunInfo(
        system=str(meta.get("system", system.name)),
        cost=str(meta.get("cost", "")),
        state_names=tuple(meta.get("state_names", system.state_names)),
        control_names=tuple(meta.get("control_names", system.control_names)),
        dt=float(meta.get("dt", system.dt)),
        horizon=int(meta.get("horizon", system.horizon)),
        config_hash=checkpoint.config_hash,
        checkpoint=path,
        updates=int(checkpoint.counters.get("updates", int(path.stem))),
        sampling_low=tuple(float(v) for v in system.sampling_low),
        sampling_high=tuple(float(v) for v in system.sampling_high),
    )


def _write_file(fmt: ExportFormat, request: ExportRequest) -> dict[str, Any]:
    """Write through a temporary name so a failed export leaves no half-written file."""
    final = request.path
    tmp = final.with_name(f"{final.name.split('.')[0]}.partial{fmt.suffix}")
    partial = ExportRequest(request.network, request.what, request.example, tmp, request.metadata)
    try:
        details = fmt.write(partial)
        os.replace(tmp, final)
    except CactoError:
        tmp.unlink(missing_ok=True)
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserInputError(f"{final}: cannot write ({exc.strerror or exc})") from exc
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        raise InternalFailure(f"{final}: {fmt.name} export of the {request.what} failed: {exc}") from exc
    return details


def _export_network(
    fmt: ExportFormat, what: str, network: Actor | Critic, info: RunInfo, states: np.ndarray, out: Path
) -> tuple[Path, Path, float]:
    path = out / f"{what}{fmt.suffix}"
    with torch.no_grad():
        reference = network.eval()(torch.from_numpy(states)).numpy()
    example = torch.from_numpy(states[:TRACE_BATCH].copy())
    request = ExportRequest(network, what, example, path, embedded_metadata(info, what, fmt.name))
    details = _write_file(fmt, request)
    try:
        produced = np.asarray(fmt.evaluate(path, states), dtype=np.float64).reshape(reference.shape)
    except CactoError:
        raise
    except Exception as exc:
        raise InternalFailure(f"{path}: written, but running it back failed: {exc}") from exc
    deviation = float(np.max(np.abs(produced - reference.astype(np.float64))))
    verification = {
        "reference": "the PyTorch network of the checkpoint (float32)",
        "samples": int(states.shape[0]),
        "seed": VERIFY_SEED,
        "state_low": list(info.sampling_low),
        "state_high": list(info.sampling_high),
        "time_range": [0.0, info.horizon_time],
        "max_abs_deviation": deviation,
    }
    manifest = build_manifest(
        fmt=fmt.name,
        what=what,
        file=path,
        network=network,
        info=info,
        batched=fmt.batched,
        verification=verification,
        details=details,
    )
    target = manifest_path(path)
    try:
        write_manifest(target, manifest)
    except OSError as exc:
        raise UserInputError(f"{target}: cannot write ({exc.strerror or exc})") from exc
    return path, target, deviation


def export_run(
    run_dir: RunDir | str | os.PathLike[str],
    checkpoint: int | str | None = "latest",
    fmt: str = "onnx",
    what: str = "both",
    out: str | os.PathLike[str] | None = None,
    report: Callable[[str], None] | None = None,
) -> list[Path]:
    """Export the actor and/or critic of a checkpoint; returns the written files and manifests.

    The default ``out`` is ``RUN_DIR/export/<checkpoint stem>/`` (e.g. ``export/0000100``); files are
    ``actor<suffix>`` / ``critic<suffix>`` with a manifest ``<file>.json`` each. ``report`` gets one
    line per exported network with the deviation measured against the PyTorch network.
    """
    format_spec = FORMATS[_choice(str(fmt), FORMATS, "format")]
    networks = WHAT[_choice(str(what), WHAT, "what")]
    run = run_dir if isinstance(run_dir, RunDir) else RunDir.open(run_dir)
    path = run.select(checkpoint)
    loaded = run.load_checkpoint(path)
    for name in networks:
        network = loaded.actor if name == "actor" else loaded.critic
        if not all(bool(torch.isfinite(p).all()) for p in network.state_dict().values()):
            raise UserInputError(
                f"{path}: the {name}'s weights are not all finite; export another checkpoint"
            )
    info = _run_info(run, path, loaded)
    target = ensure_dir(Path(out) if out is not None else run.export_dir / path.stem)
    states = verification_states(
        np.asarray(info.sampling_low), np.asarray(info.sampling_high), info.horizon_time
    )
    written: list[Path] = []
    for name in networks:
        network = loaded.actor if name == "actor" else loaded.critic
        file, manifest, deviation = _export_network(format_spec, name, network, info, states, target)
        written += [file, manifest]
        if report is not None:
            report(f"{file}: max |Δ| vs PyTorch = {deviation:.2e} on {states.shape[0]} states")
    return written
