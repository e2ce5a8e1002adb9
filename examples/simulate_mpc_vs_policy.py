"""Closed-loop cost of MPC (receding-horizon TO warm-started by the policy) against the policy alone,
at every point of a region's grid of a trained run; prints how many points MPC is no worse at.

    python examples/simulate_mpc_vs_policy.py RUN_DIR [--region hard] [--mesh 2.5] [--noise 0] [--max-iter 0]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from cacto_cli.evaluation.grid import GridSpec
from cacto_cli.run_dir import RunDir
from cacto_cli.simulation.closed_loop import SimulationOptions
from cacto_cli.simulation.runs import simulate_from_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--region", default="hard")
    parser.add_argument("--mesh", type=float, default=2.5)
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--max-iter", type=int, default=0)
    args = parser.parse_args()
    run = RunDir.open(args.run)
    loaded = run.loaded
    region = GridSpec(args.region, args.mesh).check(loaded)
    states = list(region.initial_states(loaded.system.state_names, args.mesh))
    costs = {}
    for mode in ("policy", "mpc"):
        options = SimulationOptions(mode, noise=args.noise, mpc_max_iter=args.max_iter)
        outcome = simulate_from_run(run, options, x0=states, out_dir=run.eval_dir / "mpc_vs_policy" / mode)
        costs[mode] = np.array([s.total_cost for s in outcome.simulations])
    policy, mpc = costs["policy"], costs["mpc"]
    tolerance = 1e-6 * np.maximum(1.0, np.abs(policy))
    better_or_equal = int(np.sum(mpc <= policy + tolerance))
    finite = np.isfinite(policy) & np.isfinite(mpc)
    gap = mpc[finite] - policy[finite]
    print(
        json.dumps(
            {
                "run": str(run.path),
                "region": args.region,
                "mesh": args.mesh,
                "noise": args.noise,
                "points": len(states),
                "mpc_no_worse": better_or_equal,
                "mean_policy_cost": float(np.mean(policy[finite])) if finite.any() else math.nan,
                "mean_mpc_cost": float(np.mean(mpc[finite])) if finite.any() else math.nan,
                "worst_mpc_minus_policy": float(np.max(gap)) if finite.any() else math.nan,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
