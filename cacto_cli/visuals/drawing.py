"""The system drawn from its state: the plugin's named points and links (``System.drawing``), or,
for a plugin without that hook, its end effector as one point."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cacto_cli.contracts import System

END_EFFECTOR = "end_effector"


@dataclass(frozen=True)
class PointTrack:
    """Named points of a trajectory: ``positions[name]`` (T, 3) (z = 0 for planar points)."""

    names: tuple[str, ...]
    positions: Mapping[str, np.ndarray]
    links: tuple[tuple[str, str], ...]
    trace: str

    @property
    def steps(self) -> int:
        """Number of states."""
        return len(next(iter(self.positions.values())))

    def is_planar(self) -> bool:
        """Whether every point stays in the plane z = 0 (a GIF shows it whole)."""
        return all(np.allclose(p[:, 2], 0.0, atol=1e-9) for p in self.positions.values())

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest finite coordinates (3,) over every point and step."""
        stacked = np.concatenate([p for p in self.positions.values()])
        finite = stacked[np.all(np.isfinite(stacked), axis=1)]
        if not len(finite):
            return np.zeros(3), np.zeros(3)
        return finite.min(axis=0), finite.max(axis=0)


def _as_3d(position: Sequence[float] | np.ndarray) -> np.ndarray:
    coordinates = np.asarray(position, dtype=float).ravel()
    out = np.zeros(3)
    out[: min(3, coordinates.size)] = coordinates[:3]
    return out


def track(system: System, states: np.ndarray) -> PointTrack:
    """The drawn points of every state of a trajectory (T, n)."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    drawing = system.drawing
    if drawing is None:
        mapped = system.end_effector.map(states.shape[0])
        positions = np.atleast_2d(np.asarray(mapped(states.T))).T
        return PointTrack(
            (END_EFFECTOR,), {END_EFFECTOR: np.array([_as_3d(p) for p in positions])}, (), END_EFFECTOR
        )
    rows = [drawing.points(x) for x in states]
    names = tuple(rows[0])
    positions = {name: np.array([_as_3d(row[name]) for row in rows]) for name in names}
    return PointTrack(names, positions, tuple(drawing.links), drawing.trace or names[-1])
