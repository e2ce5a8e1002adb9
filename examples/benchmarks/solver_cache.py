"""Solver memory and TO time of one worker over training-like phases: unbounded cache vs the budget.

A training worker meets horizons H = T − t0 with t0 = 0 for ``training.full_horizon_fraction`` of
the episodes and uniform in 1 … T−1 otherwise; before ``to.solver_cache_mb`` it kept one solver per
horizon forever. Each variant runs in a fresh process (so resident memory starts equal) and solves
the same problems (naive warm starts from the sampling box), one variant after the other (on a
shared machine, rerun to see the spread). Printed per variant: seconds per phase, solvers built,
evictions, peak resident memory, and whether both found the same costs.

    python examples/benchmarks/solver_cache.py                       # the car, 3 phases of 125
    python examples/benchmarks/solver_cache.py --config plugins/double_integrator.yaml --phases 6 --tasks 100
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
UNBOUNDED_MB = 10**7


def child(args: argparse.Namespace) -> None:
    """One variant: print one JSON line per phase."""
    from cacto_cli.config import load_config
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.to.engine import TrajectoryOptimizer
    from cacto_cli.to.solver_cache import resident_bytes

    loaded = load_config(args.config, [f"to.solver_cache_mb={args.budget}"])
    system = loaded.system
    problem = OptimalControlProblem(system, loaded.cost)
    optimizer = TrajectoryOptimizer(problem, loaded.settings.to)
    fraction = loaded.settings.training.full_horizon_fraction
    rng = np.random.default_rng(args.seed)
    builds = 0
    for phase in range(args.phases):
        x_init = rng.uniform(system.sampling_low, system.sampling_high, size=(args.tasks, system.n))
        t0 = rng.integers(1, system.horizon, size=args.tasks)
        t0[rng.random(args.tasks) < fraction] = 0
        started = time.perf_counter()
        costs = []
        for x, step in zip(x_init, t0, strict=True):
            result = optimizer.solve(x, int(system.horizon - step))
            builds += result.build_time > 0
            costs.append(result.total_cost if result.success else float("nan"))
        record = {
            "phase": phase + 1,
            "seconds": time.perf_counter() - started,
            "builds": builds,
            "cached": len(optimizer.solvers),
            "evictions": optimizer.solvers.evictions,
            "rss_mb": (resident_bytes() or 0) / 2**20,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "cost_sum": float(np.nansum(costs)),
        }
        print(json.dumps(record), flush=True)


def run_variant(args: argparse.Namespace, budget: int) -> list[dict]:
    command = [sys.executable, __file__, "--child", "--budget", str(budget), "--config", args.config]
    command += ["--phases", str(args.phases), "--tasks", str(args.tasks), "--seed", str(args.seed)]
    out = subprocess.run(command, check=True, capture_output=True, text=True, cwd=REPO).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default="plugins/dubins.yaml")
    parser.add_argument("--phases", type=int, default=3)
    parser.add_argument("--tasks", type=int, default=125, help="problems per phase (one worker's share)")
    parser.add_argument("--budget", type=int, default=None, help="to.solver_cache_mb (default: the config's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    if args.budget is None:
        sys.path.insert(0, str(REPO))
        from cacto_cli.config import load_config

        args.budget = load_config(args.config).settings.to.solver_cache_mb
    print(f"{args.config}: {args.phases} phases of {args.tasks} problems, one worker, naive warm starts")
    variants = {f"budget {args.budget} MB": args.budget, "unbounded (before)": UNBOUNDED_MB}
    results = {name: run_variant(args, budget) for name, budget in variants.items()}
    for name, records in results.items():
        per_phase = ", ".join(f"{r['seconds']:.1f}" for r in records)
        last = records[-1]
        print(
            f"  {name:20s} s/phase [{per_phase}] total {sum(r['seconds'] for r in records):.1f} s, "
            f"{last['builds']} builds, {last['evictions']} evictions, {last['cached']} cached, "
            f"peak RSS {last['peak_rss_mb']:.0f} MB"
        )
    bounded, unbounded = results.values()
    ratio = sum(r["seconds"] for r in bounded) / sum(r["seconds"] for r in unbounded)
    same = all(
        abs(a["cost_sum"] - b["cost_sum"]) <= 1e-9 * abs(b["cost_sum"])
        for a, b in zip(bounded, unbounded, strict=True)
    )
    print(f"  time bounded / unbounded: {ratio:.3f}; same costs in every phase: {same}")


if __name__ == "__main__":
    main()
