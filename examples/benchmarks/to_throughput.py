"""TO throughput: the cached-solver engine against a fresh ``casadi.Opti`` problem per solve.

The baseline follows the pattern of the authors' implementation: for every initial state it builds a
new Opti problem (one constraint and one cost call per node), sets the naive warm start and solves with
IPOPT (MUMPS) under the same tolerances. The engine solves the same NLP with one solver per horizon
built once. Both run in this process, one point after the other (interleaved, so a change of machine
load hits both alike), over the Hard-Region grid of the double integrator and of the Dubins car.

    python examples/benchmarks/to_throughput.py            # full grids (several minutes)
    python examples/benchmarks/to_throughput.py --points 12 --no-fatrop
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import casadi as ca
import numpy as np

from cacto_cli.config import load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import IPOPT_SUCCESS, TrajectoryOptimizer

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"


def opti_solve(
    problem: OptimalControlProblem, to: dict, x_init: np.ndarray, horizon: int
) -> tuple[float, bool]:
    """Build a fresh Opti problem for this initial state and solve it from the naive warm start."""
    n, m = problem.n, problem.m
    opti = ca.Opti()
    xs = opti.variable(n, horizon + 1)
    us = opti.variable(m, horizon)
    opti.subject_to(xs[:, 0] == x_init)
    cost = 0
    for t in range(horizon):
        opti.subject_to(xs[:, t + 1] == problem.dynamics(xs[:, t], us[:, t]))
        cost = cost + problem.running_cost(xs[:, t], us[:, t])
    cost = cost + problem.terminal_cost(xs[:, horizon])
    opti.minimize(cost)
    opti.set_initial(xs, np.tile(x_init[:, None], (1, horizon + 1)))
    opti.set_initial(us, 0)
    ipopt = {
        "sb": "yes",
        "print_level": 0,
        "tol": to["tol"],
        "acceptable_tol": to["acceptable_tol"],
        "max_iter": to["max_iter"],
        "linear_solver": "mumps",
    }
    opti.solver("ipopt", {"print_time": False}, ipopt)
    try:
        solution = opti.solve()
        return float(solution.value(cost)), True
    except RuntimeError:  # Opti raises on any non-successful return status
        status = opti.stats().get("return_status", "")
        return float(opti.debug.value(cost)), status in IPOPT_SUCCESS


def agree(a: np.ndarray, b: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """|a − b| ≤ rtol·max(|a|, |b|) elementwise (non-finite never agrees)."""
    scale = np.maximum(np.abs(a), np.abs(b))
    return np.isfinite(a) & np.isfinite(b) & (np.abs(a - b) <= rtol * np.maximum(scale, 1e-12))


def bench_system(config: str, points: int | None, fatrop: bool) -> dict:
    loaded = load_config(PLUGINS / config)
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    to = dict(loaded.data["to"])
    horizon = loaded.system.horizon
    states = loaded.regions["hard"].initial_states(loaded.system.state_names)
    if points is not None and points < len(states):
        states = states[np.linspace(0, len(states) - 1, points).round().astype(int)]
    engines = {"ipopt": TrajectoryOptimizer(problem, {**to, "solver": "ipopt"})}
    if fatrop:
        engines["fatrop"] = TrajectoryOptimizer(problem, {**to, "solver": "fatrop"})
    costs = {name: np.empty(len(states)) for name in [*engines, "opti"]}
    ok = {name: np.zeros(len(states), bool) for name in costs}
    elapsed = dict.fromkeys(costs, 0.0)
    for i, x_init in enumerate(states):
        for name, engine in engines.items():
            start = time.perf_counter()
            result = engine.solve(x_init, horizon)  # the first call includes building the solver
            elapsed[name] += time.perf_counter() - start
            costs[name][i], ok[name][i] = result.total_cost, result.success
        start = time.perf_counter()
        costs["opti"][i], ok["opti"][i] = opti_solve(problem, to, x_init, horizon)
        elapsed["opti"] += time.perf_counter() - start
    return {
        "config": config,
        "points": len(states),
        "horizon": horizon,
        "build": {name: e.solver_for(horizon).build_time for name, e in engines.items()},
        "per_solve": {name: elapsed[name] / len(states) for name in costs},
        "costs": costs,
        "ok": ok,
    }


def report(stats: dict) -> None:
    per, costs, ok = stats["per_solve"], stats["costs"], stats["ok"]
    head = f"{stats['config']}: {stats['points']} Hard-Region points, horizon {stats['horizon']}"
    print(f"\n{head}, naive warm start")
    fails = int((~ok["opti"]).sum())
    print(f"  baseline (fresh Opti per solve): {per['opti']:.4f} s/solve, failures {fails}")
    for name in (k for k in per if k != "opti"):
        ratio = per["opti"] / per[name]
        same = agree(costs[name], costs["opti"]).mean()
        good = ok[name]
        print(
            f"  engine {name:6s}: {per[name]:.4f} s/solve (build {stats['build'][name]:.3f} s, included), "
            f"ratio {ratio:.2f}, costs agreeing with the baseline to 1e-6: {100 * same:.1f} %, "
            f"failures {int((~good).sum())}, mean cost {np.mean(costs[name][good]):.6f}"
        )
    ref = costs["ipopt"][ok["ipopt"]]
    base = np.mean(costs["opti"][ok["opti"]])
    print(f"  baseline mean cost {base:.6f}; engine ipopt mean cost {ref.mean():.6f}")
    if "fatrop" in costs:
        both = ok["ipopt"] & ok["fatrop"]
        rel = (np.mean(costs["fatrop"][ok["fatrop"]]) - ref.mean()) / abs(ref.mean())
        same = agree(costs["fatrop"][both], costs["ipopt"][both]).mean()
        print(
            f"  fatrop vs ipopt: mean cost {100 * rel:+.3f} %, agreeing to 1e-6: "
            f"{100 * same:.1f} % of points solved by both"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=None, help="evenly subsample the 176-point grids")
    parser.add_argument("--no-fatrop", action="store_true", help="skip the fatrop engine")
    parser.add_argument("--systems", default="double_integrator,dubins", help="comma-separated configs")
    args = parser.parse_args()
    print(f"casadi {ca.__version__}, python {platform.python_version()}, {platform.machine()}")
    for name in args.systems.split(","):
        report(bench_system(f"{name}.yaml", args.points, not args.no_fatrop))


if __name__ == "__main__":
    main()
