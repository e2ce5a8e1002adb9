"""The executor contract (docs/executors.md) in code: both executors give the same phase for the same
problems, the base class's guarantees hold for any executor (checked on an in-process fake whose
workers die, stall and fail to start on cue), and no module reaches into another TO module's
private names."""

from __future__ import annotations

import ast
import dataclasses
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cacto_cli.config import load_config
from cacto_cli.errors import InternalFailure
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor_base import Executor
from cacto_cli.to.ray_pool import RayPool, ray_module
from cacto_cli.to.runner import TOPool
from cacto_cli.to.slots import Answer, Died, Event, Ready, WorkerSlot
from cacto_cli.to.tasks import (
    DIVERGED_STATUS,
    TIMEOUT_STATUS,
    WORKER_DIED_STATUS,
    Job,
    OCPTask,
    PhaseStats,
    WorkersLost,
)
from cacto_cli.to.worker import ProblemWorker

REPO = Path(__file__).resolve().parents[1]
DI = REPO / "plugins" / "double_integrator.yaml"
TOY = REPO / "plugins" / "single_integrator_1d.yaml"
H = 20
# Fields of a result that measure time rather than say what was solved.
TIMINGS = {"wall_time", "value_gradient_time", "build_time"}


# --- no private names across the TO modules -------------------------------------------------------


def _private_uses(source: str, module: str) -> list[str]:
    """``name`` of every private name (``_x``) that ``module``'s source takes from another module of
    ``cacto_cli.to``: imported from it, or read as an attribute of it."""
    package = module.rsplit(".", 1)[0]
    found: list[str] = []
    aliases: dict[str, str] = {}  # local name -> a cacto_cli.to module it stands for
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, `level - 1` packages up
                parts = package.split(".")
                named = [node.module] if node.module else []
                base = ".".join([*parts[: len(parts) - node.level + 1], *named])
            for alias in node.names:
                target = f"{base}.{alias.name}"
                if target.startswith("cacto_cli.to.") and base != "cacto_cli":
                    if base.startswith("cacto_cli.to") and base != module and alias.name.startswith("_"):
                        found.append(f"{base}.{alias.name}")
                    if base == "cacto_cli.to":  # `from cacto_cli.to import ray_pool`
                        aliases[alias.asname or alias.name] = target
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("cacto_cli.to.") and alias.asname:
                    aliases[alias.asname] = alias.name
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and aliases[node.value.id] != module
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            found.append(f"{aliases[node.value.id]}.{node.attr}")
    return found


def test_the_private_name_check_finds_what_it_looks_for() -> None:
    source = (
        "from cacto_cli.to.runner import OCPTask, _Job\n"
        "from cacto_cli.to import ray_pool\n"
        "import cacto_cli.to.worker as worker\n"
        "from . import tasks\n"
        "x = ray_pool._Actor, worker._hidden, worker.public, ray_pool.__name__\n"
    )
    assert sorted(_private_uses(source, "cacto_cli.evaluation.grid")) == [
        "cacto_cli.to.ray_pool._Actor",
        "cacto_cli.to.runner._Job",
        "cacto_cli.to.worker._hidden",
    ]
    own = "from cacto_cli.to.ray_pool import _Actor\n"  # a module's own names are its business
    assert _private_uses(own, "cacto_cli.to.ray_pool") == []
    relative = "from .runner import _Job\n"
    assert _private_uses(relative, "cacto_cli.to.ray_pool") == ["cacto_cli.to.runner._Job"]


