"""One checkpoint of a run on a region grid (SPEC §8): the policy and/or the naive warm start.

:func:`grid_eval_run` solves TO from every grid point with the warm start rolled out by a checkpoint's
actor (and/or the naive one) and writes tables, CSV, JSON and figures. :func:`naive_grid` and
:func:`policy_grid` go through the run's evaluation cache, so that the learning curves of
:mod:`cacto_cli.evaluation.curves` only solve what is new. The outcome is data
(:class:`~cacto_cli.evaluation.model.RunGridOutcome`); the files are written by
:mod:`~cacto_cli.evaluation.outputs` and :mod:`~cacto_cli.evaluation.figures`.
"""

from __future__ import annotations

import math
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from cacto_cli.evaluation.cache import GridCache, cache_key
from cacto_cli.evaluation.comparison import fallback_costs, fallback_summary, improvement, point_outcomes
from cacto_cli.evaluation.figures import plot_difference, plot_rollouts
from cacto_cli.evaluation.grid import (
    GridSpec,
    check_warm_start,
    evaluate_grid,
    overrides_tag,
    region_horizon,
    safe_name,
)
from cacto_cli.evaluation.model import RunGridOutcome
from cacto_cli.evaluation.outputs import write_comparison_csv, write_grid_outputs, write_json
from cacto_cli.evaluation.pool import LazyPool
from cacto_cli.evaluation.results import GridResult, PolicyGrid, finite_or_none
from cacto_cli.evaluation.warm_starts import PolicyWarmStart, single_threaded_torch
from cacto_cli.files import ensure_dir
from cacto_cli.learning.checkpoint import PolicyCheckpoint
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import resolve_workers


def naive_grid(
    run: RunDir, grid: GridSpec, pool: LazyPool, use_cache: bool = True
) -> tuple[GridResult, bool]:
    """The naive-warm-start grid of a run (cached once per run); returns (result, from cache)."""
    loaded = run.loaded
    cache = GridCache(run.cache_dir, loaded)
    key = cache_key(loaded, grid, "naive")
    entry = cache.read(key, "naive") if use_cache else None
    if entry is not None:
        return _with_overrides(cache.result(entry), run), True
    result = _with_overrides(
        evaluate_grid(loaded, grid, None, pool.workers, "naive", pool.progress, pool.get()), run
    )
    cache.write(key, "naive", result, {"checkpoint": None})
    return result, False


def _with_overrides(result: GridResult, run: RunDir) -> GridResult:
    """``result`` naming this call's TO overrides: a cached entry is found by the settings it was
    solved with, which other overrides (or none) may give too."""
    result.to_overrides = dict(run.to_overrides)
    return result


def policy_grid(
    run: RunDir, checkpoint: PolicyCheckpoint, grid: GridSpec, pool: LazyPool, use_cache: bool = True
) -> PolicyGrid:
    """The grid warm-started by the checkpoint's actor; ``use_cache=False`` always solves (and stores)."""
    loaded = run.loaded
    cache = GridCache(run.cache_dir, loaded)
    key = cache_key(loaded, grid, "policy", checkpoint.digest)
    entry = cache.read(key, checkpoint.name) if use_cache else None
    if entry is not None:
        costs = np.array([math.nan if c is None else float(c) for c in entry["rollout_costs"]])
        return PolicyGrid(_with_overrides(cache.result(entry), run), costs, None, True)
    spec = grid.check(loaded)
    horizon = region_horizon(loaded.system, spec.t0)
    t0_step = loaded.system.horizon - horizon
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    warm = PolicyWarmStart(checkpoint.actor, problem, t0_step, horizon)
    result = _with_overrides(
        evaluate_grid(loaded, grid, warm, pool.workers, "policy", pool.progress, pool.get()), run
    )
    costs = warm.costs()
    extra = {"checkpoint": checkpoint.info(), "rollout_costs": [finite_or_none(c) for c in costs]}
    cache.write(key, checkpoint.name, result, extra)
    return PolicyGrid(result, costs, warm.states, False)


def rollout_point_indices(count: int, wanted: int) -> list[int]:
    """``wanted`` grid indices spread evenly over ``count`` points (first and last included)."""
    if wanted <= 0 or count == 0:
        return []
    return sorted({round(float(v)) for v in np.linspace(0, count - 1, min(wanted, count))})


