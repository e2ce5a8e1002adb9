"""The policy warm start of an evaluation: the actor's rollouts from every initial state, in one batch."""

from __future__ import annotations

import math

import numpy as np
import torch

from cacto_cli.errors import InternalFailure
from cacto_cli.learning.networks import Actor
from cacto_cli.learning.rollout import policy_rollout
from cacto_cli.problem import OptimalControlProblem


class PolicyWarmStart:
    """Warm-start callable for :func:`~cacto_cli.evaluation.grid.evaluate_grid`: the actor's rollouts.

    All points are rolled out in one batch from time ``t0_step``·dt for ``horizon`` steps; the last
    rollout is kept (``states`` (B, H+1, n), ``controls`` (B, H, m)) for costs and plots.
    """

    def __init__(self, actor: Actor, problem: OptimalControlProblem, t0_step: int, horizon: int) -> None:
        self.actor = actor
        self.problem = problem
        self.t0_step = int(t0_step)
        self.horizon = int(horizon)
        self.states: np.ndarray | None = None
        self.controls: np.ndarray | None = None

    def __call__(self, initial_states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count = len(initial_states)
        pairs = policy_rollout(
            self.actor,
            self.problem,
            initial_states,
            np.full(count, self.t0_step),
            np.full(count, self.horizon),
        )
        self.states = np.stack([states for states, _ in pairs])
        self.controls = np.stack([controls for _, controls in pairs])
        return self.states, self.controls

    def costs(self) -> np.ndarray:
        """Total cost of each rolled-out trajectory (running costs + terminal cost; NaN if diverged)."""
        if self.states is None or self.controls is None:
            raise InternalFailure("policy rollout costs requested before any rollout")
        return rollout_costs(self.problem, self.states, self.controls)


def rollout_costs(problem: OptimalControlProblem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Σ l(x_t, u_t) + l_T(x_H) for each trajectory of a batch; NaN where it is not finite."""
    totals = []
    with np.errstate(all="ignore"):
        for s, c in zip(states, controls, strict=True):
            total = float(problem.trajectory_costs(s, c).sum()) if np.all(np.isfinite(s)) else math.nan
            totals.append(total if math.isfinite(total) else math.nan)
    return np.array(totals)


def single_threaded_torch() -> None:
    """One intra-op thread, as in training: the networks are small (a 176-point DI rollout is ~60x
    slower with two threads on two cores) and the TO workers need the cores."""
    torch.set_num_threads(1)
