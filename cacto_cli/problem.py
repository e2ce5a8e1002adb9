"""The optimal control problem assembled from a system and a cost, with batch evaluation.

Everything numeric the algorithm needs (rollouts, per-node costs, the DDP derivatives and the actor's
gradient) is a CasADi function derived here from the plugin's dynamics and costs, evaluated for a
whole batch at once through ``Function.map`` rather than a Python loop of single calls.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from cacto_cli.contracts import Cost, System

if TYPE_CHECKING:
    from cacto_cli.casadi_torch import TorchFunction

# Functions that torch_function translates, with the inputs each takes: "x" states, "u" controls.
TRANSLATED_INPUTS = {"dynamics": ("x", "u"), "running_cost": ("x", "u"), "terminal_cost": ("x",)}


@dataclass
class OptimalControlProblem:
    """min Σ l(x_t, u_t) + l_T(x_H) s.t. x_{t+1} = f(x_t, u_t), x_0 = x_init (stateless besides caches)."""

    system: System
    cost: Cost
    _maps: dict[tuple[str, int], ca.Function] = field(default_factory=dict, repr=False)
    _torch: dict[str, Any] = field(default_factory=dict, init=False, repr=False)
    untranslated: dict[str, str] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        n, m = self.system.n, self.system.m
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        f = self.system.dynamics(x, u)
        l_run = self.cost.running(x, u)
        l_term = self.cost.terminal(x)
        self.dynamics = ca.Function("f", [x, u], [f], ["x", "u"], ["x_next"])
        self.running_cost = ca.Function("l", [x, u], [l_run], ["x", "u"], ["l"])
        self.terminal_cost = ca.Function("l_T", [x], [l_term], ["x"], ["l_T"])
        # Derivatives for the DDP backward pass (Gauss-Newton: no second derivatives of f).
        l_x, l_u = ca.gradient(l_run, x), ca.gradient(l_run, u)
        self.running_derivatives = ca.Function(
            "running_derivatives",
            [x, u],
            [
                ca.jacobian(f, x),
                ca.jacobian(f, u),
                l_x,
                l_u,
                ca.jacobian(l_x, x),
                ca.jacobian(l_u, u),
                ca.jacobian(l_x, u),
            ],
            ["x", "u"],
            ["A", "B", "l_x", "l_u", "l_xx", "l_uu", "l_xu"],
        )
        self.terminal_gradient = ca.Function("l_T_x", [x], [ca.gradient(l_term, x)], ["x"], ["l_T_x"])
        # What the actor step needs: next state, running cost and their derivatives w.r.t. u.
        self.actor_terms = ca.Function(
            "actor_terms",
            [x, u],
            [f, l_run, ca.jacobian(f, u), l_u],
            ["x", "u"],
            ["x_next", "l", "B", "l_u"],
        )

    @property
    def n(self) -> int:
        """State dimension."""
        return self.system.n

    @property
    def m(self) -> int:
        """Control dimension."""
        return self.system.m

    def mapped(self, name: str, count: int) -> ca.Function:
        """``getattr(self, name).map(count)``, cached per (function, batch size)."""
        key = (name, count)
        if key not in self._maps:
            self._maps[key] = getattr(self, name).map(count)
        return self._maps[key]

    def torch_function(self, name: str) -> TorchFunction | None:
        """``getattr(self, name)`` as a batched torch function (see ``cacto_cli.casadi_torch``).

        Translated once and checked against CasADi on random states of the sampling box and controls
        up to 1.5·u_max. None when that fails (the reason goes to ``self.untranslated[name]`` and,
        once, as a one-line notice to stderr); callers then use the mapped CasADi function.
        """
        if name not in TRANSLATED_INPUTS:
            raise ValueError(f"no torch translation for {name!r}; one of {', '.join(TRANSLATED_INPUTS)}")
        if name not in self._torch:
            from cacto_cli.casadi_torch import UntranslatableFunction, self_check, translate

            function = getattr(self, name)
            try:
                translated = translate(function)
                self_check(function, translated, self._check_inputs(TRANSLATED_INPUTS[name]))
            except UntranslatableFunction as exc:
                translated = None
                self.untranslated[name] = str(exc)
                print(
                    f"note: {name} of {self.system.name}/{self.cost.name} stays a mapped CasADi call "
                    f"(no torch translation: {exc})",
                    file=sys.stderr,
                )
            self._torch[name] = translated
        return self._torch[name]

    def _check_inputs(self, kinds: tuple[str, ...], count: int = 64) -> list[np.ndarray]:
        rng = np.random.default_rng(0)
        system = self.system
        draws = {
            "x": rng.uniform(system.sampling_low, system.sampling_high, size=(count, self.n)),
            "u": rng.uniform(-1.5, 1.5, size=(count, self.m)) * np.asarray(system.control_max, dtype=float),
        }
        return [draws[kind] for kind in kinds]

    def step(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """x_next for a batch: states (B, n), controls (B, m) -> (B, n)."""
        count = states.shape[0]
        out = self.mapped("dynamics", count)(states.T, controls.T)
        return np.asarray(out).T.reshape(count, self.n)

    def running_costs(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """l(x, u) for a batch -> (B,)."""
        count = states.shape[0]
        return np.asarray(self.mapped("running_cost", count)(states.T, controls.T)).reshape(count)

    def terminal_costs(self, states: np.ndarray) -> np.ndarray:
        """l_T(x) for a batch -> (B,)."""
        count = states.shape[0]
        return np.asarray(self.mapped("terminal_cost", count)(states.T)).reshape(count)

    def trajectory_costs(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Per-node costs of a trajectory: l(x_t, u_t) for t < H and l_T(x_H) last -> (H+1,)."""
        return np.concatenate([self.running_costs(states[:-1], controls), self.terminal_costs(states[-1:])])

    def actor_batch(self, states: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x_next (B, n), l (B,), B = ∂f/∂u (B, n, m), l_u (B, m)) for a batch."""
        count, n, m = states.shape[0], self.n, self.m
        x_next, cost, jac_u, cost_u = self.mapped("actor_terms", count)(states.T, controls.T)
        jac = mapped_blocks(jac_u, n, count, m)
        return (
            np.asarray(x_next).T.reshape(count, n),
            np.asarray(cost).reshape(count),
            jac,
            np.asarray(cost_u).T.reshape(count, m),
        )


def mapped_blocks(matrix: ca.DM, rows: int, count: int, cols: int) -> np.ndarray:
    """A mapped matrix output, rows × (count·cols) with instance k in columns k·cols … k·cols + cols − 1,
    as an array (count, rows, cols)."""
    return np.asarray(matrix).reshape(rows, count, cols).transpose(1, 0, 2)


def rollout_naive(x_init: np.ndarray, horizon: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The naive warm start: every state equal to x_init, every control zero."""
    states = np.tile(np.asarray(x_init, dtype=float), (horizon + 1, 1))
    return states, np.zeros((horizon, m))
