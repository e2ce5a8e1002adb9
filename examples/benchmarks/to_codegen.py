"""Compiled NLP functions (to.codegen) against the interpreted ones: build and per-solve time.

For the double integrator, the car and the 3-DOF arm (their shipped configs, fatrop unless
``--solver``), over one horizon ``--horizon``, this measures in fresh processes:

- the build of the horizon's solver: interpreted, compiled in a first process (empty cache:
  C generation plus the compiler), compiled in a second process (the object file from the cache);
- per-solve seconds from 10 initial states drawn as the trainer draws them
  (``default_rng(0).uniform`` over the sampling box), naive warm start, interpreted and compiled,
  with the largest relative difference of the final costs and whether the statuses agree.

It prints one line per system with the ratios (interpreted / compiled). The cache is a temporary
directory, so nothing of the user's cache is used or changed.

    python examples/benchmarks/to_codegen.py
    python examples/benchmarks/to_codegen.py --horizon 50 --systems double_integrator
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"
SYSTEMS = ("double_integrator", "dubins", "manipulator_3dof", "ur5")


def measure(config: str, horizon: int, solver: str, codegen: str, cache: str, states: int) -> dict[str, Any]:
    """In this process: build once, then solve ``states`` seeded problems (0: build only)."""
    import numpy as np

    from cacto_cli.config import load_config
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.to.engine import TrajectoryOptimizer

    loaded = load_config(PLUGINS / f"{config}.yaml", [f"task.horizon={horizon}"] if horizon else [])
    horizon = loaded.system.horizon
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    to = {**loaded.data["to"], "solver": solver, "codegen": codegen, "cache_dir": cache}
    optimizer = TrajectoryOptimizer(problem, to)
    optimizer.fork_guard = False  # time the solver, not a fork per solve
    started = time.perf_counter()
    optimizer.solver_for(horizon)
    build = time.perf_counter() - started
    system = loaded.system
    x0s = np.random.default_rng(0).uniform(system.sampling_low, system.sampling_high, (states, problem.n))
    solves, costs, statuses = [], [], []
    for x0 in x0s:
        result = optimizer.solve(x0, horizon)
        solves.append(result.wall_time)
        costs.append(result.total_cost)
        statuses.append(result.status)
    started = time.perf_counter()
    optimizer.solver_for(horizon - 1)  # what training pays for each further horizon
    another = time.perf_counter() - started
    return {"build": build, "another": another, "solves": solves, "costs": costs, "statuses": statuses}


def in_fresh_process(*args: str) -> dict[str, Any]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, __file__, "--child", *args], capture_output=True, text=True, env=env, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=0, help="0: each config's own horizon T")
    parser.add_argument("--solver", choices=["fatrop", "ipopt"], default="fatrop")
    parser.add_argument("--systems", nargs="*", default=list(SYSTEMS), choices=SYSTEMS)
    parser.add_argument("--states", type=int, default=10)
    parser.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        config, horizon, solver, codegen, cache, states = args.child
        print(json.dumps(measure(config, int(horizon), solver, codegen, cache, int(states))))
        return
    print(f"# {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    horizon = args.horizon or "T of each config"
    print(f"# horizon {horizon}, solver {args.solver}, {args.states} seeded states; times in seconds")
    print(
        "system             build:interp  compiled(1st) compiled(2nd)  2nd/1st"
        "  H-1:interp compiled  solve:interp compiled  ratio  max|dcost|/cost  statuses"
    )
    h, s, n = str(args.horizon), args.solver, str(args.states)
    for system in args.systems:
        with tempfile.TemporaryDirectory(prefix="cacto-bench-") as cache:
            interp = in_fresh_process(system, h, s, "false", cache, n)
            first = in_fresh_process(system, h, s, "true", cache, "0")
            second = in_fresh_process(system, h, s, "true", cache, n)
        solve_i = statistics.median(interp["solves"])
        solve_c = statistics.median(second["solves"])
        diffs = [
            abs(a - b) / max(abs(a), 1e-12) for a, b in zip(interp["costs"], second["costs"], strict=True)
        ]
        same = "same" if interp["statuses"] == second["statuses"] else "DIFFER"
        print(
            f"{system:18s} {interp['build']:12.2f} {first['build']:14.2f} {second['build']:13.2f}"
            f" {second['build'] / first['build']:8.3f}  {interp['another']:10.2f} {second['another']:8.2f}"
            f"  {solve_i:12.4f} {solve_c:8.4f}"
            f" {solve_i / solve_c:6.2f}  {max(diffs):15.1e}  {same}",
            flush=True,
        )


if __name__ == "__main__":
    main()
