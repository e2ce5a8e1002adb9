"""Matplotlib helpers shared by the evaluation figures: the Agg backend, saving, the cost landscape
under a plot, end-effector paths and the one heat-map layout of a region grid."""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cacto_cli.files import atomic_write_bytes

if TYPE_CHECKING:
    from cacto_cli.contracts import Cost, System
    from cacto_cli.evaluation.results import GridResult


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: str | Path) -> Path:
    """Lay out, save and close a figure; the file is replaced whole (two evaluations writing into one
    output directory leave one complete figure, never a mix)."""
    plt = pyplot()
    fig.tight_layout()
    target = Path(path)
    image = io.BytesIO()
    fig.savefig(image, format=target.suffix.lstrip(".") or "png")
    plt.close(fig)
    atomic_write_bytes(target, image.getvalue())
    return target


def end_effector_path(system: System, states: np.ndarray) -> np.ndarray:
    """End-effector positions p(x_t) for a trajectory (T, n) -> (T, 2), in one mapped call: the first
    two components of p (a 1-D p is drawn on the line y = 0)."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    mapped = system.end_effector.map(states.shape[0])
    positions = np.atleast_2d(np.asarray(mapped(states.T))).T
    if positions.shape[1] == 1:
        positions = np.hstack([positions, np.zeros_like(positions)])
    return positions[:, :2]


def draw_landscape(ax: Any, cost: Cost, xlim: tuple[float, float], ylim: tuple[float, float]) -> Any:
    """Filled contours of the position cost over the given box (if the cost provides a landscape)."""
    if cost.landscape is None:
        return None
    px, py = np.meshgrid(np.linspace(*xlim, 240), np.linspace(*ylim, 240))
    values = np.asarray(cost.landscape(px, py), dtype=float)
    # Obstacle penalties are orders of magnitude above the goal term: a log scale shows both.
    shaded = np.log1p(values - np.nanmin(values))
    return ax.contourf(px, py, shaded, levels=40, cmap="Greys", alpha=0.55)


def view_box(points: np.ndarray, base: tuple[float, float, float, float], margin: float = 1.0) -> tuple:
    """The (xlim, ylim) covering ``points`` (k, 2) and the box ``base`` = (x0, x1, y0, y1), widened."""
    # A failed solve's states may be NaN: the view covers the finite points only.
    points = np.vstack([points[np.all(np.isfinite(points), axis=1)], [base[0::2], base[1::2]]])
    lo = np.minimum(points.min(axis=0), base[0::2]) - margin
    hi = np.maximum(points.max(axis=0), base[1::2]) + margin
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def heat_map(fig: Any, ax: Any, values: np.ndarray, grid: GridResult, label: str, **style: Any) -> tuple:
    """Per-point ``values`` of a two-axis grid as an image with its colour bar; returns the extent."""
    xs, ys = grid.axis_values
    image_values = np.asarray(values).reshape(len(xs), len(ys)).T  # rows follow the second axis
    mesh = grid.mesh
    extent = (xs[0] - mesh / 2, xs[-1] + mesh / 2, ys[0] - mesh / 2, ys[-1] + mesh / 2)
    image = ax.imshow(
        np.ma.masked_invalid(image_values), origin="lower", extent=extent, interpolation="nearest", **style
    )
    fig.colorbar(image, ax=ax, label=label)
    return extent


def draw_cost(ax: Any, cost: Cost) -> None:
    """The cost's geometry (ellipses as outlines, the goal as a star, other markers labelled) and
    its own ``draw``, if any, on a matplotlib axis of the end effector's plane."""
    from matplotlib.patches import Ellipse as EllipsePatch

    from cacto_cli.contracts import Ellipse

    for shape in cost.geometry:
        if isinstance(shape, Ellipse):
            patch = EllipsePatch(shape.center, shape.width, shape.height, fill=False, edgecolor="black")
            patch.set_linewidth(1.2)
            ax.add_patch(patch)
        elif shape.label == "goal":
            ax.plot(
                *([v] for v in shape.position),
                marker="*",
                color="gold",
                markersize=14,
                markeredgecolor="black",
            )
        else:
            ax.plot(*([v] for v in shape.position), marker="o", color="black", markersize=5)
            ax.annotate(shape.label, shape.position, textcoords="offset points", xytext=(4, 4))
    if cost.draw is not None:
        cost.draw(ax)


def finish_heat_map(ax: Any, extent: tuple, grid: GridResult) -> None:
    """Obstacles (over the x, y plane), limits a metre beyond the grid, equal aspect, axis labels."""
    if tuple(grid.axes) == ("x", "y") and grid.cost is not None:
        draw_cost(ax, grid.cost)
    ax.set_xlim(extent[0] - 1, extent[1] + 1)
    ax.set_ylim(extent[2] - 1, extent[3] + 1)
    ax.set_aspect("equal")
    ax.set_xlabel(grid.axes[0])
    ax.set_ylabel(grid.axes[1])
