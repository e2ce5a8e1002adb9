"""Figures over the cost landscape: a TO trajectory, and a region grid's per-point cost heat map.

Matplotlib runs with the Agg backend (files only, no display needed). The cost plugin provides the
background (``cost.landscape``) and the obstacles and goal (``cost.draw``) when it can.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from cacto_cli.config import LoadedConfig
    from cacto_cli.evaluation.grid import GridResult


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def end_effector_path(system: Any, states: np.ndarray) -> np.ndarray:
    """End-effector positions p(x_t) for a trajectory (T, n) -> (T, 2), in one mapped call."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    mapped = system.end_effector.map(states.shape[0])
    return np.asarray(mapped(states.T)).T


def draw_landscape(ax: Any, cost: Any, xlim: tuple[float, float], ylim: tuple[float, float]) -> Any:
    """Filled contours of the position cost over the given box (if the cost provides a landscape)."""
    if cost.landscape is None:
        return None
    px, py = np.meshgrid(np.linspace(*xlim, 240), np.linspace(*ylim, 240))
    values = np.asarray(cost.landscape(px, py), dtype=float)
    # Obstacle penalties are orders of magnitude above the goal term: a log scale shows both.
    shaded = np.log1p(values - np.nanmin(values))
    return ax.contourf(px, py, shaded, levels=40, cmap="Greys", alpha=0.55)


def _box(points: np.ndarray, base: tuple[float, float, float, float], margin: float = 1.0) -> tuple:
    # A failed solve's states may be NaN: the view covers the finite points only.
    points = np.vstack([points[np.all(np.isfinite(points), axis=1)], [base[0::2], base[1::2]]])
    lo = np.minimum(points.min(axis=0), base[0::2]) - margin
    hi = np.maximum(points.max(axis=0), base[1::2]) + margin
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def plot_trajectory(
    loaded: LoadedConfig, states: np.ndarray, path: str | Path, title: str | None = None
) -> Path:
    """The end-effector path of one solution on the cost landscape with the obstacles; saves a PNG."""
    plt = _pyplot()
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
        xlim, ylim = _box(positions, base)
        draw_landscape(ax, cost, xlim, ylim)
        if cost.draw is not None:
            cost.draw(ax)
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
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_grid(result: GridResult, path: str | Path) -> Path:
    """Heat map of the per-point optimal cost over the region (failures hatched); saves a PNG."""
    plt = _pyplot()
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
        xs, ys = result.axis_values
        grid = costs.reshape(len(xs), len(ys)).T  # rows follow the second axis
        mesh = result.mesh
        extent = (xs[0] - mesh / 2, xs[-1] + mesh / 2, ys[0] - mesh / 2, ys[-1] + mesh / 2)
        image = ax.imshow(
            np.ma.masked_invalid(grid), origin="lower", extent=extent, cmap="viridis", interpolation="nearest"
        )
        fig.colorbar(image, ax=ax, label="optimal cost")
        failed = ~result.successes.reshape(len(xs), len(ys))
        if failed.any():
            fx, fy = np.meshgrid(xs, ys, indexing="ij")
            ax.plot(fx[failed], fy[failed], "x", color="tab:red", markersize=6, label="failed")
            ax.legend(loc="upper right", fontsize=8)
        if tuple(result.axes) == ("x", "y") and result.cost.draw is not None:
            result.cost.draw(ax)
        ax.set_xlim(extent[0] - 1, extent[1] + 1)
        ax.set_ylim(extent[2] - 1, extent[3] + 1)
        ax.set_aspect("equal")
        ax.set_xlabel(result.axes[0])
        ax.set_ylabel(result.axes[1])
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
