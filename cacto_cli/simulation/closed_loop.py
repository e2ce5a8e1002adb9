"""Closed-loop simulation: x_{k+1} = f(x_k, u_k) + w_k with w_k ~ N(0, σ²) on every state component.

Modes: ``policy`` (u_k = π(x_k, t_k)), ``to`` (TO warm-started by the policy's rollout once at x_0,
its controls then applied open loop), ``mpc`` (at every step TO from x_k over the next
``mpc_horizon`` steps, at most the rest of the task's horizon, warm-started by the policy's rollout
from x_k, its first control applied; a failed solve falls back to the policy's control). Per step:
the running cost, how far u leaves the control limits, and the seconds spent choosing u.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from cacto_cli.config import LoadedConfig
from cacto_cli.errors import InvalidArgument
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.simulation.policies import Policy
from cacto_cli.to.executor import Executor, make_executor
from cacto_cli.to.tasks import OCPTask

MODES = ("policy", "to", "mpc")


@dataclass(frozen=True)
class SimulationOptions:
    """How to simulate: the mode, steps (0: the task's horizon), noise σ and its seed, and MPC's
    horizon (0: the rest of the task's horizon) and iteration cap (0: ``to.max_iter``)."""

    mode: str = "policy"
    steps: int = 0
    noise: float = 0.0
    seed: int = 0
    mpc_horizon: int = 0
    mpc_max_iter: int = 0

    def check(self, horizon: int) -> SimulationOptions:
        """The options with ``steps`` resolved; a bad value is an :class:`InvalidArgument`."""
        if self.mode not in MODES:
            raise InvalidArgument("mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not 0 <= self.steps <= horizon:
            raise InvalidArgument("steps", f"must be in 1..{horizon} (the task's horizon), got {self.steps}")
        if not (math.isfinite(self.noise) and self.noise >= 0):
            raise InvalidArgument("noise", f"must be a number >= 0, got {self.noise}")
        if self.mpc_horizon < 0:
            raise InvalidArgument("mpc_horizon", f"must be >= 0, got {self.mpc_horizon}")
        if self.mpc_max_iter < 0:
            raise InvalidArgument("mpc_max_iter", f"must be >= 0, got {self.mpc_max_iter}")
        return dataclasses.replace(self, steps=self.steps or horizon)


@dataclass
class Simulation:
    """One closed-loop trajectory: states (S+1, n), controls (S, m) and what each step cost."""

    x0: np.ndarray
    mode: str
    states: np.ndarray
    controls: np.ndarray
    running_costs: np.ndarray  # (S,)
    terminal_cost: float
    violations: np.ndarray  # (S,): max_i max(|u_i| − u_max_i, 0)
    seconds: np.ndarray  # (S,): choosing u (the network, or TO)
    solves: int = 0
    failed_solves: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def total_cost(self) -> float:
        """Σ l(x_k, u_k) + l_T(x_S); NaN when a value is not finite (a diverged simulation)."""
        total = float(np.sum(self.running_costs) + self.terminal_cost)
        return total if math.isfinite(total) else math.nan

    def summary(self) -> dict[str, Any]:
        """The totals, as the table and the JSON show them."""
        return {
            "x0": self.x0.tolist(),
            "mode": self.mode,
            "steps": len(self.controls),
            "total_cost": _finite(self.total_cost),
            "terminal_cost": _finite(self.terminal_cost),
            "violating_steps": int(np.sum(self.violations > 0)),
            "max_violation": float(np.max(self.violations, initial=0.0)),
            "mean_step_seconds": float(np.mean(self.seconds)) if len(self.seconds) else 0.0,
            "max_step_seconds": float(np.max(self.seconds, initial=0.0)),
            "solves": self.solves,
            "failed_solves": self.failed_solves,
            "final_state": [_finite(v) for v in self.states[-1].tolist()],
        }

    def rows(self, dt: float) -> list[dict[str, Any]]:
        """One row per step: time, state, control, running cost, violation and seconds."""
        return [
            {
                "step": k,
                "t": k * dt,
                "x": [_finite(v) for v in self.states[k].tolist()],
                "u": [_finite(v) for v in self.controls[k].tolist()],
                "running_cost": _finite(float(self.running_costs[k])),
                "violation": float(self.violations[k]),
                "seconds": float(self.seconds[k]),
            }
            for k in range(len(self.controls))
        ]


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def policy_rollout(
    problem: OptimalControlProblem, policy: Policy, x: np.ndarray, t0_step: int, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """The noiseless policy rollout from x at step t0_step: states (steps+1, n), controls (steps, m)."""
    dt = problem.system.dt
    states = np.empty((steps + 1, problem.n))
    controls = np.empty((steps, problem.m))
    states[0] = x
    with np.errstate(all="ignore"):
        for k in range(steps):
            controls[k] = policy(states[k : k + 1], np.array([(t0_step + k) * dt]))[0]
            states[k + 1] = problem.step(states[k : k + 1], controls[k : k + 1])[0]
    return states, controls


def violation(u: np.ndarray, u_max: np.ndarray) -> float:
    """How far a control leaves the box |u_i| <= u_max_i (0 inside)."""
    excess = np.abs(u) - u_max
    return float(np.max(np.maximum(excess, 0.0))) if np.all(np.isfinite(u)) else math.inf


class ClosedLoop:
    """Simulates from initial states with one TO executor kept open (its solvers cached across steps)."""

    def __init__(
        self,
        loaded: LoadedConfig,
        policy: Policy,
        options: SimulationOptions,
        progress: str = "off",
    ) -> None:
        self.loaded = loaded
        self.system = loaded.system
        self.options = options.check(self.system.horizon)
        self.policy = policy
        self.problem = OptimalControlProblem(self.system, loaded.cost)
        self.u_max = np.asarray(self.system.control_max, dtype=float)
        spec = loaded.problem_spec
        if self.options.mpc_max_iter:
            spec = dataclasses.replace(
                spec, to=dataclasses.replace(spec.to, max_iter=self.options.mpc_max_iter)
            )
        self.pool: Executor | None = None
        if self.options.mode != "policy":
            # One worker: the solves of a closed loop follow one another.
            self.pool = make_executor(spec, loaded.settings.executor, 1, progress)

    def __enter__(self) -> ClosedLoop:
        if self.pool is not None:
            self.pool.__enter__()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.pool is not None:
            self.pool.__exit__(exc_type, exc, tb)

    def _solve(self, x: np.ndarray, k: int, horizon: int) -> tuple[np.ndarray | None, float]:
        """TO from x at step k over ``horizon`` steps from the policy's rollout: its controls or None."""
        assert self.pool is not None
        start = time.perf_counter()
        warm_states, warm_controls = policy_rollout(self.problem, self.policy, x, k, horizon)
        task = OCPTask(x, horizon, warm_states, warm_controls, t0_step=k)
        (result,) = self.pool.solve_all([task], value_gradients=False, label=f"{self.options.mode} step {k}")
        seconds = time.perf_counter() - start
        return (result.controls if result.success else None), seconds

    def run(self, x0: np.ndarray) -> Simulation:
        """One closed-loop trajectory from x0 (t = 0)."""
        opts, system = self.options, self.system
        steps, n, dt = opts.steps, system.n, system.dt
        rng = np.random.default_rng(opts.seed)
        states = np.empty((steps + 1, n))
        controls = np.empty((steps, system.m))
        seconds = np.zeros(steps)
        states[0] = np.asarray(x0, dtype=float)
        sim_notes: list[str] = []
        solves = failed = 0
        planned: np.ndarray | None = None
        if opts.mode == "to":
            planned, seconds[0] = self._solve(states[0], 0, system.horizon)
            solves, failed = 1, int(planned is None)
            if planned is None:
                sim_notes.append("TO from x0 failed: the policy's controls are applied instead")
        for k in range(steps):
            x = states[k : k + 1]
            u: np.ndarray | None = None
            if opts.mode == "to" and planned is not None:
                u = planned[k]
            elif opts.mode == "mpc":
                window = min(opts.mpc_horizon or system.horizon, system.horizon - k)
                solution, seconds[k] = self._solve(states[k], k, window)
                solves += 1
                if solution is None:
                    failed += 1
                else:
                    u = solution[0]
            if u is None:
                start = time.perf_counter()
                u = self.policy(x, np.array([k * dt]))[0]
                seconds[k] += time.perf_counter() - start
            controls[k] = u
            with np.errstate(all="ignore"):
                x_next = self.problem.step(x, controls[k : k + 1])[0]
            if opts.noise:
                x_next = x_next + rng.normal(0.0, opts.noise, size=n)
            states[k + 1] = x_next
        with np.errstate(all="ignore"):
            running = np.asarray(self.problem.running_costs(states[:-1], controls), dtype=float)
            terminal = float(self.problem.terminal_costs(states[-1:])[0])
        violations = np.array([violation(u, self.u_max) for u in controls])
        if failed and opts.mode == "mpc":
            sim_notes.append(f"{failed} of {solves} MPC solves failed: the policy's control was applied")
        return Simulation(
            np.asarray(x0, dtype=float), opts.mode, states, controls, running, terminal, violations,
            seconds, solves, failed, sim_notes,
        )  # fmt: skip


def simulate_all(
    loaded: LoadedConfig,
    policy: Policy,
    initial_states: Sequence[np.ndarray] | np.ndarray,
    options: SimulationOptions,
) -> list[Simulation]:
    """A closed-loop simulation from each initial state (one executor for all)."""
    with ClosedLoop(loaded, policy, options) as loop:
        return [loop.run(np.asarray(x0, dtype=float)) for x0 in initial_states]
