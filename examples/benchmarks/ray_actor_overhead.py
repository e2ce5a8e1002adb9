"""Where a Ray actor's TO time goes against a local worker's: the DI Hard Region (176 problems) on
pools of 2 workers, solved in turn (the order reversed every repeat), with the CPU time of the
driver and of the workers' processes (every thread) and the solves' own wall time per problem.

Pools: ``local`` (the local pool), ``local_nice15`` (the same with its workers at nice 15, Ray's
default ``worker_niceness``), ``ray`` (as shipped) and ``ray_nice0`` (actors started with
``RAY_worker_niceness=0``). Ray runs in this process, never joining another cluster.

    python examples/benchmarks/ray_actor_overhead.py --repeats 12
    python examples/benchmarks/ray_actor_overhead.py --pools local,ray
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from executor_scaling import di_hard_region

from cacto_cli.to.ray_pool import RayPool, _Actor, ray_module
from cacto_cli.to.runner import TOPool
from cacto_cli.to.worker import WORKER_THREADS

TICKS = os.sysconf("SC_CLK_TCK")
POOLS = ("local", "local_nice15", "ray", "ray_nice0")


def process_cpu(pid: int) -> float:
    """User + system CPU seconds of a process, all its threads."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


class NicenessPool(RayPool):
    """A RayPool whose actors start with extra environment variables (``RAY_worker_niceness``)."""

    def __init__(self, spec: object, workers: int, extra_env: dict[str, str]) -> None:
        super().__init__(spec, workers, progress="off")  # type: ignore[arg-type]
        self.extra_env = extra_env

    def _new_actor(self) -> _Actor:
        env = {k: v for k, v in WORKER_THREADS.items() if k not in os.environ} | self.extra_env
        handle = self._remote_class.options(runtime_env={"env_vars": env}).remote(self.spec)
        return _Actor(handle, handle.ready.remote())


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--pools", default=",".join(POOLS), help=f"a comma list of {', '.join(POOLS)}")
    args = parser.parse_args()
    names = args.pools.split(",")
    unknown = [n for n in names if n not in POOLS]
    if unknown or "local" not in names:
        raise SystemExit(f"--pools: one of {', '.join(POOLS)} each, local among them; got {args.pools}")
    ray = ray_module()
    if ray is None:
        raise SystemExit("Ray is not installed: pip install 'cacto[ray]'")
    spec, tasks = di_hard_region()
    actors = 2 * sum(n.startswith("ray") for n in names)
    ray.init(address="local", num_cpus=max(actors, 1), include_dashboard=False, log_to_driver=False)
    pools: dict[str, TOPool | RayPool] = {}
    for name in names:
        if name.startswith("local"):
            pool: TOPool | RayPool = TOPool(spec, 2, progress="off")
        else:
            extra = {"RAY_worker_niceness": "0"} if name == "ray_nice0" else {}
            pool = NicenessPool(spec, 2, extra)
        pool.start()
        if name == "local_nice15":
            for pid in pool.worker_pids:
                os.setpriority(os.PRIO_PROCESS, pid, 15)
        nice = [os.getpriority(os.PRIO_PROCESS, pid) for pid in pool.worker_pids]
        pool.solve_all(tasks, value_gradients=False)  # builds the solvers
        pools[name] = pool
        print(f"{name}: workers at nice {nice}", flush=True)
    figures: dict[str, dict[str, list[float]]] = {
        n: {"rate": [], "driver": [], "workers": [], "solve": []} for n in names
    }
    costs: dict[str, list[float]] = {}
    try:
        for repeat in range(args.repeats):
            for name in names if repeat % 2 == 0 else names[::-1]:
                pool = pools[name]
                pids = pool.worker_pids
                before = {pid: process_cpu(pid) for pid in pids}
                started, cpu = time.perf_counter(), time.process_time()
                results = pool.solve_all(tasks, value_gradients=False)
                seconds, driver = time.perf_counter() - started, time.process_time() - cpu
                workers = sum(process_cpu(pid) - before[pid] for pid in pids)
                count = len(tasks)
                record = figures[name]
                record["rate"].append(count / seconds)
                record["driver"].append(1000 * driver / count)
                record["workers"].append(1000 * workers / count)
                record["solve"].append(1000 * sum(r.wall_time for r in results) / count)
                costs[name] = [r.total_cost for r in results]
                print(f"  repeat {repeat + 1} {name:12s} {count / seconds:6.2f} problems/s", flush=True)
    finally:
        for pool in pools.values():
            pool.close()
        ray.shutdown()
    local = statistics.median(figures["local"]["rate"])
    print("\nmedians over the repeats, per problem (ms): driver CPU, workers' CPU, the solves' wall time")
    for name, record in figures.items():
        rate = statistics.median(record["rate"])
        same = np.array_equal(costs[name], costs["local"], equal_nan=True)
        print(
            f"{name:12s} {rate:6.2f} problems/s ({rate / local:.3f} of local)  driver "
            f"{statistics.median(record['driver']):.2f}  workers {statistics.median(record['workers']):.2f}  "
            f"solves {statistics.median(record['solve']):.2f}  same costs as local: {same}"
        )


if __name__ == "__main__":
    main()
