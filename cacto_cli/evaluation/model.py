"""What an evaluation produced, as data: learning-curve points and the typed outcome of each entry point.

The computation modules (:mod:`~cacto_cli.evaluation.run_eval`, :mod:`~cacto_cli.evaluation.curves`,
:mod:`~cacto_cli.evaluation.evaluate`, :mod:`~cacto_cli.evaluation.config_eval`) fill these in; the
reporting modules (:mod:`~cacto_cli.evaluation.outputs`, :mod:`~cacto_cli.evaluation.figures`) and the
commands read them. Nothing here solves, writes or draws; the grid results themselves are in
:mod:`~cacto_cli.evaluation.results`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cacto_cli.evaluation.results import GridResult, PolicyGrid, finite_or_none

if TYPE_CHECKING:
    # Types only: the checkpoint module loads torch, which a reader of these records does not need.
    from cacto_cli.learning.checkpoint import PolicyCheckpoint
    from cacto_cli.to.engine import SolveResult


def _files(files: Mapping[str, Path]) -> dict[str, str]:
    return {k: str(v) for k, v in files.items()}


# --------------------------------------------------------------------------------------------------
# Learning curves


@dataclass
class CurvePoint:
    """One point of a learning curve: a checkpoint's policy grid (or the naive reference at 0 episodes)."""

    checkpoint: str
    updates: int
    to_episodes: int
    iteration: int
    warm_start: str
    summary: dict[str, Any]
    improvement: dict[str, Any] | None
    cached: bool
    # The policy's costs with the naive ones where it failed (comparison.fallback_summary); for the
    # naive point its own summary in that form.
    fallback: dict[str, Any] | None = None

    def row(self) -> dict[str, Any]:
        """Flat CSV/JSON row (the columns before ``fallback_mean`` are the original ones)."""
        gain = self.improvement or {}
        fallback = self.fallback or {}
        return {
            "checkpoint": self.checkpoint,
            "updates": self.updates,
            "to_episodes": self.to_episodes,
            "iteration": self.iteration,
            "warm_start": self.warm_start,
            **{k: self.summary.get(k) for k in ("mean", "median", "q1", "q3", "failures")},
            "improved": gain.get("improved"),
            "worse": gain.get("worse"),
            "mean_difference": gain.get("mean_difference"),
            "cached": self.cached,
            **{f"fallback_{k}": fallback.get(k) for k in ("mean", "median", "q1", "q3")},
            "fallbacks": fallback.get("fallbacks"),
            "unsolved": fallback.get("unsolved"),
        }