def grid_eval_run(
    run: RunDir,
    grid: GridSpec,
    warm_start: str = "policy",
    checkpoint: int | str | None = "latest",
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
    shared: LazyPool | None = None,
    time_plots: bool = False,
) -> RunGridOutcome:
    """Evaluate one checkpoint of a run on a grid; writes under ``RUN_DIR/eval/<checkpoint>/<region>/``.

    ``policy`` solves from the actor's rollouts, ``naive`` from x_init with zero controls (cached per
    run), ``both`` does both and counts per point where the policy found a lower cost. ``shared``: an
    open pool of this run's problem to solve on (left open); ``time_plots``: a time plot per grid
    point (``time/point_<i>.png``).
    """
    check_warm_start(warm_start)
    single_threaded_torch()
    loaded = run.loaded
    grid.check(loaded)
    count = resolve_workers(loaded.settings.executor, workers)
    chosen: PolicyCheckpoint | None = None
    if warm_start != "naive":
        run.require_checkpoints()
        chosen = run.load_policy(run.select(checkpoint))
    folder = "naive" if chosen is None else chosen.name
    name = f"{safe_name(grid.region)}{grid.tag}{overrides_tag(run.to_overrides)}"
    default_out = run.eval_dir / folder / name
    out = Path(out_dir) if out_dir is not None else default_out
    naive: GridResult | None = None
    naive_cached = False
    policy: PolicyGrid | None = None
    pool = shared or LazyPool(loaded.problem_spec, loaded.settings.executor, count, progress)
    with pool if shared is None else nullcontext(pool):
        if warm_start in ("naive", "both"):
            naive, naive_cached = naive_grid(run, grid, pool)
        if chosen is not None:
            policy = policy_grid(run, chosen, grid, pool, use_cache=False)
    gain = fallback = None
    if naive is not None and policy is not None:
        gain = improvement(naive, policy.result)
        fallback = fallback_summary(naive, policy.result)
    outcome = RunGridOutcome(
        run.path, grid.region, warm_start, chosen, naive, naive_cached, policy, gain, ensure_dir(out)
    )
    outcome.to_overrides = dict(run.to_overrides)
    outcome.fallback = fallback
    if naive is not None:
        for kind, path in write_grid_outputs(naive, out, "grid_naive").items():
            outcome.files[f"naive_{kind}"] = path
    if policy is not None and chosen is not None:
        for kind, path in write_grid_outputs(policy.result, out, "grid_policy").items():
            outcome.files[f"policy_{kind}"] = path
        picks = rollout_point_indices(policy.result.points, loaded.settings.evaluation.rollout_points)
        if picks and policy.rollout_states is not None and policy.result.solutions is not None:
            items = [
                (
                    policy.result.initial_states[i],
                    policy.rollout_states[i],
                    policy.result.solutions[i][0],
                    float(policy.rollout_costs[i]),
                    float(policy.result.costs[i]),
                )
                for i in picks
            ]
            title = f"{loaded.system.name} / {grid.region}: policy rollouts and TO from them ({chosen.name})"
            outcome.files["trajectories_png"] = plot_rollouts(loaded, items, out / "trajectories.png", title)
        if time_plots:
            from cacto_cli.visuals.time_plots import grid_time_plots

            problem = OptimalControlProblem(loaded.system, loaded.cost)
            outcome.files.update(grid_time_plots(loaded.system, problem, chosen.critic, chosen.actor,
                                                 policy.result, naive, out, chosen.name))  # fmt: skip
    if naive is not None and policy is not None:
        outcomes = point_outcomes(naive, policy.result)
        with_fallback, _from_naive = fallback_costs(naive, policy.result)
        outcome.files["comparison_csv"] = write_comparison_csv(
            out / "comparison.csv", naive, policy, outcomes, with_fallback
        )
        outcome.files["difference_png"] = plot_difference(
            naive, policy.result, outcomes, out / "difference.png"
        )
    # The summary lists itself among the files, so its path is recorded before it is written.
    outcome.files["summary_json"] = out / "summary.json"
    write_json(out / "summary.json", outcome.record())
    return outcome
