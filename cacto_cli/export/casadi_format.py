"""CasADi export: the network rebuilt from its weights as an MX expression graph.

The result is an ordinary ``casadi.Function`` (no Python callback), so CasADi differentiates it
exactly and it serializes with ``Function.save``; ``casadi.Function.load`` reads it back without cacto.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np
from torch import nn

from cacto_cli.export.base import ExportFormat, ExportRequest
from cacto_cli.learning.networks import LEAKY_SLOPE, Actor, Critic, InputNormalization


def _dm(tensor: Any) -> ca.DM:
    return ca.DM(np.asarray(tensor.detach().cpu().double().numpy(), dtype=np.float64))


def _affine(layer: nn.Linear, h: ca.MX) -> ca.MX:
    return ca.mtimes(_dm(layer.weight), h) + _dm(layer.bias)


def _normalize(normalization: InputNormalization, x_aug: ca.MX) -> ca.MX:
    """The features of :class:`InputNormalization`, in its order (angles as sin θ, cos θ)."""
    n = normalization.n_state
    x = x_aug[:n] / _dm(normalization.state_scale)
    t = 2.0 * x_aug[n] / float(normalization.horizon_time.item()) - 1.0
    if not normalization.angle_indices:
        return ca.vertcat(x, t)
    linear = [x[i] for i in normalization.linear_indices]
    sines = [ca.sin(x_aug[i]) for i in normalization.angle_indices]
    cosines = [ca.cos(x_aug[i]) for i in normalization.angle_indices]
    return ca.vertcat(*linear, *sines, *cosines, t)


def _activate(kind: str, z: ca.MX, omega0: float) -> ca.MX:
    if kind == "sine":
        return ca.sin(omega0 * z)
    if kind == "elu":
        # ELU(z) = z for z > 0, exp(z) - 1 otherwise; this form never evaluates exp of a large z.
        return ca.fmax(z, 0) + ca.expm1(ca.fmin(z, 0))
    if kind == "relu":
        return ca.fmax(z, LEAKY_SLOPE * z)
    raise ValueError(f"no CasADi form for layer kind {kind!r}")


def network_expression(network: Actor | Critic, x_aug: ca.MX) -> ca.MX:
    """The network's output as an expression of a column ``x_aug`` of size n + 1."""
    if isinstance(network, Critic):
        kinds, omega0 = network.layer_kinds, network.omega0
    else:
        kinds, omega0 = ("relu",) * len(network.linears), 1.0
    h = _normalize(network.normalization, x_aug)
    for layer, kind in zip(network.linears, kinds, strict=True):
        h = _activate(kind, _affine(cast(nn.Linear, layer), h), omega0)
    out = _affine(network.output, h)
    if isinstance(network, Actor) and network.bounded:
        out = _dm(network.output_bound) * ca.tanh(out)
    return out


def casadi_function(network: Actor | Critic, name: str, input_name: str, output_name: str) -> ca.Function:
    """A ``casadi.Function`` ``name(input_name: (n+1, 1)) -> output_name`` equal to the network.

    The critic's output is a scalar (1, 1), the actor's a column (m, 1).
    """
    x_aug = ca.MX.sym(input_name, network.n_state + 1)
    return ca.Function(name, [x_aug], [network_expression(network, x_aug)], [input_name], [output_name])


def write(request: ExportRequest) -> dict[str, Any]:
    """Build the function and save it with CasADi's own serialization."""
    function = casadi_function(request.network, request.what, request.input_name, request.output_name)
    function.save(str(request.path))
    version = ca.__version__  # type: ignore[attr-defined]  # casadi's stubs leave it out
    return {"casadi_version": version, "function_name": request.what, "graph": "MX"}


def evaluate(path: Path, x_aug: np.ndarray) -> np.ndarray:
    """Run a saved function on a batch (B, n + 1); returns (B, rows of the output)."""
    function = ca.Function.load(str(path))
    batch = np.asarray(x_aug, dtype=np.float64)
    return np.asarray(function.map(batch.shape[0])(batch.T)).T


FORMAT = ExportFormat(name="casadi", suffix=".casadi", write=write, evaluate=evaluate, batched=False)
