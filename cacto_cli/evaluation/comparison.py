"""Policy against naive warm start, point by point: improved, worse, the same, or failed; and the
policy's costs with the naive solution where its warm start failed (what training's fallback gives)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cacto_cli.errors import InternalFailure
from cacto_cli.evaluation.results import GridResult, summarize

# A policy cost counts as lower (or higher) than the naive one only beyond this relative difference:
# two solves that reach the same minimum differ by round-off, which is no improvement.
IMPROVEMENT_RTOL = 1e-6


def outcome_of(
    naive_cost: float, naive_ok: bool, policy_cost: float, policy_ok: bool, rtol: float = IMPROVEMENT_RTOL
) -> str:
    """improved, worse, same (equal up to ``rtol``), policy failed, naive failed or both failed."""
    naive_ok = bool(naive_ok and math.isfinite(naive_cost))
    policy_ok = bool(policy_ok and math.isfinite(policy_cost))
    if not (naive_ok or policy_ok):
        return "both failed"
    if not policy_ok:
        return "policy failed"
    if not naive_ok:
        return "naive failed"
    tol = rtol * max(1.0, abs(naive_cost))
    diff = policy_cost - naive_cost
    return "improved" if diff < -tol else "worse" if diff > tol else "same"


def point_outcomes(naive: GridResult, policy: GridResult, rtol: float = IMPROVEMENT_RTOL) -> list[str]:
    """:func:`outcome_of` for every grid point."""
    if naive.costs.shape != policy.costs.shape or not np.allclose(
        naive.initial_states, policy.initial_states, rtol=0, atol=1e-12
    ):
        raise InternalFailure("the naive and the policy grids do not have the same initial states")
    return [
        outcome_of(float(c_n), bool(ok_n), float(c_p), bool(ok_p), rtol)
        for c_n, ok_n, c_p, ok_p in zip(
            naive.costs, naive.successes, policy.costs, policy.successes, strict=True
        )
    ]


def improvement(naive: GridResult, policy: GridResult, rtol: float = IMPROVEMENT_RTOL) -> dict[str, Any]:
    """How many points got a lower cost with the policy, and the mean difference policy − naive."""
    outcomes = point_outcomes(naive, policy, rtol)
    compared = np.array([o in ("improved", "worse", "same") for o in outcomes])
    diff = (policy.costs - naive.costs)[compared]
    counts = {k: outcomes.count(k) for k in ("improved", "worse", "same")}
    return {
        "points": len(outcomes),
        "compared": int(compared.sum()),
        **counts,
        "policy_failures": outcomes.count("policy failed") + outcomes.count("both failed"),
        "naive_failures": outcomes.count("naive failed") + outcomes.count("both failed"),
        "mean_difference": float(diff.mean()) if diff.size else None,
        "median_difference": float(np.median(diff)) if diff.size else None,
        "rtol": rtol,
    }


def fallback_costs(naive: GridResult, policy: GridResult) -> tuple[np.ndarray, np.ndarray]:
    """Per point, what a user of the policy gets: its cost where its warm start solved, else the naive
    warm start's cost (NaN where both failed), and which points took the naive cost.

    Training does the same: a policy-warm-started solve that fails is solved again from the naive guess.
    """
    outcomes = point_outcomes(naive, policy)
    from_naive = np.array([o == "policy failed" for o in outcomes], dtype=bool)
    unsolved = np.array([o == "both failed" for o in outcomes], dtype=bool)
    costs = np.where(from_naive, naive.costs, policy.costs).astype(float)
    costs[unsolved] = np.nan
    return costs, from_naive


def fallback_summary(naive: GridResult, policy: GridResult) -> dict[str, Any]:
    """Statistics of :func:`fallback_costs`: ``mean`` … ``max`` over the points with a cost, ``fallbacks``
    (points that took the naive cost), ``unsolved`` (both warm starts failed: left out of the mean,
    as they are of the naive and the policy means)."""
    costs, from_naive = fallback_costs(naive, policy)
    summary = summarize(costs, np.isfinite(costs))
    return {
        "points": summary["points"],
        "counted": summary["solved"],
        "fallbacks": int(from_naive.sum()),
        "unsolved": summary["failures"],
        **{k: summary[k] for k in ("mean", "median", "q1", "q3", "min", "max")},
    }
