"""TO on the DI, the car, the 3-DOF arm and the UR5: the engine against IPOPT and crocoddyl's BoxFDDP.

Every system at its shipped config's full horizon and dt, from the same seeded initial states
(``default_rng(seed).uniform`` over the system's sampling box, as the trainer draws them), naive
warm start (states x0, controls 0):

- the engine as configured (``TrajectoryOptimizer``; the in-process API, fatrop's solves bounded
  by ``to.max_seconds`` through a forked child), in a fresh process per system and variant so that
  no build is shared: build seconds apart from per-solve seconds, iterations, final cost, status,
  and max |u_j| / u_max,j over the nodes (the actuator limits respected where it is ≤ 1);
- each ``--variants`` entry the same way (comma-separated KEY=VALUE overrides; ``configured`` is
  the config as shipped), with ratios against the first variant; ``--set`` applies to all;
- (a) IPOPT on the same formulation: the first variant with ``to.solver=ipopt`` (``--no-ipopt``
  leaves it out);
- (b) for the arm and the UR5, crocoddyl's ``SolverBoxFDDP`` on the same model (pinocchio from the
  same URDF, same dt and horizon, semi-implicit Euler, the engine's own running and terminal cost
  as serialized CasADi functions in a custom action model, the torque limits as box bounds),
  in the venv given by ``--crocoddyl-venv`` (created there on first use: crocoddyl 3.2 with
  pinocchio 4.0.0, which 3.2 needs, and this casadi). Its cost is evaluated again with the engine's
  cost function on its trajectory, and both figures are printed as a check.

It prints one table per system and a summary of issue 25's targets.

    python examples/benchmarks/robot_to.py --crocoddyl-venv ~/.cache/cacto/crocoddyl-venv
    python examples/benchmarks/robot_to.py --systems manipulator_3dof \
        --variants configured to.control_bounds=hard
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
PLUGINS = ROOT / "plugins"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from robot_to_report import IPOPT_TWIN, ROBOTS, print_system, print_targets  # noqa: E402

CROCODDYL_RUNNER = Path(__file__).resolve().with_name("robot_to_crocoddyl.py")
# System (its shipped config's stem) -> default number of initial states.
SYSTEMS = {"double_integrator": 10, "dubins": 10, "manipulator_3dof": 10, "ur5": 5}
CROCODDYL_PACKAGES = ("crocoddyl==3.2.*", "pin==4.0.0")  # crocoddyl 3.2 segfaults with pin 4.1
CONFIGURED = "configured"


def initial_states(config: Path, count: int, seed: int) -> list[list[float]]:
    """``count`` states from default_rng(seed).uniform over the config's sampling box."""
    import numpy as np

    from cacto_cli.config import load_config

    system = load_config(config).system
    rng = np.random.default_rng(seed)
    return rng.uniform(system.sampling_low, system.sampling_high, (count, system.n)).tolist()


def measure(request: dict[str, Any]) -> dict[str, Any]:
    """In this (fresh) process: build the full horizon's solver once, then solve every state."""
    import numpy as np

    from cacto_cli.config import load_config
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.to.engine import TrajectoryOptimizer

    loaded = load_config(request["config"], request["overrides"])
    system = loaded.system
    optimizer = TrajectoryOptimizer(OptimalControlProblem(system, loaded.cost), loaded.settings.to)
    if request.get("unbounded"):
        optimizer.fork_guard = False  # the solver alone: no forked child, to.max_seconds not held
    horizon = system.horizon
    started = time.perf_counter()
    optimizer.solver_for(horizon)
    build = time.perf_counter() - started
    u_max = np.asarray(system.control_max, dtype=float)
    solves = []
    for x0 in request["states"]:
        result = optimizer.solve(np.asarray(x0), horizon)
        controls = np.abs(result.controls) / u_max
        solves.append(
            {
                "seconds": result.wall_time,
                "iterations": result.iterations,
                "cost": result.total_cost,
                "status": result.status,
                "success": result.success,
                "u_ratio": float(controls.max()) if np.all(np.isfinite(controls)) else math.nan,
            }
        )
    to = loaded.settings.to
    shape = {"horizon": horizon, "dt": system.dt, "u_max": u_max.tolist()}
    return {"solver": to.solver, "max_seconds": to.seconds_limit, "build": build, "solves": solves, **shape}


