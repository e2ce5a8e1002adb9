"""Critic and actor networks on time-augmented states x̃ = [x, t] (SPEC §5).

Both networks take the raw x̃ and normalize it inside the module, so gradients and exported models
work on physical units. States declared as angles enter as (sin θ, cos θ) instead, so both networks
are exactly 2π-periodic in them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional

__all__ = [
    "CRITIC_KINDS",
    "Actor",
    "Critic",
    "InputNormalization",
    "actor_from_spec",
    "critic_from_spec",
    "value_and_state_gradient",
]

CRITIC_KINDS = ("sine", "elu", "relu", "sine-elu")
LEAKY_SLOPE = 0.01


def _scale_tensor(state_scale: Sequence[float] | np.ndarray | torch.Tensor) -> torch.Tensor:
    scale = torch.as_tensor(np.asarray(state_scale, dtype=np.float64), dtype=torch.float32)
    if scale.ndim != 1 or scale.numel() == 0:
        raise ValueError("state_scale must be a non-empty 1-D sequence")
    if not bool(torch.all(torch.isfinite(scale) & (scale > 0))):
        raise ValueError("state_scale entries must be finite and positive")
    return scale


def _angle_tuple(angle_indices: Sequence[int], n_state: int) -> tuple[int, ...]:
    indices = tuple(int(i) for i in angle_indices)
    if len(set(indices)) != len(indices):
        raise ValueError(f"angle_indices must not repeat a state, got {list(indices)}")
    if any(not 0 <= i < n_state for i in indices):
        raise ValueError(f"angle_indices must lie in 0..{n_state - 1}, got {list(indices)}")
    return tuple(sorted(indices))


class InputNormalization(nn.Module):
    """Map raw x̃ = [x, t] to the network's input features.

    Without angle states the features are [x / state_scale, 2 t / horizon_time - 1]
    (``horizon_time`` is T·dt, so t ∈ [0, T·dt] lands in [-1, 1]). With ``angle_indices`` they are
    the other states divided by their scales (in state order), then sin θ of every angle state,
    then cos θ of every angle state, then the time: one feature more per angle.
    """

    state_scale: torch.Tensor
    horizon_time: torch.Tensor
    linear_index: torch.Tensor
    angle_index: torch.Tensor

    def __init__(
        self,
        state_scale: Sequence[float] | np.ndarray | torch.Tensor,
        horizon_time: float,
        angle_indices: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if not (math.isfinite(horizon_time) and horizon_time > 0):
            raise ValueError("horizon_time must be finite and positive")
        self.register_buffer("state_scale", _scale_tensor(state_scale))
        self.register_buffer("horizon_time", torch.tensor(float(horizon_time), dtype=torch.float32))
        self.angle_indices = _angle_tuple(angle_indices, self.n_state)
        self.linear_indices = tuple(i for i in range(self.n_state) if i not in self.angle_indices)
        # Not persistent: they follow from the spec, and state dicts of networks saved before angle
        # states existed must keep loading.
        self.register_buffer("linear_index", torch.tensor(self.linear_indices, dtype=torch.long), False)
        self.register_buffer("angle_index", torch.tensor(self.angle_indices, dtype=torch.long), False)

    @property
    def n_state(self) -> int:
        return int(self.state_scale.numel())

    @property
    def n_features(self) -> int:
        """Width of the features: n states, one more per angle, and the time."""
        return self.n_state + len(self.angle_indices) + 1

    def feature_names(self, state_names: Sequence[str]) -> list[str]:
        """Names of the features in order, e.g. ``x/scale``, ``sin(theta)``, ``t``."""
        linear = [f"{state_names[i]}/scale" for i in self.linear_indices]
        sines = [f"sin({state_names[i]})" for i in self.angle_indices]
        cosines = [f"cos({state_names[i]})" for i in self.angle_indices]
        return [*linear, *sines, *cosines, "t"]

    def forward(self, x_aug: torch.Tensor) -> torch.Tensor:
        n = self.n_state
        if x_aug.ndim != 2 or x_aug.shape[1] != n + 1:
            raise ValueError(f"expected input of shape (B, {n + 1}), got {tuple(x_aug.shape)}")
        x = x_aug[:, :n] / self.state_scale
        t = 2.0 * x_aug[:, n:] / self.horizon_time - 1.0
        if not self.angle_indices:
            return torch.cat([x, t], dim=1)
        theta = torch.index_select(x_aug, 1, self.angle_index)
        parts = [torch.sin(theta), torch.cos(theta), t]
        if self.linear_indices:
            parts.insert(0, torch.index_select(x, 1, self.linear_index))
        return torch.cat(parts, dim=1)


def _siren_init(layer: nn.Linear, bound: float) -> None:
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound)
        layer.bias.uniform_(-bound, bound)


def _layer_kinds(kind: str, n_hidden: int) -> tuple[str, ...]:
    if kind == "sine-elu":
        n_sine = max(1, n_hidden // 2)
        return ("sine",) * n_sine + ("elu",) * (n_hidden - n_sine)
    return (kind,) * n_hidden


class Critic(nn.Module):
    """State-value network V(x̃) with a linear output.

    ``kind``: ``sine`` (SIREN, y = sin(ω0 (W h + b)) with SIREN initialization), ``elu``,
    ``relu`` (LeakyReLU, slope 0.01, as in the reference) or ``sine-elu`` (first half of the hidden
    layers SIREN, the rest ELU). ``angle_indices``: states that enter as (sin θ, cos θ), see
    :class:`InputNormalization`.
    """

    def __init__(
        self,
        n_state: int,
        state_scale: Sequence[float] | np.ndarray | torch.Tensor,
        horizon_time: float,
        kind: str = "sine",
        hidden: Sequence[int] = (64, 64, 128, 128),
        omega0: float = 30.0,
        angle_indices: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if kind not in CRITIC_KINDS:
            raise ValueError(f"critic kind must be one of {', '.join(CRITIC_KINDS)}, got {kind!r}")
        if not hidden or any(int(h) <= 0 for h in hidden):
            raise ValueError("critic hidden sizes must be a non-empty list of positive integers")
        if not (math.isfinite(omega0) and omega0 > 0):
            raise ValueError("omega0 must be finite and positive")
        self.normalization = InputNormalization(state_scale, horizon_time, angle_indices)
        if self.normalization.n_state != n_state:
            raise ValueError(f"state_scale has {self.normalization.n_state} entries, n_state={n_state}")
        self.n_state = int(n_state)
        self.kind = kind
        self.hidden = tuple(int(h) for h in hidden)
        self.omega0 = float(omega0)
        self.layer_kinds = _layer_kinds(kind, len(self.hidden))

        sizes = (self.normalization.n_features, *self.hidden)
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.output = nn.Linear(sizes[-1], 1)
        for index, (layer, layer_kind) in enumerate(zip(self.linears, self.layer_kinds, strict=True)):
            assert isinstance(layer, nn.Linear)
            if layer_kind == "sine":
                fan_in = layer.in_features
                bound = 1.0 / fan_in if index == 0 else math.sqrt(6.0 / fan_in) / self.omega0
                _siren_init(layer, bound)
        if self.layer_kinds[-1] == "sine":
            # Keeps the output of a sine stack O(1), as SIREN does for its last linear layer.
            _siren_init(self.output, math.sqrt(6.0 / self.output.in_features) / self.omega0)
        self.float()

    def forward(self, x_aug: torch.Tensor) -> torch.Tensor:
        """Values V(x̃), shape (B,), for raw inputs of shape (B, n_state + 1)."""
        h = self.normalization(x_aug)
        for layer, layer_kind in zip(self.linears, self.layer_kinds, strict=True):
            z = layer(h)
            if layer_kind == "sine":
                h = torch.sin(self.omega0 * z)
            elif layer_kind == "elu":
                h = functional.elu(z)
            else:
                h = functional.leaky_relu(z, LEAKY_SLOPE)
        return self.output(h).squeeze(-1)

    def spec(self) -> dict[str, Any]:
        """JSON-serializable description from which :func:`critic_from_spec` rebuilds the net."""
        return {
            "network": "critic",
            "kind": self.kind,
            "hidden": list(self.hidden),
            "omega0": self.omega0,
            "n_state": self.n_state,
            "state_scale": [float(v) for v in self.normalization.state_scale.tolist()],
            "horizon_time": float(self.normalization.horizon_time.item()),
            **_angle_spec(self.normalization),
        }


def _angle_spec(normalization: InputNormalization) -> dict[str, Any]:
    # Only networks with angle states carry the key, so the spec (and the digests of cached
    # evaluations) of every other network is what it was before angle states existed.
    angles = normalization.angle_indices
    return {"angle_indices": list(angles)} if angles else {}


def _spec_angles(spec: dict[str, Any]) -> list[int]:
    # Specs written before angle states existed have no key: no embedding, as they were trained.
    return [int(i) for i in spec.get("angle_indices") or []]


def critic_from_spec(spec: dict[str, Any]) -> Critic:
    """Rebuild a :class:`Critic` (fresh weights) from :meth:`Critic.spec`."""
    if spec.get("network", "critic") != "critic":
        raise ValueError(f"spec describes a {spec.get('network')!r}, not a critic")
    return Critic(
        n_state=int(spec["n_state"]),
        state_scale=[float(v) for v in spec["state_scale"]],
        horizon_time=float(spec["horizon_time"]),
        kind=str(spec["kind"]),
        hidden=[int(h) for h in spec["hidden"]],
        omega0=float(spec["omega0"]),
        angle_indices=_spec_angles(spec),
    )


class Actor(nn.Module):
    """Policy π(x̃): LeakyReLU hidden layers and a linear output of shape (B, n_control).

    With ``output_bound`` (one positive value per control) the output is u_max·tanh(·) instead,
    so the policy never leaves |u| ≤ u_max. ``angle_indices``: states that enter as (sin θ, cos θ),
    see :class:`InputNormalization`.
    """

    output_bound: torch.Tensor  # a buffer, registered when the output is bounded

    def __init__(
        self,
        n_state: int,
        n_control: int,
        state_scale: Sequence[float] | np.ndarray | torch.Tensor,
        horizon_time: float,
        hidden: Sequence[int] = (256, 256),
        output_bound: Sequence[float] | np.ndarray | None = None,
        angle_indices: Sequence[int] = (),
    ) -> None:
        super().__init__()
        if n_control <= 0:
            raise ValueError("n_control must be positive")
        if not hidden or any(int(h) <= 0 for h in hidden):
            raise ValueError("actor hidden sizes must be a non-empty list of positive integers")
        self.normalization = InputNormalization(state_scale, horizon_time, angle_indices)
        if self.normalization.n_state != n_state:
            raise ValueError(f"state_scale has {self.normalization.n_state} entries, n_state={n_state}")
        self.n_state = int(n_state)
        self.n_control = int(n_control)
        self.hidden = tuple(int(h) for h in hidden)
        sizes = (self.normalization.n_features, *self.hidden)
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.output = nn.Linear(sizes[-1], self.n_control)
        self.bounded = output_bound is not None
        if output_bound is not None:
            bound = torch.as_tensor(np.asarray(output_bound, dtype=np.float64), dtype=torch.float32)
            if bound.shape != (self.n_control,) or bool((bound <= 0).any()):
                raise ValueError(f"output_bound must be {self.n_control} positive values")
            self.register_buffer("output_bound", bound)
        self.float()

    def forward(self, x_aug: torch.Tensor) -> torch.Tensor:
        """Controls, shape (B, n_control), for raw inputs of shape (B, n_state + 1)."""
        h = self.normalization(x_aug)
        for layer in self.linears:
            h = functional.leaky_relu(layer(h), LEAKY_SLOPE)
        out = self.output(h)
        if self.bounded:
            return self.output_bound * torch.tanh(out)
        return out

    def spec(self) -> dict[str, Any]:
        """JSON-serializable description from which :func:`actor_from_spec` rebuilds the net."""
        return {
            "network": "actor",
            "hidden": list(self.hidden),
            "n_state": self.n_state,
            "n_control": self.n_control,
            "state_scale": [float(v) for v in self.normalization.state_scale.tolist()],
            "horizon_time": float(self.normalization.horizon_time.item()),
            **_angle_spec(self.normalization),
            "output_bound": [float(v) for v in self.output_bound.tolist()] if self.bounded else None,
        }


def actor_from_spec(spec: dict[str, Any]) -> Actor:
    """Rebuild an :class:`Actor` (fresh weights) from :meth:`Actor.spec`."""
    if spec.get("network", "actor") != "actor":
        raise ValueError(f"spec describes a {spec.get('network')!r}, not an actor")
    return Actor(
        n_state=int(spec["n_state"]),
        n_control=int(spec["n_control"]),
        state_scale=[float(v) for v in spec["state_scale"]],
        horizon_time=float(spec["horizon_time"]),
        hidden=[int(h) for h in spec["hidden"]],
        output_bound=spec.get("output_bound"),
        angle_indices=_spec_angles(spec),
    )


def value_and_state_gradient(
    critic: Critic, x_aug: torch.Tensor, create_graph: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return V(x̃) (B,) and ∂V/∂x (B, n) w.r.t. the raw state, time column dropped.

    With ``create_graph`` the gradient stays differentiable w.r.t. the critic's parameters (the
    Sobolev loss needs this); without it both outputs are detached.
    """
    inputs = x_aug if x_aug.requires_grad else x_aug.detach().requires_grad_(True)
    with torch.enable_grad():
        values = critic(inputs)
        (grad,) = torch.autograd.grad(
            values.sum(), inputs, create_graph=create_graph, retain_graph=create_graph
        )
    state_grad = grad[:, : critic.n_state]
    if not create_graph:
        return values.detach(), state_grad.detach()
    return values, state_grad
