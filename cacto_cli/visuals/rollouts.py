"""``cacto animate``: a checkpoint's policy rolled out from a few initial states and TO warm-started by
it, animated side by side (a GIF, an MP4 where ffmpeg exists, a 3-D HTML page for a spatial robot)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.contracts import System
from cacto_cli.errors import InvalidArgument
from cacto_cli.evaluation.grid import GridSpec, region_horizon
from cacto_cli.evaluation.warm_starts import PolicyWarmStart, single_threaded_torch
from cacto_cli.files import atomic_write_text, ensure_dir
from cacto_cli.learning.checkpoint import PolicyCheckpoint
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import resolve_workers
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor import make_executor
from cacto_cli.to.tasks import OCPTask
from cacto_cli.visuals.animation import DEFAULT_MAX_FRAMES, Panel, render_frames, write_gif, write_mp4
from cacto_cli.visuals.drawing import PointTrack, track

FORMATS = ("auto", "gif", "html")
DEFAULT_REGION_COUNT = 4


@dataclass(frozen=True)
class PolicyAndTO:
    """The policy's rollouts (B, H+1, n) / (B, H, m) from some initial states and TO warm-started by them."""

    initial_states: np.ndarray
    t0_step: int
    horizon: int
    rollout_states: np.ndarray
    rollout_controls: np.ndarray
    solutions: list[SolveResult]


def region_states(run: RunDir, region: str, count: int) -> tuple[np.ndarray, int]:
    """Up to ``count`` initial states spread over a region's grid, and the region's start step."""
    if count < 1:
        raise InvalidArgument("count", f"must be at least 1, got {count}")
    loaded = run.loaded
    chosen = GridSpec(region).check(loaded, str(run.path))
    states = chosen.initial_states(loaded.system.state_names)
    picks = np.unique(np.linspace(0, len(states) - 1, min(count, len(states))).round().astype(int))
    horizon = region_horizon(loaded.system, chosen.t0)
    return states[picks], loaded.system.horizon - horizon


def policy_and_to(
    run: RunDir,
    policy: PolicyCheckpoint,
    states: np.ndarray,
    t0_step: int = 0,
    workers: int | None = None,
    progress: str = "auto",
) -> PolicyAndTO:
    """Roll the policy out from each state for the rest of the horizon, then solve TO from the rollouts."""
    single_threaded_torch()
    loaded = run.loaded
    system = loaded.system
    horizon = system.horizon - t0_step
    problem = OptimalControlProblem(system, loaded.cost)
    warm = PolicyWarmStart(policy.actor, problem, t0_step, horizon)
    rollout_states, rollout_controls = warm(states)
    tasks = [
        OCPTask(x, horizon, rollout_states[i], rollout_controls[i], t0_step=t0_step, point=i)
        for i, x in enumerate(states)
    ]
    count = resolve_workers(loaded.settings.executor, workers)
    with make_executor(loaded.problem_spec, loaded.settings.executor, count, progress) as pool:
        solutions = pool.solve_all(tasks, value_gradients=False, label="animate (TO from the policy)")
    return PolicyAndTO(states, t0_step, horizon, rollout_states, rollout_controls, solutions)


