"""TO executors: problems per second with 1 and 2 workers, local processes and Ray actors.

Two workloads: the double integrator's Hard Region (176 problems, H = 200, naive warm start) and a
car TO phase (initial states and start steps drawn as training's first phase draws them, naive
warm start, V_x computed as in training). Each executor is started once (its start-up is printed
apart) and every workload is solved ``--repeats`` times in every executor, interleaved (executor
after executor within a repeat), so that a change of machine load hits all of them alike; the
first repeat includes building the solvers (one per horizon and worker), the later ones show the
steady state of a training run, whose pool lives across phases. Ray runs in this process with as
many logical CPUs as there are actors (``ray.init(num_cpus=3)``), so both Ray pools exist at once.

The end prints a model of the car's default run (``plugins/dubins.yaml``: 250 problems per phase,
the update schedule to ``max_updates``) on W workers, Amdahl's law with the serial part measured:
the updates (``--ms-per-update``, docs/performance.md's compiled car figure by default), the policy
rollouts of a phase (``--rollout-seconds``, from the car runs' metrics) and the driver's CPU time
per problem (dispatch, measured here on Ray), with each phase lasting at least its slowest solve.

    python examples/benchmarks/executor_scaling.py                       # DI 176 + car 60, 3 repeats
    python examples/benchmarks/executor_scaling.py --car-problems 250 --repeats 2
    python examples/benchmarks/executor_scaling.py --no-ray          # local pools only
    python examples/benchmarks/executor_scaling.py --car-problems 0  # the double integrator only
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from cacto_cli.config import load_config
from cacto_cli.evaluation.grid import GridSpec, region_horizon
from cacto_cli.learning.schedules import updates_for_iteration
from cacto_cli.to.ray_pool import RayPool, ray_module
from cacto_cli.to.runner import OCPTask, TOPool

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"


def di_hard_region() -> tuple[object, list[OCPTask]]:
    loaded = load_config(PLUGINS / "double_integrator.yaml")
    region = GridSpec("hard").check(loaded)
    horizon = region_horizon(loaded.system, region.t0)
    states = region.initial_states(loaded.system.state_names, None, {})
    return loaded.problem_spec, [OCPTask(x, horizon, point=i) for i, x in enumerate(states)]


def car_phase(count: int, seed: int) -> tuple[object, list[OCPTask]]:
    """Initial states uniform in the sampling box, start steps as `to_phase.sample_problems`."""
    loaded = load_config(PLUGINS / "dubins.yaml")
    system = loaded.system
    rng = np.random.default_rng(seed)
    x_init = rng.uniform(system.sampling_low, system.sampling_high, size=(count, system.n))
    t0 = rng.integers(1, system.horizon, size=count)
    t0[rng.random(count) < loaded.settings.training.full_horizon_fraction] = 0
    tasks = [OCPTask(x, int(system.horizon - s), t0_step=int(s)) for x, s in zip(x_init, t0, strict=True)]
    return loaded.problem_spec, tasks


def car_run_model(
    seconds_per_problem: float,
    slowest_solve: float,
    dispatch_seconds: float,
    ms_per_update: float,
    rollout_seconds: float,
) -> None:
    """Print T(W) for the car's default run on W workers (Amdahl with the measured serial part)."""
    training = load_config(PLUGINS / "dubins.yaml").settings.training
    schedule, phases, updates = training.updates_per_iteration, 0, 0
    while updates < training.max_updates:
        updates += updates_for_iteration(schedule, phases)
        phases += 1
    updates = training.max_updates  # the last iteration stops at max_updates
    problems = phases * training.e_update
    serial = updates * ms_per_update / 1000 + phases * rollout_seconds + problems * dispatch_seconds
    work = problems * seconds_per_problem

    def total(workers: int) -> float:
        per_phase = max(training.e_update * seconds_per_problem / workers, slowest_solve)
        return serial + phases * per_phase

    print(
        f"\nmodel of the car's default run: {phases} phases of {training.e_update} problems, "
        f"{updates} updates"
    )
    print(
        f"  serial {serial / 60:.1f} min (updates {updates * ms_per_update / 60000:.1f}, rollouts "
        f"{phases * rollout_seconds / 60:.2f}, dispatch {problems * dispatch_seconds / 60:.2f}); "
        f"TO {work / 3600:.2f} CPU-hours ({seconds_per_problem:.2f} s per problem); parallel fraction "
        f"{work / (work + serial):.4f}; each phase at least its slowest solve, {slowest_solve:.1f} s"
    )
    print(f"  {'workers':>7s} {'hours':>7s} {'vs 2':>6s} {'TO share':>8s}")
    for workers in (1, 2, 4, 8, 16, 32, 64, 128, 256):
        hours = total(workers) / 3600
        print(
            f"  {workers:7d} {hours:7.2f} {total(2) / total(workers):6.2f} {1 - serial / total(workers):8.2f}"
        )
    print(f"  limit (infinitely many workers): {(serial + phases * slowest_solve) / 3600:.2f} hours")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--car-problems",
        type=int,
        default=60,
        help="problems of the car phase (training: 250; 0: none, no model)",
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--chunk", type=int, default=0, help="executor.chunk of Ray (0: by the queue and the solve time)"
    )
    parser.add_argument("--no-ray", action="store_true", help="local pools only")
    parser.add_argument("--ms-per-update", type=float, default=1.51, help="model: car update, compiled")
    parser.add_argument("--rollout-seconds", type=float, default=1.0, help="model: rollouts of a car phase")
    args = parser.parse_args()

    ray = None if args.no_ray else ray_module()
    if not args.no_ray and ray is None:
        raise SystemExit("Ray is not installed: pip install 'cacto[ray]' (or pass --no-ray)")
    workloads = {"DI Hard Region (176)": di_hard_region()}
    if args.car_problems > 0:
        workloads[f"car phase ({args.car_problems})"] = car_phase(args.car_problems, args.seed)
    executors = [("local", 1), ("local", 2)] + ([("ray", 1), ("ray", 2)] if ray is not None else [])
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    if ray is not None:
        started = time.perf_counter()
        # "local": a Ray of its own, not the last cluster started on this machine (e.g. by tests).
        ray.init(
            address="local", num_cpus=3, include_dashboard=False, log_to_driver=False, logging_level="WARNING"
        )
        print(f"ray {ray.__version__}: ray.init {time.perf_counter() - started:.1f} s")

    rates: dict[tuple[str, str, int], list[float]] = {}
    answers: dict[tuple[str, str, int], list[float]] = {}
    driver: dict[tuple[str, str], list[float]] = {}  # the driver's CPU seconds per problem
    slowest: dict[str, float] = {}
    for name, (spec, tasks) in workloads.items():
        pools = {}
        for kind, workers in executors:
            started = time.perf_counter()
            pool = (
                RayPool(spec, workers, chunk=args.chunk, progress="off")
                if kind == "ray"
                else TOPool(spec, workers, progress="off")
            )
            pool.start()
            pools[kind, workers] = pool
            print(f"{name}: {kind} with {workers} started in {time.perf_counter() - started:.1f} s")
        try:
            for repeat in range(args.repeats):
                for (kind, workers), pool in pools.items():
                    with_vx = name.startswith("car")
                    started, cpu = time.perf_counter(), time.process_time()
                    results = pool.solve_all(tasks, value_gradients=with_vx)
                    seconds = time.perf_counter() - started
                    rates.setdefault((name, kind, workers), []).append(len(tasks) / seconds)
                    driver.setdefault((name, kind), []).append((time.process_time() - cpu) / len(tasks))
                    slowest[name] = max(
                        slowest.get(name, 0.0), *(r.wall_time + r.value_gradient_time for r in results)
                    )
                    answers[name, kind, workers] = [r.total_cost for r in results]
                    solved = sum(r.success for r in results)
                    print(
                        f"  repeat {repeat + 1} {kind:5s} {workers}: {len(tasks) / seconds:6.2f} problems/s "
                        f"({seconds:.1f} s, {solved}/{len(tasks)} solved)"
                    )
        finally:
            for pool in pools.values():
                pool.close()

    print("\nproblems/s (first repeat: solvers built; steady: median of the later repeats)")
    print(f"{'workload':26s} {'executor':8s} {'workers':>7s} {'first':>8s} {'steady':>8s}")
    steady: dict[tuple[str, str, int], float] = {}
    for (name, kind, workers), values in rates.items():
        later = values[1:] or values
        steady[name, kind, workers] = statistics.median(later)
        print(f"{name:26s} {kind:8s} {workers:7d} {values[0]:8.2f} {steady[name, kind, workers]:8.2f}")
    print()
    for name in workloads:
        for kind in ("local", "ray"):
            if (name, kind, 2) in steady:
                ratio = steady[name, kind, 2] / steady[name, kind, 1]
                print(f"{name}: {kind} 2 workers / 1 worker = {ratio:.2f}")
        if (name, "ray", 2) in steady:
            print(
                f"{name}: ray / local at 2 workers = {steady[name, 'ray', 2] / steady[name, 'local', 2]:.2f}"
            )
            same = all(
                np.array_equal(answers[name, "local", 1], answers[name, kind, w], equal_nan=True)
                for kind, w in executors
            )
            print(f"{name}: the same costs from every executor: {same}")
        for kind in ("local", "ray"):
            if (name, kind) in driver:
                ms = 1000 * statistics.median(driver[name, kind])
                print(f"{name}: driver CPU per problem with {kind}: {ms:.2f} ms")
    car = next((name for name in workloads if name.startswith("car")), None)
    if car is None:
        return
    dispatch_kind = "ray" if (car, "ray") in driver else "local"
    car_run_model(
        1 / steady[car, "local", 1],
        slowest[car],
        statistics.median(driver[car, dispatch_kind]),
        args.ms_per_update,
        args.rollout_seconds,
    )


if __name__ == "__main__":
    main()
