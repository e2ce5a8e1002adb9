"""The driver's own cost per problem in ``Executor.solve_all``: queue, calls, clock, results in input
order, counts and progress, without any solve or message.

An in-process executor answers every call at once with a result made beforehand, so what is timed
is the base class's bookkeeping (``cacto_cli/to/executor_base.py``, ``to/phase.py``) and nothing
else: the floor under the driver CPU per problem that ``executor_scaling.py`` prints for real
workers (there the pickling of tasks and results comes on top).

    python examples/benchmarks/executor_overhead.py
    python examples/benchmarks/executor_overhead.py --problems 20000 --workers 4
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.config import load_config
from cacto_cli.to.executor_base import Executor
from cacto_cli.to.slots import Answer, Event, Ready, WorkerSlot
from cacto_cli.to.tasks import Job, OCPTask, failed_result

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"


class InstantExecutor(Executor[WorkerSlot]):
    """Workers that answer every call at once with a copy of one result."""

    def __init__(self, spec: Any, workers: int, chunk: int, result: Any) -> None:
        super().__init__(spec, workers, "off", False)
        self.chunk = chunk
        self.result = result

    def launch(self) -> WorkerSlot:
        return WorkerSlot()

    def submit(self, slot: WorkerSlot, jobs: list[Job], with_vx: bool) -> None:
        return None

    def collect(self, timeout: float) -> Iterator[Event[WorkerSlot]]:
        for slot in list(self._slots):
            if not slot.ready:
                yield Ready(slot, 1, 1)
            elif slot.calls:
                answered = [(job.index, self.result) for job in slot.calls[0].jobs]
                yield Answer(slot, answered, 0.0)

    def end(self, slot: WorkerSlot) -> None:
        pass

    def shutdown(self, slots: list[WorkerSlot], terminate: bool) -> None:
        pass

    def chunk_size(self, pending: int) -> int:
        return self.chunk


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--problems", type=int, default=5000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    spec = load_config(PLUGINS / "single_integrator_1d.yaml").problem_spec
    tasks = [OCPTask(np.array([float(i % 7)]), 20) for i in range(args.problems)]
    result = failed_result(tasks[0], 1, 1, "Solve_Succeeded", "")
    result.success, result.iterations = True, 5
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    print(f"{args.problems} problems, {args.workers} workers, median of {args.repeats} repeats")
    for chunk in (1, 8):
        with InstantExecutor(spec, args.workers, chunk, result) as pool:
            seconds = []
            for _ in range(args.repeats):
                started = time.process_time()
                pool.solve_all(tasks, value_gradients=False)
                seconds.append(time.process_time() - started)
            assert pool.last_phase.solved == args.problems
        per_problem = statistics.median(seconds) / args.problems * 1e6
        print(f"  calls of {chunk}: {per_problem:6.1f} µs of driver CPU per problem")


if __name__ == "__main__":
    main()