def naive_as_fallback(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A naive grid's summary in the form of :func:`~cacto_cli.evaluation.comparison.fallback_summary`
    (the 0-episode point of a curve: no policy yet, nothing to fall back from)."""
    return {
        "points": summary.get("points"),
        "counted": summary.get("solved"),
        "fallbacks": 0,
        "unsolved": summary.get("failures"),
        **{k: summary.get(k) for k in ("mean", "median", "q1", "q3", "min", "max")},
    }


@dataclass
class CurveOutcome:
    """What ``grid-eval RUN_DIR --all-checkpoints`` computed and wrote."""

    points: list[CurvePoint]
    files: dict[str, Path]
    # The run's TO settings this evaluation changed (``--set to.KEY=VALUE``), by key.
    to_overrides: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """JSON summary."""
        return {
            "points": [p.row() for p in self.points],
            "to_overrides": self.to_overrides,
            "files": _files(self.files),
        }


@dataclass
class CompareOutcome:
    """What ``grid-eval --compare`` computed and wrote."""

    region: str
    groups: dict[str, list[Path]]
    curves: dict[str, list[list[CurvePoint]]]
    rows: list[dict[str, Any]]
    files: dict[str, Path]
    # The TO settings this comparison changed in every run (``--set to.KEY=VALUE``), by key.
    to_overrides: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """JSON summary."""
        return {
            "region": self.region,
            "groups": {g: [str(r) for r in runs] for g, runs in self.groups.items()},
            "evaluated": sum(
                1 for runs in self.curves.values() for points in runs for p in points if not p.cached
            ),
            "rows": self.rows,
            "to_overrides": self.to_overrides,
            "files": _files(self.files),
        }


# --------------------------------------------------------------------------------------------------
# One grid: of a configuration, of one checkpoint of a run


@dataclass
class ConfigGridOutcome:
    """What ``grid-eval CONFIG`` computed and wrote."""

    result: GridResult
    files: dict[str, Path]

    def record(self) -> dict[str, Any]:
        """JSON summary."""
        result = self.result
        return {
            "config": result.config_path,
            "system": result.system,
            "region": result.region,
            "warm_start": result.warm_start,
            "shape": [len(v) for v in result.axis_values],
            "horizon": result.horizon,
            "workers": result.workers,
            "wall_time_s": result.wall_time,
            "summary": result.summary,
            "files": _files(self.files),
        }


@dataclass
class RunGridOutcome:
    """What ``grid-eval RUN_DIR`` computed and wrote."""

    run_dir: Path
    region: str
    warm_start: str
    checkpoint: PolicyCheckpoint | None
    naive: GridResult | None
    naive_cached: bool
    policy: PolicyGrid | None
    improvement: dict[str, Any] | None
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)
    # With both warm starts: the policy's costs, the naive ones where the policy's failed.
    fallback: dict[str, Any] | None = None
    # The run's TO settings this evaluation changed (``--set to.KEY=VALUE``), by key.
    to_overrides: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """The JSON summary (also written as summary.json)."""
        main = self.policy.result if self.policy is not None else self.naive
        assert main is not None
        rollout = None
        if self.policy is not None:
            finite = self.policy.rollout_costs[np.isfinite(self.policy.rollout_costs)]
            rollout = {
                "mean": float(finite.mean()) if finite.size else None,
                "diverged": int((~np.isfinite(self.policy.rollout_costs)).sum()),
            }
        return {
            "run": str(self.run_dir),
            "system": main.system,
            "region": self.region,
            "warm_start": self.warm_start,
            "checkpoint": None if self.checkpoint is None else self.checkpoint.info(),
            "axes": list(main.axes),
            "shape": [len(v) for v in main.axis_values],
            "mesh": main.mesh,
            "fix": main.fix,
            "t0": main.t0,
            "horizon": main.horizon,
            "workers": main.workers,
            "naive": None if self.naive is None else self.naive.summary,
            "naive_cached": self.naive_cached,
            "policy": None if self.policy is None else self.policy.result.summary,
            "policy_with_fallback": self.fallback,
            "rollout": rollout,
            "improvement": self.improvement,
            "to_overrides": self.to_overrides,
            "files": _files(self.files),
        }


# --------------------------------------------------------------------------------------------------
# A checkpoint from a few initial states (``cacto evaluate``)


@dataclass
class EvaluateOutcome:
    """Per initial state: rollout cost, TO cost from the rollout, TO cost from the naive guess."""

    run_dir: Path
    checkpoint: PolicyCheckpoint
    system: str
    state_names: tuple[str, ...]
    initial_states: np.ndarray
    horizon: int
    rollout_costs: np.ndarray
    policy: list[SolveResult]
    naive: list[SolveResult]
    # Per initial state: policy against naive (comparison.outcome_of), computed with the solves.
    outcomes: list[str]
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)
    # The run's TO settings this evaluation changed (``--set to.KEY=VALUE``), by key.
    to_overrides: dict[str, Any] = field(default_factory=dict)

    def rows(self) -> list[dict[str, Any]]:
        """One row per initial state."""
        out = []
        for i, x0 in enumerate(self.initial_states):
            p, n = self.policy[i], self.naive[i]
            out.append(
                {
                    "index": i,
                    "x0": [float(v) for v in x0],
                    "rollout_cost": finite_or_none(self.rollout_costs[i]),
                    "to_policy_cost": finite_or_none(p.total_cost) if p.success else None,
                    "to_policy_status": p.status,
                    "to_naive_cost": finite_or_none(n.total_cost) if n.success else None,
                    "to_naive_status": n.status,
                    "outcome": self.outcomes[i],
                }
            )
        return out

    def record(self) -> dict[str, Any]:
        """JSON summary (also written as evaluate.json)."""
        rows = self.rows()

        def mean(key: str) -> float | None:
            values = [r[key] for r in rows if r[key] is not None]
            return float(np.mean(values)) if values else None

        return {
            "run": str(self.run_dir),
            "system": self.system,
            "checkpoint": self.checkpoint.info(),
            "state_names": list(self.state_names),
            "horizon": self.horizon,
            "mean": {k: mean(k) for k in ("rollout_cost", "to_policy_cost", "to_naive_cost")},
            "states": rows,
            "to_overrides": self.to_overrides,
            "files": _files(self.files),
        }
