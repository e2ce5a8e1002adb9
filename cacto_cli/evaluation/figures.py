"""The figures of cacto: a TO trajectory, a region grid's cost heat map, policy rollouts and the TO
solutions from them, the per-point difference policy − naive, learning curves, the multi-run
comparison (the paper's Fig. 5). Files only; the 1-D toy problem's figures are in
:mod:`cacto_cli.evaluation.toy_figures`.

The cost plugin provides the background (``cost.landscape``) and the obstacles and goal
(``cost.geometry``, and ``cost.draw`` for anything else) when it can;
:mod:`cacto_cli.evaluation.plotting` has the shared pieces.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cacto_cli.evaluation.plotting import (
    draw_cost,
    draw_landscape,
    end_effector_path,
    finish_heat_map,
    heat_map,
    pyplot,
    save,
    view_box,
)

if TYPE_CHECKING:
    from cacto_cli.config import LoadedConfig
    from cacto_cli.evaluation.model import CurvePoint
    from cacto_cli.evaluation.results import GridResult


def plot_trajectory(
    loaded: LoadedConfig, states: np.ndarray, path: str | Path, title: str | None = None
) -> Path:
    """The end-effector path of one solution on the cost landscape with the obstacles; saves a PNG."""
    plt = pyplot()
    system, cost = loaded.system, loaded.cost
    positions = end_effector_path(system, states)
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    if system.n == 1:
        # A 1-D system: the landscape is a curve over x and the trajectory a path along it.
        lo, hi = float(system.sampling_low[0]), float(system.sampling_high[0])
        xs = np.linspace(min(lo, positions[:, 0].min()), max(hi, positions[:, 0].max()), 400)
        if cost.landscape is not None:
            ax.plot(xs, np.asarray(cost.landscape(xs, np.zeros_like(xs))), color="0.4", label="state cost")
            on_curve = np.asarray(cost.landscape(positions[:, 0], np.zeros(len(positions))))
        else:
            on_curve = np.zeros(len(positions))
        ax.plot(positions[:, 0], on_curve, ".-", color="tab:blue", markersize=3, label="trajectory")
        ax.plot(positions[0, 0], on_curve[0], "o", color="tab:green", label="start")
        ax.set_xlabel(system.state_names[0])
        ax.set_ylabel("cost")
        ax.legend(loc="best")
    else:
        base = (
            float(system.sampling_low[0]),
            float(system.sampling_high[0]),
            float(system.sampling_low[1]),
            float(system.sampling_high[1]),
        )
        xlim, ylim = view_box(positions, base)
        draw_landscape(ax, cost, xlim, ylim)
        draw_cost(ax, cost)
        ax.plot(positions[:, 0], positions[:, 1], "-", color="tab:blue", linewidth=1.6, label="trajectory")
        ax.plot(positions[0, 0], positions[0, 1], "o", color="tab:green", label="start")
        ax.plot(positions[-1, 0], positions[-1, 1], "s", color="tab:red", label="end")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("p_x")
        ax.set_ylabel("p_y")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"{system.name}: TO solution")
    return save(fig, path)


def plot_grid(result: GridResult, path: str | Path) -> Path:
    """Heat map of the per-point optimal cost over the region (failures marked); saves a PNG."""
    plt = pyplot()
    costs = np.where(result.successes, result.costs, np.nan)
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    title = (
        f"{result.system} / {result.region}: {result.warm_start} warm start, "
        f"mean {result.summary['mean']:.4g}"
        if result.summary["mean"] is not None
        else f"{result.system} / {result.region}: no point solved"
    )
    if len(result.axes) == 1:
        values = result.axis_values[0]
        ax.plot(values, costs, "o-", color="tab:blue", markersize=3)
        failed = ~result.successes
        if failed.any():
            ax.plot(values[failed], np.zeros(failed.sum()), "x", color="tab:red", label="failed")
            ax.legend()
        ax.set_xlabel(result.axes[0])
        ax.set_ylabel("optimal cost")
    else:
        extent = heat_map(fig, ax, costs, result, "optimal cost", cmap="viridis")
        xs, ys = result.axis_values
        failed = ~result.successes.reshape(len(xs), len(ys))
        if failed.any():
            fx, fy = np.meshgrid(xs, ys, indexing="ij")
            ax.plot(fx[failed], fy[failed], "x", color="tab:red", markersize=6, label="failed")
            ax.legend(loc="upper right", fontsize=8)
        finish_heat_map(ax, extent, result)
    ax.set_title(title, fontsize=10)
    return save(fig, path)


# (x0, rollout states, optimized states, rollout cost, optimized cost); optimized may be None.
RolloutItem = tuple[np.ndarray, np.ndarray, np.ndarray | None, float, float]


def _fmt(value: float) -> str:
    return f"{value:.4g}" if np.isfinite(value) else "n/a"


def _finite_rows(positions: np.ndarray) -> np.ndarray:
    return positions[np.all(np.isfinite(positions), axis=1)]


def _style_key(ax: Any, with_naive: bool) -> None:
    """Legend entries for the line styles (colours stand for the starts)."""
    ax.plot([], [], "--", color="black", linewidth=1.1, label="policy rollout")
    ax.plot([], [], "-", color="black", linewidth=1.8, label="TO from the rollout")
    if with_naive:
        ax.plot([], [], ":", color="black", linewidth=1.1, label="TO from the naive guess")


def plot_rollouts(
    loaded: LoadedConfig,
    items: Sequence[RolloutItem],
    path: str | Path,
    title: str,
    naive: Sequence[np.ndarray | None] | None = None,
) -> Path:
    """Policy rollouts (dashed) and the TO solutions warm-started by them (solid), one colour per start.

    Planar systems: end-effector paths over the cost landscape with the obstacles and the goal. 1-D
    systems: the state against time. ``naive`` optionally adds the naive-warm-start solutions (dotted).
    """
    plt = pyplot()
    system, cost = loaded.system, loaded.cost
    colours = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(8, 6.5) if system.n > 1 else (8, 5), dpi=110)
    naive = list(naive) if naive is not None else [None] * len(items)
    if system.n == 1:
        for k, ((x0, rollout, optimized, c_roll, c_opt), other) in enumerate(zip(items, naive, strict=True)):
            times = system.dt * np.arange(len(rollout))
            colour = colours(k % 10)
            ax.plot(times, rollout[:, 0], "--", color=colour, linewidth=1.1)
            if optimized is not None:
                ax.plot(times, optimized[:, 0], "-", color=colour, linewidth=1.8)
            if other is not None:
                ax.plot(times, other[:, 0], ":", color=colour, linewidth=1.1)
            label = f"x0={x0[0]:g}: rollout {_fmt(c_roll)} → TO {_fmt(c_opt)}"
            ax.plot([], [], "-", color=colour, label=label)
        _style_key(ax, any(o is not None for o in naive))
        ax.set_xlabel("t [s]")
        ax.set_ylabel(system.state_names[0])
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7)
    else:
        paths = []
        for x0, rollout, optimized, c_roll, c_opt in items:
            paths.append(
                (
                    end_effector_path(system, x0[None, :])[0],
                    _finite_rows(end_effector_path(system, rollout)),
                    None if optimized is None else _finite_rows(end_effector_path(system, optimized)),
                    c_roll,
                    c_opt,
                )
            )
        others = [None if s is None else _finite_rows(end_effector_path(system, s)) for s in naive]
        lo = np.array([float(system.sampling_low[0]), float(system.sampling_low[1])])
        hi = np.array([float(system.sampling_high[0]), float(system.sampling_high[1])])
        # The view: the sampling box, widened to what the solutions reach (rollouts may fly off).
        reached = [p[2] for p in paths if p[2] is not None] + [p[0][None, :] for p in paths]
        stacked = np.vstack(reached)
        lo, hi = np.minimum(lo, stacked.min(axis=0)) - 1.0, np.maximum(hi, stacked.max(axis=0)) + 1.0
        xlim, ylim = (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))
        draw_landscape(ax, cost, xlim, ylim)
        draw_cost(ax, cost)
        for k, ((start, rollout, optimized, c_roll, c_opt), other) in enumerate(
            zip(paths, others, strict=True)
        ):
            colour = colours(k % 10)
            if len(rollout):
                ax.plot(rollout[:, 0], rollout[:, 1], "--", color=colour, linewidth=1.1)
            if optimized is not None:
                ax.plot(optimized[:, 0], optimized[:, 1], "-", color=colour, linewidth=1.8)
            if other is not None:
                ax.plot(other[:, 0], other[:, 1], ":", color=colour, linewidth=1.1)
            ax.plot(start[0], start[1], "o", color=colour, markeredgecolor="black", markersize=6)
            ax.plot([], [], "-", color=colour, label=f"rollout {_fmt(c_roll)} → TO {_fmt(c_opt)}")
        _style_key(ax, any(o is not None for o in others))
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("p_x")
        ax.set_ylabel("p_y")
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    ax.set_title(title, fontsize=10)
    return save(fig, path)


def plot_difference(naive: GridResult, policy: GridResult, outcomes: Sequence[str], path: str | Path) -> Path:
    """Heat map of the per-point cost difference policy − naive (blue: the policy found lower costs).

    Points whose ``outcomes`` entry is ``same`` (equal up to round-off) show as 0; failures are blank.
    """
    plt = pyplot()
    ok = naive.successes & policy.successes & np.isfinite(naive.costs) & np.isfinite(policy.costs)
    same = np.array([o == "same" for o in outcomes], dtype=bool)
    diff = np.where(ok, np.where(same, 0.0, policy.costs - naive.costs), np.nan)
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    title = f"{policy.system} / {policy.region}: TO cost with policy − naive warm start"
    if len(policy.axes) == 1:
        values = policy.axis_values[0]
        ax.axhline(0.0, color="0.5", linewidth=0.8)
        ax.plot(values, diff, "o-", color="tab:blue", markersize=3)
        ax.set_xlabel(policy.axes[0])
        ax.set_ylabel("cost difference")
    else:
        finite = diff[np.isfinite(diff)]
        bound = float(np.max(np.abs(finite))) if finite.size and np.max(np.abs(finite)) > 0 else 1.0
        style = {"cmap": "coolwarm", "vmin": -bound, "vmax": bound}
        extent = heat_map(fig, ax, diff, policy, "policy − naive", **style)
        finish_heat_map(ax, extent, policy)
    ax.set_title(title, fontsize=10)
    return save(fig, path)


def plot_learning_curve(points: Sequence[CurvePoint], path: str | Path, title: str) -> Path:
    """Region mean cost against TO episodes: with the naive cost where the policy failed (the main
    line) and over the solved points only (dashed); the naive warm start as the 0-episode point and a
    line."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
    naive = [p for p in points if p.warm_start == "naive" and p.summary.get("mean") is not None]
    policy = sorted((p for p in points if p.warm_start == "policy"), key=lambda p: (p.to_episodes, p.updates))
    if naive:
        ax.axhline(
            naive[0].summary["mean"], color="0.4", linestyle="--", linewidth=1.0, label="naive warm start"
        )
    start = [(0, float(naive[0].summary["mean"]))] if naive else []
    with_fallback = [(p, (p.fallback or {}).get("mean")) for p in policy]
    solved_only = [(p, p.summary.get("mean")) for p in policy]
    for values, style, width, label in (
        (with_fallback, "-", 1.6, "policy warm start, naive where it failed (last checkpoint per count)"),
        (solved_only, "--", 1.0, "policy warm start, solved points only"),
    ):
        last = {p.to_episodes: float(v) for p, v in values if v is not None}
        line = start + sorted(last.items())
        if line:
            ax.plot(
                [e for e, _ in line],
                [v for _, v in line],
                style,
                color="tab:blue",
                linewidth=width,
                label=label,
            )
    shown = [(p.to_episodes, float(v)) for p, v in with_fallback if v is not None]
    if shown:
        ax.plot(
            [e for e, _ in shown],
            [v for _, v in shown],
            "o",
            color="tab:blue",
            markersize=4,
            label="checkpoints",
        )
    if naive:
        ax.plot([0], [naive[0].summary["mean"]], "s", color="0.4", markersize=6)
    ax.set_xlabel("TO episodes")
    ax.set_ylabel("mean optimal cost over the region\n(policy warm start, naive where it failed)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title, fontsize=10)
    return save(fig, path)


def plot_compare(
    rows: Sequence[Mapping[str, Any]],
    path: str | Path,
    title: str,
    reference_lines: Mapping[str, float] | None = None,
) -> Path:
    """The paper's Fig. 5: per group the median across runs of the mean with fallback (the naive cost
    where the policy failed), shaded between the quartiles; the median over solved points dotted.

    ``reference_lines``: horizontal dashed lines by label, e.g. {"naive": 92.2}.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
    colours = plt.get_cmap("tab10")
    groups = list(dict.fromkeys(row["group"] for row in rows))
    for k, group in enumerate(groups):
        mine = [row for row in rows if row["group"] == group]
        colour = colours(k % 10)
        runs = max(row["runs"] for row in mine)
        main = [row for row in mine if row.get("fallback_median") is not None]
        xs = np.array([row["to_episodes"] for row in main], dtype=float)
        ax.plot(
            xs,
            [row["fallback_median"] for row in main],
            "o-",
            color=colour,
            markersize=3,
            label=f"{group} ({runs} runs)",
        )
        ax.fill_between(
            xs,
            [row["fallback_q1"] for row in main],
            [row["fallback_q3"] for row in main],
            color=colour,
            alpha=0.25,
        )
        solved = [row for row in mine if row.get("median") is not None]
        ax.plot(
            [row["to_episodes"] for row in solved],
            [row["median"] for row in solved],
            ":",
            color=colour,
            linewidth=1.0,
        )
    if groups:
        ax.plot([], [], ":", color="0.2", linewidth=1.0, label="median over solved points only")
    for k, (label, value) in enumerate((reference_lines or {}).items()):
        ax.axhline(value, color="0.3", linestyle=("--", ":", "-.")[k % 3], linewidth=1.0, label=label)
    ax.set_xlabel("TO episodes")
    ax.set_ylabel(
        "mean optimal cost over the region, median across runs\n(policy warm start, naive where it failed)"
    )
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title, fontsize=10)
    return save(fig, path)
