"""How much of a newly written plugin's TO time goes into timeouts, with the solver's watchdog on
(`to.watchdog: true`, the solvers' default) and off, side by side.

The plugin is the acrobot of tests/fake_plugins.py (ACROBOT_SOURCE: two links, the elbow torque
only, a cost that brings the tip up), written as a new user would. For each seed it runs the tiny
training of tests/test_to_log.py (two TO phases of 20 episodes, 100 updates, one TO worker) once per
variant and reads the run's metrics rows and per-problem log (to_problems.jsonl). Printed per run
and in total: the TO wall time (the phases' `seconds_to`), the seconds spent in attempts that ran
into `to.max_seconds` (a fallback's first attempt counted too), their fraction, and the counts of
the logged problems by status (`first → final` for a fallback).

    python examples/benchmarks/new_plugin_to.py                     # seeds 0-5, to.max_seconds=3
    python examples/benchmarks/new_plugin_to.py --seeds 6 --max-seconds 60

`--compare CONFIG` instead solves COUNT seeded initial states of a shipped configuration (drawn
uniformly in its sampling box, naive warm start, one process) with the watchdog on and off, and
prints per state both statuses, iterations and costs, then how many agree:

    python examples/benchmarks/new_plugin_to.py --compare plugins/dubins.yaml --count 30 --horizon 300
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
VARIANTS = {"watchdog on (before)": "true", "watchdog off (after)": "false"}


def tiny_overrides(max_seconds: float) -> list[str]:
    """tests/test_to_log.py's tiny acrobot training (tests/tiny_runs.py), with this time limit."""
    sys.path.insert(0, str(REPO / "tests"))
    from tiny_runs import TINY_ACROBOT

    return [*TINY_ACROBOT, f"to.max_seconds={max_seconds:g}"]


def install_acrobot(root: Path) -> Path:
    """Write the acrobot plugin as an installed distribution and put it on the path (workers too)."""
    sys.path.insert(0, str(REPO / "tests"))
    from fake_plugins import ACROBOT_SOURCE, write_distribution

    from cacto_cli import plugins

    site = write_distribution(
        root / "acrobot", ACROBOT_SOURCE, dist="acrobot", module="acrobot_plugin", entry_name="acrobot"
    )
    sys.path.insert(0, str(site))
    os.environ["PYTHONPATH"] = os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])
    plugins.clear_registry_cache()
    config = root / "acrobot.yaml"
    config.write_text("system:\n  name: acrobot\ncost:\n  name: tip_up\n")
    return config


def measure(config: Path, run: Path, seed: int, overrides: list[str]) -> dict[str, Any]:
    """One tiny training; its TO wall time, seconds in timeouts and logged statuses."""
    from cacto_cli.commands.train import start_training
    from cacto_cli.learning.reporting import Reporter

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        start_training(config, run, seed=seed, overrides=overrides, reporter=Reporter(quiet=True))
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    phases = [r for r in rows if r.get("type") == "iteration"]
    log = run / "to_problems.jsonl"
    entries = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    in_timeouts = 0.0
    statuses: Counter[str] = Counter()
    for e in entries:
        if e["first_status"] == "timeout":
            in_timeouts += e["first_seconds"]
        if e["status"] == "timeout":
            in_timeouts += e["seconds"]
        statuses[f"{e['first_status']} → {e['status']}" if e["fallback"] else e["status"]] += 1
    return {
        "to_seconds": sum(r["seconds_to"] for r in phases),
        "in_timeouts": in_timeouts,
        "timeouts": sum(r["to_timeouts"] for r in phases),
        "episodes": sum(r["to_episodes"] for r in phases[-1:]),
        "failed": sum(r["to_failures_iteration"] for r in phases),
        "statuses": statuses,
    }


def line(label: str, m: dict[str, Any]) -> str:
    share = 100 * m["in_timeouts"] / m["to_seconds"] if m["to_seconds"] else 0.0
    counts = ", ".join(f"{s} × {n}" for s, n in sorted(m["statuses"].items())) or "none"
    return (
        f"  {label:22s} TO {m['to_seconds']:6.1f} s, in timeouts {m['in_timeouts']:5.1f} s ({share:4.1f} %), "
        f"{m['timeouts']} timeouts, {m['failed']} of {m['episodes']} problems lost; logged: {counts}"
    )