def running_costs(problem: OptimalControlProblem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """l(x_k, u_k) along one trajectory (H,), NaN where not finite."""
    with np.errstate(all="ignore"):
        values = np.asarray(problem.running_costs(states[:-1], controls), dtype=float).ravel()
    values[~np.isfinite(values)] = np.nan
    return values


@dataclass
class AnimateOutcome:
    """What ``cacto animate`` wrote, and the trajectories' costs."""

    run_dir: Path
    checkpoint: PolicyCheckpoint
    system: str
    initial_states: np.ndarray
    rollout_costs: list[float | None]
    to_costs: list[float | None]
    to_status: list[str]
    frames: int
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def record(self) -> dict[str, Any]:
        """JSON summary (also written as animate.json)."""
        return {
            "run": str(self.run_dir),
            "system": self.system,
            "checkpoint": self.checkpoint.info(),
            "initial_states": self.initial_states.tolist(),
            "rollout_costs": self.rollout_costs,
            "to_costs": self.to_costs,
            "to_status": self.to_status,
            "frames": self.frames,
            "files": {k: str(v) for k, v in self.files.items()},
            "notes": self.notes,
        }


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def choose_format(fmt: str, tracks: Sequence[PointTrack]) -> str:
    """``auto``: HTML when a drawn point leaves the plane z = 0 (a spatial robot), else GIF."""
    if fmt not in FORMATS:
        raise InvalidArgument("format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt != "auto":
        return fmt
    return "gif" if all(tr.is_planar() for tr in tracks) else "html"


def animate_run(
    run: RunDir,
    checkpoint: int | str | None = "latest",
    x0: Sequence[np.ndarray] | None = None,
    region: str | None = None,
    count: int = DEFAULT_REGION_COUNT,
    out_dir: str | Path | None = None,
    fps: float = 20.0,
    max_frames: int = DEFAULT_MAX_FRAMES,
    fmt: str = "auto",
    workers: int | None = None,
    progress: str = "auto",
) -> AnimateOutcome:
    """Animate the policy's rollouts and the TO solutions from them (``x0`` or ``region``'s points).

    The default output folder is ``RUN_DIR/eval/<checkpoint>/animate/``.
    """
    if (x0 is None or not len(x0)) == (region is None):
        raise InvalidArgument("x0", "give initial states (--x0) or a region (--region), not both")
    if not (math.isfinite(fps) and fps > 0):
        raise InvalidArgument("fps", f"must be a positive number, got {fps}")
    if max_frames < 2:
        raise InvalidArgument("frames", f"must be at least 2, got {max_frames}")
    if fmt not in FORMATS:
        raise InvalidArgument("format", f"must be one of {', '.join(FORMATS)}, got {fmt!r}")
    loaded = run.loaded
    system = loaded.system
    if region is not None:
        states, t0_step = region_states(run, region, count)
    else:
        assert x0 is not None
        states, t0_step = _checked_states(x0, system), 0
    policy = run.load_policy(run.select(checkpoint))
    out = ensure_dir(Path(out_dir) if out_dir is not None else run.eval_dir / policy.name / "animate")
    both = policy_and_to(run, policy, states, t0_step, workers, progress)
    problem = OptimalControlProblem(system, loaded.cost)
    rollout_tracks, rollout_running, to_tracks, to_running, status = [], [], [], [], []
    rollout_totals, to_totals = [], []
    for i in range(len(states)):
        s, c = both.rollout_states[i], both.rollout_controls[i]
        rollout_tracks.append(track(system, s))
        rollout_running.append(running_costs(problem, s, c))
        with np.errstate(all="ignore"):
            rollout_totals.append(_finite(float(problem.trajectory_costs(s, c).sum())))
        result = both.solutions[i]
        status.append(result.status)
        to_totals.append(_finite(result.total_cost) if result.success else None)
        if result.success:
            to_tracks.append(track(system, result.states))
            to_running.append(running_costs(problem, result.states, result.controls))
    failed = len(states) - len(to_tracks)
    note = f"{failed} TO solve(s) failed" if failed else ""
    outcome = AnimateOutcome(run.path, policy, system.name, states, rollout_totals, to_totals, status, 0, out)
    chosen = choose_format(fmt, rollout_tracks + to_tracks)
    if chosen == "html":
        from cacto_cli.visuals.html3d import write_html

        trajectories = {f"policy {i}": tr for i, tr in enumerate(rollout_tracks)}
        trajectories.update({f"TO {i}": tr for i, tr in enumerate(to_tracks)})
        outcome.files["html"] = write_html(
            out / "animation.html", trajectories, system.dt, f"{system.name}: {policy.name}"
        )
        outcome.frames = max(tr.steps for tr in trajectories.values())
    else:
        panels = [
            Panel("policy rollout", rollout_tracks, rollout_running),
            Panel("TO from the policy", to_tracks, to_running, note),
        ]
        title = f"{system.name}: checkpoint {policy.name} ({policy.updates} updates)"
        frames = render_frames(panels, system.dt, loaded.cost, max_frames, title)
        outcome.frames = len(frames)
        # The GIF plays at the chosen rate; with frames skipped each one stands for several steps.
        outcome.files["gif"] = write_gif(frames, out / "animation.gif", fps)
        mp4 = write_mp4(frames, out / "animation.mp4", fps)
        if mp4 is not None:
            outcome.files["mp4"] = mp4
        else:
            outcome.notes.append("no MP4: ffmpeg not found (pip install imageio-ffmpeg)")
    outcome.files["json"] = out / "animate.json"
    atomic_write_text(outcome.files["json"], json.dumps(outcome.record(), indent=2))
    return outcome


def _checked_states(x0: Sequence[np.ndarray], system: System) -> np.ndarray:
    states = np.stack([np.asarray(x, dtype=float).reshape(-1) for x in x0])
    if states.shape[1] != system.n:
        raise InvalidArgument("x0", f"initial states must have {system.n} components, got {states.shape[1]}")
    return states
