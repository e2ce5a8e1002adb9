"""``cacto evaluate``: a checkpoint's policy from a few initial states (SPEC §8).

From each initial state (t = 0, full horizon): the cost of the pure policy rollout, of TO warm-started
by it, and of TO from the naive warm start; a table, CSV/JSON and a trajectory plot. For a 1-D system
also the paper's toy-problem figures over a fine x grid: the critic V(x, 0) against the TO cost-to-go,
the critic's ∂V/∂x against the DDP V_x(0), and the policy π(x, 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cacto_cli.config import LoadedConfig
from cacto_cli.contracts import System
from cacto_cli.errors import InvalidArgument, UserInputError
from cacto_cli.evaluation.comparison import outcome_of
from cacto_cli.evaluation.figures import plot_rollouts
from cacto_cli.evaluation.grid import overrides_tag
from cacto_cli.evaluation.model import EvaluateOutcome
from cacto_cli.evaluation.outputs import write_columns_csv, write_evaluate_csv, write_json
from cacto_cli.evaluation.toy_figures import plot_toy_gradient, plot_toy_policy, plot_toy_value
from cacto_cli.evaluation.warm_starts import PolicyWarmStart, rollout_costs, single_threaded_torch
from cacto_cli.files import ensure_dir
from cacto_cli.learning.networks import value_and_state_gradient
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import resolve_workers
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor import Executor, make_executor
from cacto_cli.to.tasks import OCPTask

TOY_GRID_POINTS = 101


def _initial_states(x0: Sequence[np.ndarray] | None, system: System) -> np.ndarray:
    if x0 is not None and len(x0):
        states = np.asarray(np.stack([np.asarray(x, dtype=float).reshape(-1) for x in x0]))
        if states.shape[1] != system.n:
            raise UserInputError(f"initial states must have {system.n} components, got {states.shape[1]}")
        return states
    if system.evaluation_states is None or len(system.evaluation_states) == 0:
        message = f"system {system.name!r} has no configured evaluation states; give the initial states"
        raise InvalidArgument("x0", message)
    return np.asarray(system.evaluation_states, dtype=float).reshape(-1, system.n)


def _solve_pair(
    pool: Executor, states: np.ndarray, warm: PolicyWarmStart, horizon: int, label: str, with_vx: bool
) -> tuple[list[SolveResult], list[SolveResult]]:
    rollout_states, rollout_controls = warm(states)
    policy_tasks = [
        OCPTask(x, horizon, rollout_states[i], rollout_controls[i], point=i) for i, x in enumerate(states)
    ]
    naive_tasks = [OCPTask(x, horizon, point=i) for i, x in enumerate(states)]
    policy = pool.solve_all(policy_tasks, value_gradients=with_vx, label=f"{label} (policy)")
    naive = pool.solve_all(naive_tasks, value_gradients=with_vx, label=f"{label} (naive)")
    return policy, naive


def _costs(results: Sequence[SolveResult]) -> np.ndarray:
    return np.array([r.total_cost if r.success else math.nan for r in results])


def _vx0(results: Sequence[SolveResult]) -> np.ndarray:
    return np.array(
        [r.value_gradient[0, 0] if r.success and r.value_gradient is not None else math.nan for r in results]
    )


def _u0(results: Sequence[SolveResult]) -> np.ndarray:
    return np.array([r.controls[0, 0] if r.success else math.nan for r in results])


def toy_figures(
    outcome: EvaluateOutcome,
    loaded: LoadedConfig,
    pool: Executor,
    warm: PolicyWarmStart,
    points: int = TOY_GRID_POINTS,
) -> dict[str, Path]:
    """The 1-D figures (value.png, value_gradient.png, policy.png) and their data (toy.csv)."""
    system = loaded.system
    xs = np.linspace(float(system.sampling_low[0]), float(system.sampling_high[0]), points)
    policy, naive = _solve_pair(pool, xs[:, None], warm, system.horizon, "toy grid", with_vx=True)
    x_aug = torch.as_tensor(np.column_stack([xs, np.zeros_like(xs)]), dtype=torch.float32)
    values, grads = value_and_state_gradient(outcome.checkpoint.critic, x_aug, create_graph=False)
    with torch.no_grad():
        actions = outcome.checkpoint.actor(x_aug)
    critic_v = values.double().numpy()
    critic_vx = grads[:, 0].double().numpy()
    actor_u = actions[:, 0].double().numpy()
    name = outcome.checkpoint.name
    out = outcome.out_dir
    files = {
        "value_png": plot_toy_value(
            xs,
            critic_v,
            _costs(naive),
            _costs(policy),
            out / "value.png",
            f"{system.name}: V at t = 0 ({name})",
        ),
        "value_gradient_png": plot_toy_gradient(
            xs,
            critic_vx,
            _vx0(naive),
            _vx0(policy),
            out / "value_gradient.png",
            f"{system.name}: V_x at t = 0 ({name})",
        ),
        "policy_png": plot_toy_policy(
            xs,
            actor_u,
            _u0(naive),
            _u0(policy),
            out / "policy.png",
            f"{system.name}: policy at t = 0 ({name})",
        ),
    }
    columns = {
        "x": xs,
        "critic_value": critic_v,
        "to_naive_cost": _costs(naive),
        "to_policy_cost": _costs(policy),
        "critic_value_gradient": critic_vx,
        "ddp_vx_naive": _vx0(naive),
        "ddp_vx_policy": _vx0(policy),
        "actor_u": actor_u,
        "to_naive_u0": _u0(naive),
        "to_policy_u0": _u0(policy),
    }
    files["toy_csv"] = write_columns_csv(out / "toy.csv", columns)
    return files


def evaluate_run(
    run: RunDir,
    checkpoint: int | str | None = "latest",
    x0: Sequence[np.ndarray] | None = None,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: str = "auto",
    toy_points: int = TOY_GRID_POINTS,
) -> EvaluateOutcome:
    """Evaluate a checkpoint's policy from the configured (or given) initial states; write the outputs.

    The default output folder is ``RUN_DIR/eval/<checkpoint>/evaluate/`` (``evaluate_to.KEY=VALUE/``
    with TO settings overridden, :meth:`RunDir.use_overrides`).
    """
    single_threaded_torch()
    loaded = run.loaded
    system = loaded.system
    states = _initial_states(x0, system)
    count = resolve_workers(loaded.settings.executor, workers)
    run.require_checkpoints()
    chosen = run.load_policy(run.select(checkpoint))
    default_out = run.eval_dir / chosen.name / f"evaluate{overrides_tag(run.to_overrides)}"
    out = ensure_dir(Path(out_dir) if out_dir is not None else default_out)
    problem = OptimalControlProblem(system, loaded.cost)
    horizon = system.horizon
    warm = PolicyWarmStart(chosen.actor, problem, 0, horizon)
    with make_executor(loaded.problem_spec, loaded.settings.executor, count, progress) as pool:
        policy, naive = _solve_pair(pool, states, warm, horizon, "evaluate", with_vx=False)
        assert warm.states is not None and warm.controls is not None
        # Kept now: the toy figures roll the policy out again, over their own grid, with ``warm``.
        rollout_states, rollout_controls = warm.states, warm.controls
        costs = rollout_costs(problem, rollout_states, rollout_controls)
        outcome = EvaluateOutcome(
            run.path,
            chosen,
            system.name,
            tuple(system.state_names),
            states,
            horizon,
            costs,
            policy,
            naive,
            [
                outcome_of(n.total_cost, n.success, p.total_cost, p.success)
                for p, n in zip(policy, naive, strict=True)
            ],
            out,
            to_overrides=dict(run.to_overrides),
        )
        if system.n == 1:
            outcome.files.update(toy_figures(outcome, loaded, pool, warm, toy_points))
    items = [
        (
            states[i],
            rollout_states[i],
            policy[i].states if policy[i].success else None,
            costs[i],
            policy[i].total_cost,
        )
        for i in range(len(states))
    ]
    naive_states = [r.states if r.success else None for r in naive]
    title = f"{system.name}: policy rollouts, TO from them and from the naive guess ({chosen.name})"
    outcome.files["trajectories_png"] = plot_rollouts(
        loaded, items, out / "trajectories.png", title, naive_states
    )
    from cacto_cli.visuals.time_plots import evaluation_time_plots

    time_plots = evaluation_time_plots(
        system, problem, chosen.critic, rollout_states, rollout_controls, policy, naive, out, chosen.name
    )
    outcome.files.update(time_plots)
    outcome.files["csv"] = write_evaluate_csv(out / "evaluate.csv", system.state_names, outcome.rows())
    # The JSON summary lists itself among the files, so its path is recorded before it is written.
    outcome.files["json"] = out / "evaluate.json"
    write_json(outcome.files["json"], outcome.record())
    from cacto_cli.tracking import log_figures

    log_figures(run.path, list(outcome.files.values()), chosen.updates)  # the run's tracker, if any
    return outcome
