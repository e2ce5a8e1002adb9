"""Actor rollouts: simulate x_{k+1} = f(x_k, π(x̃_k)) for many episodes in one batch.

All episodes advance together, one network call and one batched dynamics evaluation per time step
(the plugin's dynamics translated to torch ops where that is faster, otherwise the mapped CasADi
call); episodes with shorter horizons are simply cut from the batch result.
"""

from __future__ import annotations

import numpy as np
import torch

from cacto_cli.casadi_torch import TorchFunction
from cacto_cli.learning.networks import Actor
from cacto_cli.problem import OptimalControlProblem

# Eager torch pays a few µs per operation whatever the batch, CasADi's mapped call a few ns per
# operation and instance plus a fixed overhead. Per step at batch 200 (torch vs CasADi): double
# integrator (20 SX instructions) 0.04 vs 0.16 ms, 3-DOF arm (242) 0.40 vs 0.49 ms, UR5 (1919)
# 4.1 vs 1.5 ms. A fixed bound keeps the choice (and so the rollout's rounding) deterministic.
TORCH_ROLLOUT_MAX_INSTRUCTIONS = 500


def rollout_dynamics(problem: OptimalControlProblem) -> TorchFunction | None:
    """The translated dynamics when a rollout should use them (small SX graphs), else None."""
    if problem.dynamics.n_instructions() > TORCH_ROLLOUT_MAX_INSTRUCTIONS:
        return None
    return problem.torch_function("dynamics")


def rollout_batch(
    actor: Actor,
    problem: OptimalControlProblem,
    x_init: np.ndarray,
    t0_steps: np.ndarray,
    steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll the actor out from each x_init (B, n) at time t0_steps·dt for ``steps`` steps.

    Returns states (steps + 1, B, n) and controls (steps, B, m), time-major.
    """
    x_init = np.asarray(x_init, dtype=float)
    count = x_init.shape[0]
    t0_steps = np.broadcast_to(np.asarray(t0_steps, dtype=int), (count,))
    dt = problem.system.dt
    device = next(actor.parameters()).device
    states = np.empty((steps + 1, count, problem.n))
    controls = np.empty((steps, count, problem.m))
    states[0] = x_init
    dynamics = rollout_dynamics(problem)
    was_training = actor.training
    actor.eval()
    with torch.no_grad():
        for k in range(steps):
            times = (t0_steps + k) * dt
            x_aug = np.concatenate([states[k], times[:, None]], axis=1)
            action = actor(torch.as_tensor(x_aug, dtype=torch.float32, device=device))
            controls[k] = action.double().cpu().numpy()
            if dynamics is None:
                states[k + 1] = problem.step(states[k], controls[k])
            else:  # float64 on the CPU, as the CasADi evaluation
                (x_next,) = dynamics(torch.from_numpy(states[k]), torch.from_numpy(controls[k]))
                states[k + 1] = x_next.reshape(count, -1).numpy()
    actor.train(was_training)
    return states, controls


def policy_rollout(
    actor: Actor,
    problem: OptimalControlProblem,
    x_init: np.ndarray,
    t0_steps: np.ndarray,
    horizons: np.ndarray,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Roll the actor out from each x_init (B, n) at time t0_steps·dt for its own horizon.

    Returns one (states (H+1, n), controls (H, m)) pair per episode, in input order.
    """
    count = np.asarray(x_init).shape[0]
    horizons = np.broadcast_to(np.asarray(horizons, dtype=int), (count,))
    states, controls = rollout_batch(actor, problem, x_init, t0_steps, int(horizons.max()))
    return [(states[: h + 1, i].copy(), controls[:h, i].copy()) for i, h in enumerate(horizons)]


def rollout_costs(
    problem: OptimalControlProblem, states: np.ndarray, controls: np.ndarray, horizons: np.ndarray
) -> np.ndarray:
    """Σ_{k<H} l(x_k, u_k) + l_T(x_H) of each episode of a time-major batch (:func:`rollout_batch`),
    episode i cut at its horizon H_i; NaN where a value is not finite (a diverged rollout)."""
    count = states.shape[1]
    horizons = np.broadcast_to(np.asarray(horizons, dtype=int), (count,))
    totals = np.zeros(count)
    with np.errstate(all="ignore"):
        for k in range(int(horizons.max())):
            running = problem.running_costs(states[k], controls[k])
            totals += np.where(k < horizons, running, 0.0)
        totals += problem.terminal_costs(states[horizons, np.arange(count)])
    totals[~np.isfinite(totals)] = np.nan
    return totals
