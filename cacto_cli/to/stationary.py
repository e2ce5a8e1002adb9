"""Stationary naive guesses (``to.stationary_retry``): when a naive-warm-started solve stopped where
it started, and which retry it gets.

The naive guess (states x0, controls 0) can be a stationary point of the NLP that is not a minimum,
e.g. a pendulum upright at rest; the solver then returns success after 0 iterations.
:meth:`~cacto_cli.to.engine.TrajectoryOptimizer.solve` solves such a problem again from
:func:`perturbed_controls` and keeps the retry when :func:`improves` says so.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np

# A naive-warm-started solve that ends after this many iterations or fewer stopped where it started
# (the naive guess is stationary: a minimum, or a saddle such as a pendulum upright at rest).
STATIONARY_ITERATIONS = 1
# The retry's controls: uniform in ±this fraction of ``control_max`` (1 where that is not finite).
PERTURBATION_SCALE = 0.1
# The retry is kept only when its cost is lower by more than this (relative, at least absolute 1e-6):
# from a true minimum it converges back to the same point, up to the solver's tolerance.
IMPROVEMENT_RTOL = 1e-6


def stopped_at_start(success: bool, iterations: int) -> bool:
    """Whether a solve "converged" where it started (0 or 1 iterations)."""
    return success and 0 <= iterations <= STATIONARY_ITERATIONS


def improves(first_cost: float, retry_cost: float, retry_success: bool) -> bool:
    """Whether the retry is kept: it succeeded with a cost lower than the first by more than the margin."""
    margin = IMPROVEMENT_RTOL * max(1.0, abs(first_cost))
    return retry_success and math.isfinite(retry_cost) and retry_cost < first_cost - margin


def perturbed_controls(x_init: np.ndarray, horizon: int, control_max: Any) -> np.ndarray:
    """(H, m) controls uniform in ±PERTURBATION_SCALE × ``control_max``, seeded by ``x_init`` and
    ``horizon`` (the same problem always gets the same retry, whatever process solves it)."""
    state = np.ascontiguousarray(np.asarray(x_init, dtype=np.float64).reshape(-1))
    digest = hashlib.sha256(state.tobytes() + int(horizon).to_bytes(8, "little")).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    u_max = np.asarray(control_max, dtype=float).reshape(-1)
    scale = np.where(np.isfinite(u_max) & (u_max > 0), u_max, 1.0)
    return PERTURBATION_SCALE * scale * rng.uniform(-1.0, 1.0, size=(int(horizon), scale.size))