def in_fresh_process(request: dict[str, Any], timeout: float) -> dict[str, Any]:
    """``measure`` in a new Python process (one thread for BLAS/OpenMP, as the TO workers run)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as handle:
        json.dump(request, handle)
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--child", handle.name],
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        raise SystemExit(f"the engine's process for {request['config']} ran past {timeout:g} s") from None
    finally:
        os.unlink(handle.name)
    if out.returncode != 0:
        tail = out.stderr.strip().splitlines()[-1:] or ["(no output)"]
        raise SystemExit(f"the engine's process for {request['config']} failed: {tail[0]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def crocoddyl_python(venv: Path) -> Path:
    """The venv's python, with crocoddyl 3.2, pinocchio 4.0.0 and this casadi installed (once)."""
    import casadi

    python = venv / "bin" / "python"
    probe = "import crocoddyl, pinocchio, casadi; print(casadi.__version__)"
    if python.exists():
        found = subprocess.run([python, "-c", probe], capture_output=True, text=True)
        if found.returncode == 0 and found.stdout.strip() == casadi.__version__:
            return python
    print(f"# creating crocoddyl's venv in {venv} (python -m venv, pip install from PyPI)", flush=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    packages = [*CROCODDYL_PACKAGES, f"casadi=={casadi.__version__}", "numpy"]
    subprocess.run([python, "-m", "pip", "install", "-q", *packages], check=True)
    return python


def robot_request(
    config: Path, overrides: list[str], states: list[list[float]], folder: Path
) -> dict[str, Any]:
    """What the crocoddyl runner needs: the URDF, the model's options and the cost as CasADi files."""
    import casadi as ca

    from cacto_cli.config import load_config
    from cacto_plugins import urdf_dynamics as ud

    loaded = load_config(config, overrides)
    system, options, task = loaded.system, loaded.data["system"], loaded.data["task"]
    if task["integrator"] != "semi_implicit_euler" or task["substeps"] != 1:
        raise SystemExit(f"{config.name}: the crocoddyl model is semi-implicit Euler with one substep")
    urdf = ud.resolve_urdf(str(options["urdf"]))
    description = ud.read_urdf(urdf)
    joints = ud.select_joints(description, list(options["joints"]))
    damping = options["damping"] or [description.joint(j).damping for j in joints]
    if len(damping) == 1:
        damping = damping * len(joints)
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    running = loaded.cost.running(x, u)
    l_x, l_u = ca.gradient(running, x), ca.gradient(running, u)
    terminal = loaded.cost.terminal(x)
    l_tx = ca.gradient(terminal, x)
    files = {"running": str(folder / "running.casadi"), "terminal": str(folder / "terminal.casadi")}
    derivatives = [running, l_x, l_u, ca.jacobian(l_x, x), ca.jacobian(l_u, u), ca.jacobian(l_x, u)]
    ca.Function("l", [x, u], derivatives).save(files["running"])
    ca.Function("l_T", [x], [terminal, l_tx, ca.jacobian(l_tx, x)]).save(files["terminal"])
    return {
        "urdf": str(urdf),
        "joints": joints,
        "gravity": list(options["gravity"]),
        "damping": list(damping),
        "dt": system.dt,
        "horizon": system.horizon,
        "u_max": list(system.control_max),
        "max_iter": loaded.settings.to.iteration_limit,
        "th_stop": 1e-9,
        "states": states,
        **files,
    }


def run_crocoddyl(
    python: Path, config: Path, overrides: list[str], states: list[list[float]], timeout: float
) -> dict[str, Any]:
    """BoxFDDP in the venv; each trajectory's cost evaluated again with the engine's cost function."""
    import numpy as np

    from cacto_cli.config import load_config
    from cacto_cli.problem import OptimalControlProblem

    with tempfile.TemporaryDirectory(prefix="cacto-crocoddyl-") as folder:
        request = robot_request(config, overrides, states, Path(folder))
        path = Path(folder) / "request.json"
        path.write_text(json.dumps(request), encoding="utf-8")
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        env.pop("PYTHONPATH", None)  # the venv's own packages, not this checkout's
        try:
            out = subprocess.run(
                [python, CROCODDYL_RUNNER, str(path)],
                capture_output=True,
                text=True,
                env=env,
                timeout=timeout,
            )
        except subprocess.TimeoutExpired:
            raise SystemExit(f"crocoddyl's process for {config.name} ran past {timeout:g} s") from None
    if out.returncode != 0:
        tail = out.stderr.strip().splitlines()[-1:] or [f"exit code {out.returncode}"]
        raise SystemExit(f"crocoddyl's process for {config.name} failed: {tail[0]}")
    reply = json.loads(out.stdout.strip().splitlines()[-1])
    loaded = load_config(config, overrides)
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    u_max = np.asarray(loaded.system.control_max, dtype=float)
    solves, cost_gap, state_gap = [], 0.0, 0.0
    for x0, found in zip(states, reply["results"], strict=True):
        xs, us = np.asarray(found["states"]), np.asarray(found["controls"])
        ours = float(problem.trajectory_costs(xs, us).sum())
        cost_gap = max(cost_gap, abs(ours - found["cost"]) / max(abs(ours), 1e-12))
        rolled = [np.asarray(x0, dtype=float)]
        for control in us:  # the engine's dynamics (adam) on crocoddyl's controls
            rolled.append(problem.step(rolled[-1][None, :], control[None, :])[0])
        state_gap = max(state_gap, float(np.abs(np.asarray(rolled) - xs).max()))
        solves.append(
            {
                "seconds": found["seconds"],
                "iterations": found["iterations"],
                "cost": ours,
                "status": "converged" if found["converged"] else "not_converged",
                "success": found["converged"],
                "u_ratio": float((np.abs(us) / u_max).max()),
                "crocoddyl_cost": found["cost"],
                "model_seconds": found.get("model_seconds", math.nan),
            }
        )
    return {
        "solver": "BoxFDDP",
        "max_seconds": math.inf,
        "build": math.nan,
        "solves": solves,
        "versions": reply["versions"],
        "cost_check": cost_gap,
        "dynamics_check": state_gap,
    }


def parse_variants(raw: list[str], common: list[str], ipopt: bool) -> dict[str, list[str]]:
    """Label -> overrides for each variant; the first variant's IPOPT twin appended when asked."""
    variants: dict[str, list[str]] = {}
    for entry in raw:
        keys = [] if entry == CONFIGURED else [part.strip() for part in entry.split(",") if part.strip()]
        for key in keys:
            if "=" not in key:
                raise ValueError(f"--variants {entry!r}: {key!r} is not KEY=VALUE")
        variants[entry] = [*common, *keys]
    first = next(iter(variants.values()))
    if ipopt and "to.solver=ipopt" not in first:
        twin = [o for o in first if not o.startswith("to.solver=")] + ["to.solver=ipopt"]
        if twin not in variants.values():
            variants[IPOPT_TWIN] = twin
    return variants


def report(results: dict[str, dict[str, dict[str, Any]]], seed: int) -> None:
    """The tables and the targets of measured results."""
    for name, methods in results.items():
        print_system(name, f"plugins/{name}.yaml", methods, seed)
    print_targets(results)


def check_overrides(systems: list[str], variants: dict[str, list[str]]) -> None:
    """Load every system's config with every variant's overrides (a bad one: UserInputError)."""
    from cacto_cli.config import load_config

    for name in systems:
        for overrides in variants.values():
            load_config(PLUGINS / f"{name}.yaml", overrides)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", nargs="*", default=list(SYSTEMS), choices=list(SYSTEMS))
    parser.add_argument("--states", type=int, help="initial states per system (default: 10, UR5 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--set",
        dest="common",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every variant (repeatable)",
    )
    parser.add_argument(
        "--variants",
        nargs="*",
        default=[CONFIGURED],
        help="variants to compare, each 'configured' or comma-separated KEY=VALUE overrides",
    )
    parser.add_argument(
        "--no-ipopt", action="store_true", help="leave out the IPOPT run of the first variant"
    )
    parser.add_argument("--crocoddyl-venv", type=Path, help="venv for crocoddyl (created on first use)")
    parser.add_argument(
        "--unbounded",
        action="store_true",
        help="fatrop solves in the calling process, not a forked child (times the solver alone;"
        " to.max_seconds then does not hold)",
    )
    parser.add_argument("--json", type=Path, help="also write every figure to this JSON file")
    parser.add_argument("--report", type=Path, help="print the tables of a --json file again, run nothing")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(json.loads(Path(args.child).read_text(encoding="utf-8")))))
        return
    if args.report:
        report(json.loads(args.report.read_text(encoding="utf-8"))["results"], args.seed)
        return
    import casadi

    from cacto_cli.errors import UserInputError

    if args.states is not None and args.states < 1:
        parser.error(f"--states must be at least 1, got {args.states}")
    try:
        variants = parse_variants(args.variants, args.common, not args.no_ipopt)
        check_overrides(args.systems, variants)
    except (ValueError, UserInputError) as exc:
        parser.error(str(exc))
    python = crocoddyl_python(args.crocoddyl_venv.expanduser()) if args.crocoddyl_venv else None
    print(
        f"# {platform.node()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f},"
        f" casadi {casadi.__version__}, python {platform.python_version()}"
    )
    print("# full horizon, naive warm start; times in seconds; a fresh process per system and variant")
    if args.unbounded:
        print("# --unbounded: fatrop solves without the forked child that holds to.max_seconds")
    if python is None and any(s in ROBOTS for s in args.systems):
        print("# crocoddyl: skipped (give --crocoddyl-venv DIR to compare with SolverBoxFDDP)")
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for name in args.systems:
        config = PLUGINS / f"{name}.yaml"
        states = initial_states(config, args.states or SYSTEMS[name], args.seed)
        timeout = 900 + 120 * len(states)
        methods = {}
        for label, overrides in variants.items():
            methods[label] = in_fresh_process(
                {
                    "config": str(config),
                    "overrides": overrides,
                    "states": states,
                    "unbounded": args.unbounded,
                },
                timeout,
            )
        if python is not None and name in ROBOTS:
            methods["BoxFDDP"] = run_crocoddyl(python, config, args.common, states, timeout)
        results[name] = methods
        print_system(name, f"plugins/{name}.yaml", methods, args.seed)
        sys.stdout.flush()
    print_targets(results)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")
    if args.json:
        args.json.write_text(
            json.dumps({"variants": variants, "results": results}, indent=1), encoding="utf-8"
        )


if __name__ == "__main__":
    main()