def test_no_module_imports_a_private_name_of_a_to_module() -> None:
    offenders = []
    for path in sorted((REPO / "cacto_cli").rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        for name in _private_uses(path.read_text(), module):
            offenders.append(f"{path.relative_to(REPO)}: {name}")
    assert offenders == []


# --- the same phase on both executors -------------------------------------------------------------


def _phase_tasks(spec_source: Path) -> list[OCPTask]:
    """Naive problems, a diverged warm start (falls back), a good warm start (used as given), and an
    ill-shaped one (fails, falls back): every path of the phase but the clock and lost workers."""
    rng = np.random.default_rng(3)
    starts = [np.array([*rng.uniform(-10, 10, 2), 0.0, 0.0]) for _ in range(6)]
    tasks = [OCPTask(x, H, t0_step=i, point=100 + i) for i, x in enumerate(starts)]
    x0 = starts[0]
    tasks.append(OCPTask(x0, H, np.full((H + 1, 4), 1e7), np.full((H, 2), 1e7), point=7))
    tasks.append(OCPTask(x0, H, np.tile(x0, (H + 1, 1)), np.zeros((H, 2)), point=8))
    tasks.append(OCPTask(x0, H, np.zeros((H, 4)), np.zeros((H - 1, 2)), point=9))
    return tasks


def _same_result(a: SolveResult, b: SolveResult) -> None:
    for item in dataclasses.fields(SolveResult):
        if item.name in TIMINGS:
            continue
        x, y = getattr(a, item.name), getattr(b, item.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x is not None and y is not None, item.name
            assert np.array_equal(x, y, equal_nan=True), item.name
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), item.name
        else:
            assert x == y, item.name


def _counts(stats: PhaseStats) -> dict[str, Any]:
    return {k: v for k, v in dataclasses.asdict(stats).items() if k != "seconds"}


def _run(pool: Executor[Any], tasks: list[OCPTask]) -> tuple[list[SolveResult], dict[str, Any]]:
    with pool:
        results = pool.solve_all(tasks, value_gradients=True, fallback=True)
        return results, _counts(pool.last_phase)


@pytest.fixture(scope="module")
def di_phase() -> tuple[Any, list[OCPTask], list[SolveResult], dict[str, Any]]:
    """The phase on one local worker: what every other executor must give."""
    spec = load_config(DI, [f"task.horizon={H}"]).problem_spec
    tasks = _phase_tasks(DI)
    results, counts = _run(TOPool(spec, 1, progress="off"), tasks)
    return spec, tasks, results, counts


def test_the_reference_phase_takes_every_path(di_phase: Any) -> None:
    _, tasks, results, counts = di_phase
    assert [r.point for r in results] == [t.point for t in tasks]  # input order
    assert [r.x_init.tolist() for r in results] == [t.x_init.tolist() for t in tasks]
    diverged, warm, bad = results[6:]
    assert diverged.success and diverged.fallback and diverged.first_status == DIVERGED_STATUS
    assert warm.success and not warm.fallback
    assert bad.success and bad.fallback and bad.first_status == "Invalid_Warm_Start"
    assert diverged.total_cost == results[0].total_cost  # the same naive problem
    assert all(r.value_gradient is not None for r in results)
    assert counts["problems"] == 9 and counts["solved"] == 9 and counts["failed"] == 0
    assert counts["fallbacks"] == 2 and counts["diverged_warm_starts"] == 1
    assert counts["worker_deaths"] == 0 and counts["timeouts"] == 0


@pytest.mark.parametrize("workers", [2])
def test_two_local_workers_give_the_phase_of_one(di_phase: Any, workers: int) -> None:
    spec, tasks, expected, counts = di_phase
    results, got = _run(TOPool(spec, workers, progress="off"), tasks)
    assert got == counts
    for r, e in zip(results, expected, strict=True):
        _same_result(r, e)


def test_ray_gives_the_phase_of_the_local_pool(di_phase: Any) -> None:
    ray = ray_module()
    if ray is None:
        pytest.skip("Ray is not installed")
    if ray.is_initialized():
        pytest.skip("this process is connected to a Ray already")
    spec, tasks, expected, counts = di_phase
    # Calls of two problems: the fallbacks and the batching take the paths the local pool does not.
    results, got = _run(RayPool(spec, 2, chunk=2, progress="off"), tasks)
    assert not ray.is_initialized()
    assert got == counts
    for r, e in zip(results, expected, strict=True):
        _same_result(r, e)


# --- the base class's guarantees, on a fake executor ------------------------------------------------


class FakeSlot(WorkerSlot):
    def __init__(self, number: int) -> None:
        super().__init__()
        self.number = number


class FakeExecutor(Executor[FakeSlot]):
    """Workers in this process, solving with one shared :class:`ProblemWorker`, that die when a
    scripted problem is at the head of their call (``deaths``: index -> how often), never answer a
    call holding a ``stuck`` problem, and fail to start from launch number ``failing_from`` on."""

    def __init__(
        self,
        worker: ProblemWorker,
        spec: Any,
        workers: int,
        chunk: int = 1,
        deaths: dict[int, int] | None = None,
        stuck: set[int] | None = None,
        failing_from: int | None = None,
        replacement: float | None = None,
        replace_failed_starts: bool = False,
    ) -> None:
        super().__init__(spec, workers, "off", False)
        self.replace_failed_starts = replace_failed_starts
        self.worker = worker
        self.chunk = chunk
        self.deaths = dict(deaths or {})
        self.stuck = stuck or set()
        self.failing_from = failing_from
        self.replacement = replacement
        self.launched = 0
        self.ended: list[int] = []
        self.calls: list[list[int]] = []

    def launch(self) -> FakeSlot:
        self.launched += 1
        return FakeSlot(self.launched)

    def submit(self, slot: FakeSlot, jobs: list[Job], with_vx: bool) -> bool:
        self.calls.append([job.index for job in jobs])
        return with_vx

    def collect(self, timeout: float) -> Iterator[Event[FakeSlot]]:
        news = False
        for slot in list(self._slots):
            if not slot.ready:
                news = True
                failing = self.failing_from is not None and slot.number >= self.failing_from
                if failing:
                    yield Died(slot)
                else:
                    yield Ready(slot, self.worker.problem.n, self.worker.problem.m, pid=slot.number)
                continue
            if not slot.calls:
                continue
            call = slot.calls[0]
            indices = [job.index for job in call.jobs]
            if self.stuck & set(indices):
                continue
            news = True
            if self.deaths.get(indices[0], 0) > 0:
                self.deaths[indices[0]] -= 1
                yield Died(slot)
                continue
            answered = [(job.index, self.worker.run_guarded(job.task, call.ref)) for job in call.jobs]
            yield Answer(slot, answered, 0.001 * len(answered))
        if not news:
            time.sleep(timeout)

    def end(self, slot: FakeSlot) -> None:
        self.ended.append(slot.number)

    def shutdown(self, slots: list[FakeSlot], terminate: bool) -> None:
        self.ended.extend(slot.number for slot in slots)

    def chunk_size(self, pending: int) -> int:
        return self.chunk

    @property
    def replacement_seconds(self) -> float | None:
        return self.replacement


@pytest.fixture(scope="module")
def toy() -> tuple[Any, ProblemWorker, list[OCPTask], list[SolveResult]]:
    """The toy's problems, their results on a fake of two healthy workers, and the local pool's."""
    spec = load_config(TOY, ["task.horizon=20", "to.max_seconds=0.5"]).problem_spec
    worker = ProblemWorker(spec)
    tasks = [OCPTask(np.array([x]), 20, point=i) for i, x in enumerate((-4.0, -2.5, -1.0, 0.5, 2.0, 3.5))]
    with TOPool(spec, 1, progress="off") as pool:
        local = pool.solve_all(tasks)
    return spec, worker, tasks, local


def test_a_fake_executor_gives_the_local_pools_results(toy: Any) -> None:
    spec, worker, tasks, local = toy
    for chunk in (1, 4):
        with FakeExecutor(worker, spec, 2, chunk=chunk) as pool:
            results = pool.solve_all(tasks)
            assert pool.worker_pids == [1, 2]
        for r, e in zip(results, local, strict=True):
            _same_result(r, e)
        assert pool.ended == [1, 2]  # shut down with the context
        assert max(len(call) for call in pool.calls) == chunk


def test_a_worker_lost_once_under_a_problem_has_it_solved_again(toy: Any) -> None:
    spec, worker, tasks, local = toy
    with FakeExecutor(worker, spec, 2, deaths={2: 1}) as pool:
        results = pool.solve_all(tasks)
        assert pool.last_phase.worker_deaths == 1 and pool.last_phase.solved == len(tasks)
        assert pool.launched == 3 and 3 in pool.worker_pids  # the lost one replaced
    for r, e in zip(results, local, strict=True):
        _same_result(r, e)


def test_a_problem_that_loses_two_workers_fails_alone(toy: Any) -> None:
    spec, worker, tasks, local = toy
    with FakeExecutor(worker, spec, 1, deaths={2: 2}) as pool:
        results = pool.solve_all(tasks)
        stats = pool.last_phase
    assert results[2].status == WORKER_DIED_STATUS and not results[2].success
    assert results[2].point == 2 and math.isnan(results[2].total_cost)
    assert (stats.worker_deaths, stats.failed, stats.solved) == (2, 1, len(tasks) - 1)
    for i, (r, e) in enumerate(zip(results, local, strict=True)):
        if i != 2:
            _same_result(r, e)


def test_a_worker_lost_under_a_call_of_several_resends_each_alone(toy: Any) -> None:
    spec, worker, tasks, local = toy
    with FakeExecutor(worker, spec, 1, chunk=3, deaths={0: 1}) as pool:
        results = pool.solve_all(tasks)
    # The lost call [0, 1, 2] goes again one per call, the worker's next call [3, 4, 5] after it.
    assert pool.calls[:2] == [[0, 1, 2], [3, 4, 5]]
    assert pool.calls[2:5] == [[0], [1], [2]]
    for r, e in zip(results, local, strict=True):
        _same_result(r, e)


def test_more_deaths_than_the_budget_end_the_phase(toy: Any) -> None:
    spec, worker, tasks, _ = toy
    # One worker: the phase survives 2·1 + 2 = 4 deaths; every problem's first attempt kills one.
    with FakeExecutor(worker, spec, 1, deaths=dict.fromkeys(range(len(tasks)), 1)) as pool:
        with pytest.raises(WorkersLost, match="died 5 times in one phase"):
            pool.solve_all(tasks)
        assert pool.last_phase.worker_deaths == 5
    assert pool.worker_pids == []  # closed by the failure


def test_a_stuck_problem_times_out_alone_and_the_others_are_solved(toy: Any) -> None:
    spec, worker, tasks, local = toy
    with FakeExecutor(worker, spec, 1, chunk=3, stuck={1}) as pool:
        started = time.perf_counter()
        results = pool.solve_all(tasks, value_gradients=True)
        elapsed = time.perf_counter() - started
        stats = pool.last_phase
    assert [r.status == TIMEOUT_STATUS for r in results] == [False, True, False, False, False, False]
    assert "to.max_seconds = 0.5 s; its worker was ended" in results[1].message
    assert results[1].wall_time == 0.5 and results[1].point == 1
    assert (stats.timeouts, stats.failed, stats.worker_deaths) == (1, 1, 0)
    assert [1] in pool.calls  # sent alone after its call of three ran past the limit
    for i, (r, e) in enumerate(zip(results, local, strict=True)):
        if i != 1:
            _same_result(r, e)
    assert elapsed < 10


def test_a_timed_out_warm_start_falls_back_to_naive(toy: Any) -> None:
    spec, worker, _, local = toy
    warm = OCPTask(np.array([-4.0]), 20, np.full((21, 1), -4.0), np.zeros((20, 1)), point=0)
    with FakeExecutor(worker, spec, 1) as pool:

        def stick_the_warm_start(slot: FakeSlot, jobs: list[Job], with_vx: bool) -> bool:
            pool.stuck = {0} if jobs[0].task.has_warm_start else set()
            return FakeExecutor.submit(pool, slot, jobs, with_vx)

        pool.submit = stick_the_warm_start  # type: ignore[method-assign]
        (result,) = pool.solve_all([warm], fallback=True)
        stats = pool.last_phase
    assert result.success and result.fallback and result.first_status == TIMEOUT_STATUS
    assert (stats.timeouts, stats.fallbacks, stats.failed) == (1, 1, 0)
    _same_result(dataclasses.replace(result, fallback=False, first_status=""), local[0])


def test_no_worker_for_the_replacement_time_ends_the_phase(toy: Any) -> None:
    spec, worker, tasks, _ = toy
    # Both workers die under their first calls, and every replacement fails to start (as when the
    # nodes are gone): the executor goes on replacing them until the limit.
    pool = FakeExecutor(
        worker, spec, 2, deaths={0: 1, 2: 1}, failing_from=3, replacement=0.5, replace_failed_starts=True
    )
    with pool, pytest.raises(WorkersLost, match=r"every TO worker was lost .* within 0\.5 s"):
        pool.solve_all(tasks)


def test_a_worker_that_fails_to_start_is_a_failure_unless_the_executor_replaces_it(toy: Any) -> None:
    spec, worker, _, _ = toy
    with pytest.raises(InternalFailure, match="a TO worker died while starting"):
        FakeExecutor(worker, spec, 2, failing_from=2).start()


def test_solve_all_needs_a_started_executor(toy: Any) -> None:
    spec, worker, tasks, _ = toy
    with pytest.raises(RuntimeError, match=r"FakeExecutor\.solve_all needs the pool started"):
        FakeExecutor(worker, spec, 1).solve_all(tasks)
