"""Time plots of trajectories: each state component x_i(t), each control u_j(t) with its limits, the
running cost l(x_t, u_t), and the critic's V(x_t, t) beside the cost-to-go that actually followed."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from cacto_cli.contracts import System
from cacto_cli.evaluation.results import GridResult
from cacto_cli.files import ensure_dir
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import SolveResult

STYLES = {"policy rollout": "-", "TO from the policy": "--", "TO from the naive guess": ":"}


def cost_to_go(problem: OptimalControlProblem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Σ_{k>=t} l(x_k, u_k) + l_T(x_H) at every node t (H+1,)."""
    with np.errstate(all="ignore"):
        nodes = np.asarray(problem.trajectory_costs(states, controls), dtype=float)
    return np.cumsum(nodes[::-1])[::-1]


def critic_values(critic: Critic, states: np.ndarray, t0: float, dt: float) -> np.ndarray:
    """V(x_t, t0 + t·dt) along a trajectory (H+1,)."""
    times = t0 + dt * np.arange(len(states))
    x_aug = torch.as_tensor(np.column_stack([states, times]), dtype=torch.float32)
    with torch.no_grad():
        return critic(x_aug).double().numpy().ravel()


def plot_time_series(
    system: System,
    problem: OptimalControlProblem,
    trajectories: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: Path,
    title: str,
    critic: Critic | None = None,
    t0_step: int = 0,
) -> Path:
    """One figure: a panel per state component and per control, the running cost and V (critic and
    realized cost-to-go) against time, one line style per trajectory (label → (states, controls))."""
    from cacto_cli.evaluation.plotting import pyplot, save

    plt = pyplot()
    n, m, dt = system.n, system.m, system.dt
    panels = n + m + 2
    columns = min(4, panels)
    rows = math.ceil(panels / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.4 * columns, 2.5 * rows), squeeze=False)
    flat = list(axes.ravel())
    t0 = t0_step * dt
    for label, (states, controls) in trajectories.items():
        style = STYLES.get(label, "-")
        t_nodes = t0 + dt * np.arange(len(states))
        t_steps = t_nodes[:-1]
        for i in range(n):
            flat[i].plot(t_nodes, states[:, i], style, label=label)
        for j in range(m):
            flat[n + j].plot(t_steps, controls[:, j], style, label=label)
        with np.errstate(all="ignore"):
            running = np.asarray(problem.running_costs(states[:-1], controls), dtype=float)
        flat[n + m].plot(t_steps, running, style, label=label)
        value_ax = flat[n + m + 1]
        value_ax.plot(t_nodes, cost_to_go(problem, states, controls), style, label=f"{label}: cost-to-go")
        if critic is not None and label == "policy rollout":
            value_ax.plot(t_nodes, critic_values(critic, states, t0, dt), style, color="black", linewidth=0.9,
                          label="critic V(x, t)")  # fmt: skip
    for i, name in enumerate(system.state_names):
        flat[i].set_title(name, fontsize=9)
    for j, name in enumerate(system.control_names):
        ax = flat[n + j]
        limit = float(system.control_max[j])
        for bound in (-limit, limit):
            ax.axhline(bound, color="crimson", linewidth=0.8, linestyle="-.")
        ax.set_title(f"{name} (limits ±{limit:g})", fontsize=9)
    flat[n + m].set_title("running cost l(x, u)", fontsize=9)
    flat[n + m + 1].set_title("V along the trajectory", fontsize=9)
    flat[n + m + 1].legend(fontsize=6)
    flat[0].legend(fontsize=6)
    for ax in flat[:panels]:
        ax.set_xlabel("t [s]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in flat[panels:]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=10)
    return save(fig, path)


def evaluation_time_plots(
    system: System,
    problem: OptimalControlProblem,
    critic: Critic | None,
    rollout_states: np.ndarray,
    rollout_controls: np.ndarray,
    policy: Sequence[SolveResult],
    naive: Sequence[SolveResult],
    out_dir: Path,
    name: str,
) -> dict[str, Path]:
    """``time/x0_<i>.png`` for each initial state of ``cacto evaluate``: the rollout and both solves."""
    files = {}
    folder = ensure_dir(out_dir / "time")
    for i in range(len(rollout_states)):
        trajectories = {"policy rollout": (rollout_states[i], rollout_controls[i])}
        for label, result in (("TO from the policy", policy[i]), ("TO from the naive guess", naive[i])):
            if result.success:
                trajectories[label] = (result.states, result.controls)
        start = ", ".join(f"{v:g}" for v in rollout_states[i][0])
        files[f"time_png_{i}"] = plot_time_series(
            system, problem, trajectories, folder / f"x0_{i}.png", f"{system.name} from ({start}), {name}",
            critic,
        )  # fmt: skip
    return files


def grid_time_plots(
    system: System,
    problem: OptimalControlProblem,
    critic: Critic | None,
    actor: Actor,
    policy: GridResult,
    naive: GridResult | None,
    out_dir: Path,
    name: str,
) -> dict[str, Path]:
    """``time/point_<i>.png`` for every cell of a grid evaluation (``grid-eval --time-plots``): the
    policy's rollout (rolled out again, in one batch), TO from it and, when solved here, from naive."""
    from cacto_cli.evaluation.warm_starts import PolicyWarmStart

    t0_step = system.horizon - policy.horizon
    warm = PolicyWarmStart(actor, problem, t0_step, policy.horizon)
    states, controls = warm(policy.initial_states)
    folder = ensure_dir(out_dir / "time")
    files = {}
    for i in range(policy.points):
        trajectories = {"policy rollout": (states[i], controls[i])}
        if policy.solutions is not None and policy.successes[i]:
            trajectories["TO from the policy"] = policy.solutions[i]
        if naive is not None and naive.solutions is not None and naive.successes[i]:
            trajectories["TO from the naive guess"] = naive.solutions[i]
        start = ", ".join(f"{v:g}" for v in policy.initial_states[i])
        files[f"time_png_{i}"] = plot_time_series(
            system, problem, trajectories, folder / f"point_{i}.png",
            f"{system.name} / {policy.region} point {i} ({start}), {name}", critic, t0_step,
        )  # fmt: skip
    return files
