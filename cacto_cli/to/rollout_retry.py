"""Failed naive solves tried again from a feasible guess (``to.rollout_retry``).

The naive warm start repeats x0 at every node: unless the system is at rest, that guess violates
the dynamics at every node, and on the robots the solver's first steps, trading that violation
against a stiff cost, can leave it where its line search fails (fatrop's return flag 4). The zero-control
rollout x_{t+1} = f(x_t, 0) satisfies the dynamics exactly and keeps the controls strictly inside
any bounds, so it starts from another side of the problem; on the 3-DOF arm it converges on the
states where the naive guess fails, and fails on others (docs/robust-to.md).
"""

from __future__ import annotations

import numpy as np

from cacto_cli.problem import OptimalControlProblem


def zero_control_rollout(
    problem: OptimalControlProblem, x_init: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """States and controls of the rollout from ``x_init`` with zero controls; None when the states
    stop being finite (an unstable system left alone), since the solver cannot start from those."""
    controls = np.zeros((horizon, problem.m))
    states = np.empty((horizon + 1, problem.n))
    states[0] = x_init
    zero = controls[:1]
    for t in range(horizon):
        states[t + 1] = np.asarray(problem.step(states[t : t + 1], zero)).reshape(-1)
        if not np.all(np.isfinite(states[t + 1])):
            return None
    return states, controls


def wants_rollout_retry(enabled: bool, naive: bool, success: bool, timed_out: bool) -> bool:
    """Whether a finished solve is tried again from the rollout: a failed naive-warm-started one,
    unless it was stopped at its time limit (a second solve would only double the wait)."""
    return enabled and naive and not success and not timed_out
