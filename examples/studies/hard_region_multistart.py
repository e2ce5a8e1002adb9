"""Best TO cost over many warm starts at every Hard-Region point: what a perfect warm start could reach.

    python examples/studies/hard_region_multistart.py [--config plugins/double_integrator.yaml]
        [--region hard] [--workers 2] [--out multistart.csv]

For every grid point, TO is solved from the naive warm start and from the rollouts of 32 open-loop
pushes (u_max in one of 16 directions for 1 s or 3 s, then zero). The lowest cost per point is a
lower estimate of how far a policy warm start can take the region mean (it is not a proof of
global optimality). Prints the region's naive and best-of-all mean, median and quartiles.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from cacto_cli.config import load_config
from cacto_cli.evaluation.grid import GridSpec, evaluate_grid, region_horizon
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.runner import TOPool


def push_warm_start(problem: OptimalControlProblem, horizon: int, control: np.ndarray, steps: int):
    """Warm start: simulate u = ``control`` for ``steps`` steps, then zero, from each initial state."""

    def warm_start(initial_states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count = initial_states.shape[0]
        controls = np.zeros((horizon, count, problem.m))
        controls[:steps] = control
        states = np.empty((horizon + 1, count, problem.n))
        states[0] = initial_states
        for k in range(horizon):
            states[k + 1] = problem.step(states[k], controls[k])
        return states.transpose(1, 0, 2), controls.transpose(1, 0, 2)

    return warm_start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default="plugins/double_integrator.yaml")
    parser.add_argument("--region", default="hard")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=None, help="write the per-point naive and best costs here")
    args = parser.parse_args()
    loaded = load_config(args.config)
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    region = loaded.regions[args.region]
    horizon = region_horizon(loaded.system, region.t0)
    u_max = np.asarray(loaded.system.control_max, dtype=float)
    if problem.m != 2:
        raise SystemExit("this study pushes in planar directions: it needs a system with 2 controls")
    grid = GridSpec(args.region)
    with TOPool(loaded.problem_spec, args.workers, progress="off") as pool:
        naive = evaluate_grid(loaded, grid, workers=args.workers, pool=pool)
        best = np.where(naive.successes, naive.costs, np.inf)
        for angle in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            for seconds in (1.0, 3.0):
                steps = min(horizon, round(seconds / loaded.system.dt))
                control = u_max * np.array([np.cos(angle), np.sin(angle)])
                warm_start = push_warm_start(problem, horizon, control, steps)
                result = evaluate_grid(loaded, grid, warm_start, workers=args.workers, pool=pool)
                best = np.minimum(best, np.where(result.successes, result.costs, np.inf))
    for label, costs in (("naive", naive.costs), ("best of 33 warm starts", best)):
        q1, median, q3 = np.percentile(costs, [25, 50, 75])
        print(f"{label:>24}: mean {costs.mean():9.3f}  median {median:9.3f}  q1 {q1:9.3f}  q3 {q3:9.3f}")
    print(
        f"points where some warm start beats naive by > 1e-6 relative: "
        f"{int(np.sum(best < naive.costs - 1e-6 * np.abs(naive.costs)))} / {len(best)}"
    )
    if args.out:
        with Path(args.out).open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow([*loaded.system.state_names, "naive_cost", "best_cost"])
            for state, a, b in zip(naive.initial_states, naive.costs, best, strict=True):
                writer.writerow([*state, a, b])


if __name__ == "__main__":
    main()
