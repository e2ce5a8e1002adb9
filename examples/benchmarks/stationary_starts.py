"""Naive guesses that are stationary points on an evaluation region, and what `to.stationary_retry`
makes of them.

Every point of the region is first solved from the naive warm start with ``to.max_iter: 2`` (cheap):
a point whose solve succeeds after 0 or 1 iterations has a stationary naive guess. Only those are
then solved in full, once with the retry off and once on; printed per point: the state, the costs
and iterations of both, and whether the retry was kept. One process, fork guard off.

    python examples/benchmarks/stationary_starts.py                       # the 3-DOF arm, `joints`
    python examples/benchmarks/stationary_starts.py --config plugins/double_integrator.yaml --region full
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="plugins/manipulator_3dof.yaml")
    parser.add_argument("--region", default="joints")
    args = parser.parse_args()

    from cacto_cli.config import load_config
    from cacto_cli.evaluation.grid import GridSpec, region_horizon
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.to.engine import TrajectoryOptimizer

    loaded = load_config(args.config)
    system = loaded.system
    region = GridSpec(args.region).check(loaded)
    states = region.initial_states(system.state_names, region.mesh, {})
    horizon = region_horizon(system, region.t0)
    problem = OptimalControlProblem(system, loaded.cost)
    to = loaded.settings.to

    def optimizer(**options: object) -> TrajectoryOptimizer:
        solver = TrajectoryOptimizer(problem, {**loaded.data["to"], **options})
        solver.fork_guard = False
        return solver

    started = time.perf_counter()
    probe = optimizer(max_iter=2, stationary_retry=False)
    stationary = [x for x in states if (r := probe.solve(x, horizon)).success and r.iterations <= 1]
    print(
        f"{args.config} region {args.region}: {len(states)} points, {len(stationary)} with a stationary "
        f"naive guess ({time.perf_counter() - started:.1f} s to find them; to.max_iter {to.max_iter})"
    )
    off, on = optimizer(stationary_retry=False), optimizer(stationary_retry=True)
    kept = 0
    for x in stationary:
        plain, retried = off.solve(x, horizon), on.solve(x, horizon)
        kept += retried.stationary_retry
        state = ", ".join(f"{v:.3g}" for v in np.asarray(x))
        print(
            f"  x0 = [{state}]: retry off {plain.total_cost:.4g} ({plain.iterations} it), "
            f"on {retried.total_cost:.4g} ({retried.iterations} it, {retried.status}), "
            f"{'kept' if retried.stationary_retry else 'first kept'}, {retried.wall_time:.2f} s"
        )
    seconds = time.perf_counter() - started
    print(f"retry kept at {kept} of {len(stationary)} stationary starts; {seconds:.1f} s")


if __name__ == "__main__":
    main()
