"""``cacto simulate``: closed-loop simulations from a run's checkpoint or from an exported ONNX actor,
written as simulate.json (totals and every step) and simulate.csv, with an animation on request."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.config import LoadedConfig, load_config
from cacto_cli.errors import InvalidArgument
from cacto_cli.evaluation.grid import GridSpec
from cacto_cli.evaluation.warm_starts import single_threaded_torch
from cacto_cli.files import atomic_text_file, atomic_write_text, ensure_dir
from cacto_cli.run_dir import RunDir
from cacto_cli.simulation.closed_loop import Simulation, SimulationOptions, simulate_all
from cacto_cli.simulation.policies import Policy, onnx_policy, torch_policy


@dataclass
class SimulateOutcome:
    """The simulations and the files written."""

    source: str  # the run directory or the ONNX file
    system: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    dt: float
    options: SimulationOptions
    simulations: list[Simulation]
    out_dir: Path
    checkpoint: dict[str, Any] | None = None
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def record(self, steps: bool = True) -> dict[str, Any]:
        """JSON: the options, each simulation's totals (and every step with ``steps``), the files."""
        runs = []
        for sim in self.simulations:
            entry = sim.summary()
            entry["notes"] = sim.notes
            if steps:
                entry["per_step"] = sim.rows(self.dt)
            runs.append(entry)
        return {
            "source": self.source,
            "system": self.system,
            "checkpoint": self.checkpoint,
            "state_names": list(self.state_names),
            "control_names": list(self.control_names),
            "dt": self.dt,
            "options": {
                "mode": self.options.mode,
                "steps": self.options.steps,
                "noise": self.options.noise,
                "seed": self.options.seed,
                "mpc_horizon": self.options.mpc_horizon,
                "mpc_max_iter": self.options.mpc_max_iter,
            },
            "simulations": runs,
            "notes": self.notes,
            "files": {k: str(v) for k, v in self.files.items()},
        }


def initial_states(loaded: LoadedConfig, x0: Sequence[np.ndarray] | None, region: str | None) -> np.ndarray:
    """The given states, or every point of a region's grid; exactly one of the two."""
    if (x0 is None or not len(x0)) == (region is None):
        raise InvalidArgument("x0", "give initial states (--x0) or a region (--region), not both")
    n = loaded.system.n
    if region is not None:
        return GridSpec(region).check(loaded).initial_states(loaded.system.state_names)
    assert x0 is not None
    states = np.stack([np.asarray(x, dtype=float).reshape(-1) for x in x0])
    if states.shape[1] != n:
        raise InvalidArgument("x0", f"initial states must have {n} components, got {states.shape[1]}")
    return states


def simulate_from_run(
    run: RunDir,
    options: SimulationOptions,
    checkpoint: int | str | None = "latest",
    x0: Sequence[np.ndarray] | None = None,
    region: str | None = None,
    out_dir: str | Path | None = None,
    animate: bool = False,
) -> SimulateOutcome:
    """Simulate a checkpoint's policy; default output ``RUN_DIR/eval/<checkpoint>/simulate/<mode>/``."""
    single_threaded_torch()
    loaded = run.loaded
    states = initial_states(loaded, x0, region)
    options = options.check(loaded.system.horizon)
    chosen = run.load_policy(run.select(checkpoint))
    out = Path(out_dir) if out_dir is not None else run.eval_dir / chosen.name / "simulate" / options.mode
    outcome = _simulate(loaded, torch_policy(chosen.actor), states, options, ensure_dir(out), str(run.path))
    outcome.checkpoint = chosen.info()
    return _write(outcome, loaded, animate)


def simulate_from_onnx(
    onnx: Path,
    config: Path,
    options: SimulationOptions,
    x0: Sequence[np.ndarray] | None = None,
    region: str | None = None,
    out_dir: str | Path | None = None,
    animate: bool = False,
    overrides: Sequence[str] = (),
) -> SimulateOutcome:
    """Simulate an exported ONNX actor on the system and cost of a configuration file (the run's
    config.yaml or the file it was trained from); default output ``<onnx folder>/simulate/<mode>/``."""
    loaded = load_config(config, list(overrides))
    policy, notes = onnx_policy(Path(onnx), loaded)
    states = initial_states(loaded, x0, region)
    options = options.check(loaded.system.horizon)
    out = Path(out_dir) if out_dir is not None else Path(onnx).parent / "simulate" / options.mode
    outcome = _simulate(loaded, policy, states, options, ensure_dir(out), str(onnx))
    outcome.notes += notes
    return _write(outcome, loaded, animate)


def _simulate(
    loaded: LoadedConfig,
    policy: Policy,
    states: np.ndarray,
    options: SimulationOptions,
    out: Path,
    source: str,
) -> SimulateOutcome:
    system = loaded.system
    simulations = simulate_all(loaded, policy, states, options)
    return SimulateOutcome(
        source, system.name, system.state_names, system.control_names, system.dt, options, simulations, out
    )


def _write(outcome: SimulateOutcome, loaded: LoadedConfig, animate: bool) -> SimulateOutcome:
    out = outcome.out_dir
    if animate:
        from cacto_cli.visuals.animation import Panel, render_frames, write_gif
        from cacto_cli.visuals.drawing import track

        system = loaded.system
        tracks = [track(system, sim.states) for sim in outcome.simulations]
        panel = Panel(f"closed loop ({outcome.options.mode}, noise {outcome.options.noise:g})", tracks,
                      [sim.running_costs for sim in outcome.simulations])  # fmt: skip
        frames = render_frames([panel], system.dt, loaded.cost, title=f"{system.name}: {outcome.source}")
        outcome.files["gif"] = write_gif(frames, out / "simulate.gif", 20.0)
    outcome.files["csv"] = out / "simulate.csv"
    with atomic_text_file(outcome.files["csv"]) as handle:
        writer = csv.writer(handle)
        writer.writerow(["simulation", "step", "t", *outcome.state_names, *outcome.control_names,
                         "running_cost", "violation", "seconds"])  # fmt: skip
        for i, sim in enumerate(outcome.simulations):
            for k in range(len(sim.controls)):
                writer.writerow([i, k, repr(k * outcome.dt), *map(repr, sim.states[k].tolist()),
                                 *map(repr, sim.controls[k].tolist()), repr(float(sim.running_costs[k])),
                                 repr(float(sim.violations[k])), repr(float(sim.seconds[k]))])  # fmt: skip
    outcome.files["json"] = out / "simulate.json"
    atomic_write_text(outcome.files["json"], json.dumps(outcome.record(), indent=2))
    return outcome