def compare(config: str, count: int, horizon: int, max_seconds: float) -> None:
    """Seeded naive solves of ``config`` with the watchdog on and off, side by side."""
    import numpy as np

    from cacto_cli.config import load_config
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.to.engine import TrajectoryOptimizer

    loaded = load_config(config)
    system = loaded.system
    low, high = np.asarray(system.sampling_low, float), np.asarray(system.sampling_high, float)
    states = np.random.default_rng(0).uniform(low, high, size=(count, low.size))
    problem = OptimalControlProblem(system, loaded.cost)
    results = {}
    for watchdog in (True, False):
        options = {**loaded.data["to"], "watchdog": watchdog, "max_seconds": max_seconds}
        solver = TrajectoryOptimizer(problem, options)
        results[watchdog] = [solver.solve(x, horizon) for x in states]
    print(f"{config}: {count} naive solves, H = {horizon}, to.max_seconds={max_seconds:g}; watchdog on | off")
    same_status = same_iterations = 0
    worst = 0.0
    for x, on, off in zip(states, results[True], results[False], strict=True):
        same_status += on.status == off.status
        same_iterations += on.iterations == off.iterations
        if on.success and off.success:
            worst = max(worst, abs(on.total_cost - off.total_cost) / max(abs(on.total_cost), 1e-12))
        print(
            f"  x0 = {np.array2string(x, precision=2)}: {on.status} {on.iterations} it "
            f"{on.total_cost:.10g} {on.wall_time:.2f} s | {off.status} {off.iterations} it "
            f"{off.total_cost:.10g} {off.wall_time:.2f} s"
        )
    iterations = [sum(r.iterations for r in results[w]) for w in (True, False)]
    timeouts = [sum(r.status == "timeout" for r in results[w]) for w in (True, False)]
    print(
        f"same status {same_status}/{count}, same iterations {same_iterations}/{count}, iterations in all "
        f"{iterations[0]} | {iterations[1]}, timeouts {timeouts[0]} | {timeouts[1]}, largest relative cost "
        f"difference where both solved {worst:.1e}" + ("" if math.isfinite(worst) else " (not finite)")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2,3,4,5", help="comma-separated training seeds")
    parser.add_argument("--max-seconds", type=float, default=3.0, help="to.max_seconds of the runs")
    parser.add_argument("--compare", metavar="CONFIG", help="a shipped configuration's solves instead")
    parser.add_argument("--count", type=int, default=30, help="--compare: initial states")
    parser.add_argument("--horizon", type=int, default=100, help="--compare: steps")
    args = parser.parse_args()
    if args.compare:
        compare(args.compare, args.count, args.horizon, 30.0 if args.max_seconds == 3.0 else args.max_seconds)
        return
    seeds = [int(s) for s in args.seeds.split(",")]
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    totals = {label: {"to_seconds": 0.0, "in_timeouts": 0.0, "timeouts": 0, "episodes": 0, "failed": 0,
                      "statuses": Counter()} for label in VARIANTS}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="cacto-new-plugin-") as tmp:
        config = install_acrobot(Path(tmp))
        limit = f"to.max_seconds={args.max_seconds:g}"
        print(f"acrobot tiny training (tests/test_to_log.py), {limit}, 1 TO worker")
        for seed in seeds:
            print(f"seed {seed}")
            for label, value in VARIANTS.items():
                run = Path(tmp) / f"run-{seed}-{value}"
                overrides = [*tiny_overrides(args.max_seconds), f"to.watchdog={value}"]
                m = measure(config, run, seed, overrides)
                print(line(label, m), flush=True)
                total = totals[label]
                for key in ("to_seconds", "in_timeouts", "timeouts", "episodes", "failed"):
                    total[key] += m[key]
                total["statuses"].update(m["statuses"])
        print(f"all {len(seeds)} seeds")
        for label, total in totals.items():
            print(line(label, total))


if __name__ == "__main__":
    main()
