"""Robot solves before and after `to.max_violation_factor` and `to.rollout_retry`, on the same states.

For the 3-DOF arm and the UR5 (their shipped configs: fatrop, hard torque bounds, compiled stage
functions), initial states drawn as the trainer draws them (``default_rng(0).uniform`` over the
sampling box), naive warm start, one process, solved through ``TrajectoryOptimizer.solve`` as the
API does (each fatrop solve in a forked child killed at ``to.max_seconds``). Variants:

- ``before``: the solvers' own filter bound (factor 1e4) and no retry, the engine as it was;
- ``factor``: only ``to.max_violation_factor`` from the config;
- ``after``: the config as shipped (the factor and ``to.rollout_retry``).

Per variant it prints solved (success or acceptable stop), solved within the torque limits at every
node (|u| ≤ u_max · (1 + 1e-6)), timeouts, the median seconds per problem (a retry's time included),
the median final cost of the solved ones, and the median cost of the problems every variant solved.

    python examples/benchmarks/robot_robustness.py                       # 100 arm, 20 UR5 states
    python examples/benchmarks/robot_robustness.py --systems manipulator_3dof --states 20
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"
STATES = {"manipulator_3dof": 100, "ur5": 20}
VARIANTS = {
    "before": {"max_violation_factor": 1e4, "rollout_retry": False},
    "factor": {"rollout_retry": False},
    "after": {},
}


def run(config: str, states: int, variants: list[str]) -> None:
    from cacto_cli.config import load_config
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.to.engine import TIMEOUT_STATUS, TrajectoryOptimizer

    loaded = load_config(PLUGINS / f"{config}.yaml")
    system, horizon = loaded.system, loaded.system.horizon
    problem = OptimalControlProblem(system, loaded.cost)
    u_max = np.asarray(system.control_max, dtype=float)
    x0s = np.random.default_rng(0).uniform(system.sampling_low, system.sampling_high, (states, problem.n))
    to = loaded.data["to"]
    print(
        f"{config}: {states} states, horizon {horizon}, solver {to.get('solver', 'fatrop')}, "
        f"config max_violation_factor {to.get('max_violation_factor', 1e4):g}, "
        f"rollout_retry {to.get('rollout_retry', False)}, max_seconds {to.get('max_seconds')}",
        flush=True,
    )
    solved_costs: dict[str, dict[int, float]] = {}
    for name in variants:
        optimizer = TrajectoryOptimizer(problem, {**to, **VARIANTS[name]})
        optimizer.prepare()
        optimizer.solver_for(horizon)
        rows: list[dict[str, Any]] = []
        for index, x0 in enumerate(x0s):
            result = optimizer.solve(x0, horizon)
            within = bool(np.all(np.abs(result.controls) <= u_max * (1 + 1e-6)))
            rows.append(
                {
                    "index": index,
                    "success": result.success,
                    "within": result.success and within,
                    "timeout": result.status == TIMEOUT_STATUS,
                    "seconds": result.wall_time,
                    "cost": result.total_cost,
                    "status": result.status,
                    "retry": result.rollout_retry,
                }
            )
        solved_costs[name] = {r["index"]: r["cost"] for r in rows if r["success"]}
        failed = [f"{r['index']}:{r['status']}" for r in rows if not r["success"]]
        costs = [r["cost"] for r in rows if r["success"]]
        print(
            f"  {name:7s} solved {sum(r['success'] for r in rows)}/{states}, within limits "
            f"{sum(r['within'] for r in rows)}/{states}, timeouts {sum(r['timeout'] for r in rows)}, "
            f"rollout retries kept {sum(r['retry'] for r in rows)}, median s/problem "
            f"{statistics.median(r['seconds'] for r in rows):.3f}, median cost (solved) "
            f"{statistics.median(costs) if costs else float('nan'):.4g}; failed: {', '.join(failed) or '-'}",
            flush=True,
        )
    common = set.intersection(*(set(c) for c in solved_costs.values()))
    if common:
        medians = ", ".join(
            f"{name} {statistics.median(c[i] for i in common):.4g}" for name, c in solved_costs.items()
        )
        print(f"  median cost on the {len(common)} states every variant solved: {medians}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", nargs="*", default=list(STATES), choices=list(STATES))
    parser.add_argument("--states", type=int, default=0, help="0: 100 for the arm, 20 for the UR5")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()
    started = time.perf_counter()
    for config in args.systems:
        run(config, args.states or STATES[config], args.variants)
    print(f"# {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
