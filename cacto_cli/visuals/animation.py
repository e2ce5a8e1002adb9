"""Animated rollouts in the plane: panels side by side (the policy's rollout, the TO solution), each
with the system drawn at every frame, its path so far, the cost's geometry, the time and the running
cost accumulated so far; written as a GIF (imageio with Pillow) and, where ffmpeg exists, an MP4."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.contracts import Cost, Ellipse, Marker
from cacto_cli.errors import UserInputError
from cacto_cli.files import atomic_write_bytes
from cacto_cli.visuals.drawing import PointTrack

VISUALS_EXTRA = 'pip install "cacto[visuals]"'
DEFAULT_MAX_FRAMES = 80
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink")


@dataclass(frozen=True)
class Panel:
    """One side of the animation: a title and, per trajectory, its points and running costs (T−1,)."""

    title: str
    tracks: Sequence[PointTrack]
    running_costs: Sequence[np.ndarray]
    note: str = ""  # e.g. why a trajectory is missing (a failed solve)


def frame_indices(steps: int, max_frames: int) -> np.ndarray:
    """Up to ``max_frames`` state indices spread evenly over 0 … steps−1, first and last included."""
    count = max(2, min(steps, max_frames))
    return np.unique(np.linspace(0, steps - 1, count).round().astype(int))


def _view(panels: Sequence[Panel], cost: Cost | None) -> tuple[tuple[float, float], tuple[float, float]]:
    lows, highs = [], []
    for panel in panels:
        for tr in panel.tracks:
            lo, hi = tr.bounds()
            lows.append(lo[:2])
            highs.append(hi[:2])
    for shape in cost.geometry if cost is not None else ():
        if isinstance(shape, Ellipse):
            centre, half = np.asarray(shape.center), np.array([shape.width, shape.height]) / 2
            lows.append(centre - half)
            highs.append(centre + half)
        elif isinstance(shape, Marker):
            lows.append(np.asarray(shape.position))
            highs.append(np.asarray(shape.position))
    lo = np.min(lows, axis=0) if lows else np.zeros(2)
    hi = np.max(highs, axis=0) if highs else np.ones(2)
    margin = 0.08 * max(float(np.max(hi - lo)), 1e-3)
    return (float(lo[0] - margin), float(hi[0] + margin)), (float(lo[1] - margin), float(hi[1] + margin))


def _draw_geometry(ax: Any, cost: Cost | None) -> None:
    if cost is None:
        return
    from cacto_cli.evaluation.plotting import draw_cost

    draw_cost(ax, cost)


def render_frames(
    panels: Sequence[Panel],
    dt: float,
    cost: Cost | None = None,
    max_frames: int = DEFAULT_MAX_FRAMES,
    title: str = "",
) -> list[np.ndarray]:
    """The animation's frames as RGB arrays (H, W, 3), one per drawn time step."""
    from cacto_cli.evaluation.plotting import pyplot

    plt = pyplot()
    steps = max((tr.steps for p in panels for tr in p.tracks), default=1)
    indices = frame_indices(steps, max_frames)
    xlim, ylim = _view(panels, cost)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.6), dpi=80, squeeze=False)
    if title:
        fig.suptitle(title, fontsize=10)
    artists: list[tuple[Any, Panel, list[dict[str, Any]]]] = []
    for ax, panel in zip(axes[0], panels, strict=True):
        _draw_geometry(ax, cost)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        if panel.note:
            ax.text(0.02, 0.02, panel.note, transform=ax.transAxes, fontsize=8, color="crimson")
        per_track = []
        for i, _tr in enumerate(panel.tracks):
            colour = COLOURS[i % len(COLOURS)]
            per_track.append(
                {
                    "trace": ax.plot([], [], color=colour, linewidth=1.0, alpha=0.6)[0],
                    "links": ax.plot([], [], color=colour, linewidth=2.5, solid_capstyle="round")[0],
                    "points": ax.plot([], [], "o", color=colour, markersize=4, markeredgecolor="black")[0],
                }
            )
        artists.append((ax, panel, per_track))
    fig.tight_layout()
    frames = []
    for k in indices:
        for ax, panel, per_track in artists:
            totals = []
            for tr, running, drawn in zip(panel.tracks, panel.running_costs, per_track, strict=True):
                step = min(int(k), tr.steps - 1)
                path = tr.positions[tr.trace][: step + 1]
                drawn["trace"].set_data(path[:, 0], path[:, 1])
                xs: list[float] = []
                ys: list[float] = []
                for a, b in tr.links:  # NaN between segments breaks the line
                    pa, pb = tr.positions[a][step], tr.positions[b][step]
                    xs += [pa[0], pb[0], math.nan]
                    ys += [pa[1], pb[1], math.nan]
                drawn["links"].set_data(xs, ys)
                here = np.array([tr.positions[name][step] for name in tr.names])
                drawn["points"].set_data(here[:, 0], here[:, 1])
                totals.append(float(np.sum(running[:step])))
            shown = np.nanmean(totals) if totals and np.any(np.isfinite(totals)) else math.nan
            label = "cost so far" if len(totals) == 1 else "mean cost so far"
            ax.set_title(f"{panel.title}\nt = {k * dt:.2f} s   {label} {shown:.3g}", fontsize=9)
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    return frames


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: float) -> Path:
    """The frames as a looping GIF (replaced whole)."""
    iio = _imageio()
    data = io.BytesIO()
    iio.imwrite(data, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    atomic_write_bytes(path, data.getvalue())
    return path


def mp4_available() -> bool:
    """Whether an MP4 can be written: imageio-ffmpeg (its own ffmpeg or the one on the PATH)."""
    try:
        import imageio_ffmpeg  # type: ignore[import-not-found, import-untyped, unused-ignore]

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except Exception:  # not installed, or no ffmpeg binary for it
        return False


def write_mp4(frames: Sequence[np.ndarray], path: Path, fps: float) -> Path | None:
    """The frames as an H.264 MP4 where ffmpeg exists (None otherwise)."""
    if not mp4_available():
        return None
    iio = _imageio()
    stacked = np.stack(frames)
    # H.264 needs even sizes (and yuv420p, the pixel format players read, halves the chroma).
    height, width = stacked.shape[1] // 2 * 2, stacked.shape[2] // 2 * 2
    iio.imwrite(path, stacked[:, :height, :width], plugin="FFMPEG", fps=fps, codec="libx264")
    return path


def _imageio() -> Any:
    try:
        import imageio.v3 as iio
    except ImportError as exc:
        raise UserInputError(f"animations need imageio: {VISUALS_EXTRA}") from exc
    return iio
