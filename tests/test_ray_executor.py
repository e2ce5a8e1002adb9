"""``executor.kind: ray``: the same results as the local pool on a two-node cluster, lost actors and
nodes, and a clear error without Ray.

The cluster (``ray.cluster_utils.Cluster``: a head and one more node, one CPU each, on this machine)
is started once for the module and costs about 10-20 s of the suite; the other tests use the toy
problem or the double integrator on a coarse grid.
"""

from __future__ import annotations

import csv
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.reporting import Reporter
from cacto_cli.to import ray_pool
from cacto_cli.to.ray_pool import RayPool, RayWorker
from cacto_cli.to.runner import TIMEOUT_STATUS, OCPTask, TOPool, WorkersLost

TOY = "plugins/single_integrator_1d.yaml"
DI = "plugins/double_integrator.yaml"
QUIET = Reporter(quiet=True)


def set_options(overrides: list[str]) -> list[str]:
    return [part for item in overrides for part in ("--set", item)]


def test_kind_ray_without_ray_is_one_line_naming_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    run = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["train", TOY, "--run-dir", str(run), *set_options([*TINY_TOY, "executor.kind=ray"])]
    )
    assert result.exit_code == 2, result.output
    assert "executor.kind" in result.stderr and "pip install 'cacto[ray]'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert not run.exists()  # refused before the run directory is created
    grid = CliRunner().invoke(
        app, ["grid-eval", DI, "--mesh", "5", "--out", str(tmp_path / "g"), "--set", "executor.kind=ray"]
    )
    assert grid.exit_code == 2 and "cacto[ray]" in grid.stderr


@pytest.fixture(scope="module")
def cluster() -> Iterator[object]:
    """Two 1-CPU nodes on this machine, the test process connected as the driver."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    made = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    made.add_node(num_cpus=1)
    made.wait_for_nodes()
    ray.init(address=made.address, log_to_driver=False, logging_level="WARNING")
    yield made
    ray.shutdown()
    made.shutdown()


def _weights(path: Path) -> dict[str, torch.Tensor]:
    checkpoint = load_checkpoint(path)
    return {
        f"{name}.{key}": value
        for name in ("actor", "critic", "target_critic")
        for key, value in getattr(checkpoint, name).state_dict().items()
    }


@pytest.fixture(scope="module")
def toy_runs(cluster: object, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny toy run trained with the local pool and on the cluster, same seed."""
    root = tmp_path_factory.mktemp("runs")
    ray_options = [*TINY_TOY, "executor.kind=ray", "executor.workers=2", "executor.chunk=2"]
    runs = {}
    for kind, overrides in (("local", TINY_TOY), ("ray", ray_options)):
        outcome = start_training(Path(TOY), root / kind, seed=4, overrides=overrides, reporter=QUIET)
        assert outcome.finished and outcome.to_episodes == 12
        runs[kind] = root / kind
    return runs


def test_training_on_ray_gives_the_buffer_and_weights_of_local(toy_runs: dict[str, Path]) -> None:
    a, b = (ReplayBuffer.load(toy_runs[kind] / "buffer.h5") for kind in ("local", "ray"))
    assert (a.size, a.total_added) == (b.size, b.total_added) and a.size > 0
    for key in a.data:
        assert np.array_equal(a.data[key], b.data[key]), key
    wa, wb = (_weights(toy_runs[kind] / "checkpoints/0000040.h5") for kind in ("local", "ray"))
    assert wa.keys() == wb.keys()
    for key in wa:
        assert torch.equal(wa[key], wb[key]), key


def _rows(path: Path) -> list[list[str]]:
    """A grid CSV without its time column (the only one that may differ between two solves)."""
    rows = list(csv.reader(path.open()))
    drop = rows[0].index("time_s") if "time_s" in rows[0] else None
    return [[cell for i, cell in enumerate(row) if i != drop] for row in rows]


def test_grid_eval_on_ray_equals_local_point_by_point(toy_runs: dict[str, Path], tmp_path: Path) -> None:
    # Each run evaluated on its own executor (each has its own cache of naive grids).
    modes = {
        "config": (lambda kind: [DI, "--mesh", "5"], "grid.csv"),
        "run": (
            lambda kind: [str(toy_runs[kind]), "--region", "line", "--warm-start", "both"],
            "comparison.csv",
        ),
    }
    for name, (arguments, table) in modes.items():
        tables = []
        for kind in ("local", "ray"):
            out = tmp_path / f"{name}-{kind}"
            command = ["grid-eval", *arguments(kind), "--out", str(out), "--set", f"executor.kind={kind}"]
            result = CliRunner().invoke(app, command)
            assert result.exit_code == 0, result.output
            tables.append(_rows(out / table))
        assert len(tables[0]) > 5 and tables[0] == tables[1], name


def test_evaluate_on_ray_equals_local(toy_runs: dict[str, Path], tmp_path: Path) -> None:
    tables = {}
    for kind in ("local", "ray"):
        out = tmp_path / kind
        command = ["evaluate", str(toy_runs[kind]), "--out", str(out), "--set", f"executor.kind={kind}"]
        result = CliRunner().invoke(app, command)
        assert result.exit_code == 0, result.output
        tables[kind] = [_rows(out / "evaluate.csv"), _rows(out / "toy.csv")]
    assert len(tables["local"][1]) > 100 and tables["local"] == tables["ray"]


def _di_tasks(count: int) -> list[OCPTask]:
    rng = np.random.default_rng(1)
    return [
        OCPTask(np.array([*rng.uniform(0, 15, 1), *rng.uniform(-5, 5, 1), 0.0, 0.0]), 100)
        for _ in range(count)
    ]


def test_a_lost_actor_and_a_lost_node_leave_the_results_unchanged(
    cluster: object, capfd: pytest.CaptureFixture[str]
) -> None:
    import ray

    spec = load_config(DI).problem_spec
    tasks = _di_tasks(16)
    with TOPool(spec, 1, progress="off") as pool:
        expected = pool.solve_all(tasks, value_gradients=True)

    def same(results: list) -> None:
        assert [r.point for r in results] == [None] * len(tasks)
        for r, e in zip(results, expected, strict=True):
            assert r.success == e.success and r.total_cost == e.total_cost
            assert np.array_equal(r.states, e.states) and np.array_equal(r.value_gradient, e.value_gradient)

    # Only the other node can be lost (the driver is attached to the head). Phase 1 kills the head's
    # actor, so that its replacement starts on the head, the one CPU free: the other node's actor
    # then works throughout phase 2, and its node is lost while it holds problems. (Were the actor
    # lost in phase 1 the other node's, its replacement could still be building its problem when that
    # node goes: an actor lost while starting holds no problems and is no worker death.) One problem
    # per call: the phase must still be running when Ray notices the lost node.
    head = next(n for n in cluster.list_all_nodes() if n.head)  # type: ignore[attr-defined]
    other = next(n for n in cluster.list_all_nodes() if not n.head)  # type: ignore[attr-defined]
    with RayPool(spec, 0, chunk=1, progress="line") as pool:
        assert pool.workers == 2  # 0: one actor per CPU of the cluster
        assert sorted(pool.worker_nodes.values()) == sorted([head.node_id, other.node_id])
        killed: list[int] = []

        def kill_an_actor() -> bool:
            if pool.last_phase.solved >= 3 and not killed:
                killed.extend(pid for pid, node in pool.worker_nodes.items() if node == head.node_id)
                os.kill(killed[0], signal.SIGKILL)
            return False

        same(pool.solve_all(tasks, label="phase 1", should_stop=kill_an_actor))
        assert pool.last_phase.worker_deaths == 1
        assert "phase 1: 16 problems, 16 solved, 0 failed, 1 worker lost, its problems resubmitted" in (
            capfd.readouterr().err
        )
        on_other = [pid for pid, node in pool.worker_nodes.items() if node == other.node_id]
        assert len(on_other) == 1  # untouched by phase 1, and ready since the pool started
        removed: list[int] = []

        def lose_a_node() -> bool:
            if pool.last_phase.solved >= 3 and not removed:
                # A ready actor is sent two calls while problems are queued: it holds problems now.
                assert on_other[0] in pool.worker_pids and pool.last_phase.solved < len(tasks) - 4
                cluster.remove_node(other)  # type: ignore[attr-defined]
                removed.append(on_other[0])
            return False

        try:
            same(pool.solve_all(tasks, label="phase 2", should_stop=lose_a_node))
            assert removed and pool.last_phase.worker_deaths == 1 and removed[0] not in pool.worker_pids
            assert "phase 2: 16 problems, 16 solved, 0 failed, 1 worker lost, its problems resubmitted" in (
                capfd.readouterr().err
            )
        finally:  # the other tests need the two-node cluster back, whatever happened here
            if removed:
                cluster.add_node(num_cpus=1)  # type: ignore[attr-defined]
                cluster.wait_for_nodes()  # type: ignore[attr-defined]
    assert ray.cluster_resources().get("CPU") == 2


def test_an_actor_lost_during_a_call_of_several_problems_leaves_the_results_unchanged(
    cluster: object, capfd: pytest.CaptureFixture[str]
) -> None:
    spec = load_config(DI).problem_spec
    tasks = _di_tasks(24)
    with TOPool(spec, 1, progress="off") as pool:
        expected = pool.solve_all(tasks, value_gradients=True)
    with RayPool(spec, 2, chunk=4, progress="line") as pool:
        killed: list[int] = []
        split: list[int] = []  # calls whose problems were queued again, each to go alone
        resubmit = pool._split

        def record_split(jobs: list, rest: list, book: object) -> None:
            split.append(len(jobs))
            resubmit(jobs, rest, book)  # type: ignore[arg-type]

        pool._split = record_split  # type: ignore[method-assign]

        def kill_an_actor() -> bool:
            # After the first answer each actor still holds a call of four (two calls deep).
            if pool.last_phase.solved >= 4 and not killed:
                killed.append(pool.worker_pids[0])
                os.kill(killed[0], signal.SIGKILL)
            return False

        results = pool.solve_all(tasks, label="phase 1", should_stop=kill_an_actor)
        assert pool.last_phase.worker_deaths == 1 and killed[0] not in pool.worker_pids
        assert split == [4]  # the call it was working on: which problem it was solving is not known
    assert "phase 1: 24 problems, 24 solved, 0 failed, 1 worker lost" in capfd.readouterr().err
    for r, e in zip(results, expected, strict=True):
        assert r.success and r.total_cost == e.total_cost
        assert np.array_equal(r.states, e.states) and np.array_equal(r.value_gradient, e.value_gradient)


def test_a_solve_past_max_seconds_ends_its_actor_and_a_new_one_serves(cluster: object) -> None:
    # A 3000-stage problem takes seconds to build and solve; the 10-stage ones a few milliseconds.
    spec = load_config(DI, ["to.max_seconds=1.5"]).problem_spec
    x0 = np.array([4.0, 1.0, 0.0, 0.0])
    tasks = [OCPTask(x0, 10), OCPTask(x0, 3000), OCPTask(x0, 10), OCPTask(x0, 12)]
    with RayPool(spec, 1, progress="off") as pool:
        before = set(pool.worker_pids)
        results = pool.solve_all(tasks, value_gradients=False)
        assert pool.worker_pids and set(pool.worker_pids) != before  # ended and replaced
        assert pool.last_phase.timeouts == 1 and pool.last_phase.worker_deaths == 0
    assert [r.status == TIMEOUT_STATUS for r in results] == [False, True, False, False]
    assert results[0].success and results[2].success and results[3].success
    assert results[0].total_cost == results[2].total_cost
    assert "to.max_seconds = 1.5 s" in results[1].message


def test_a_call_of_several_problems_keeps_the_per_problem_time_limit(
    cluster: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = load_config(DI, ["task.horizon=20", "to.max_seconds=2"]).problem_spec

    class StallingWorker(RayWorker):  # defined here, so Ray ships it to the actors by value
        """Sleeps an hour on x0 = 123 (a stuck solve) and 2.5 s before solving x0 = 77."""

        def __init__(self, spec: object) -> None:
            super().__init__(spec)  # type: ignore[arg-type]
            assert self.worker is not None
            run = self.worker.run

            def run_or_stall(task: OCPTask, with_vx: bool) -> object:
                first = float(task.x_init[0])
                time.sleep({123.0: 3600.0, 77.0: 2.5}.get(first, 0.0))
                return run(task, with_vx)

            self.worker.run = run_or_stall  # type: ignore[method-assign]

    monkeypatch.setattr(ray_pool, "RayWorker", StallingWorker)
    starts = (4.0, 123.0, 6.0, 8.0, 5.0, 7.0)
    tasks = [OCPTask(np.array([x, 1.0, 0.0, 0.0]), 20) for x in starts]
    with TOPool(spec, 1, progress="off") as pool:
        expected = pool.solve_all(tasks, value_gradients=False)

    def same_as_local(results: list, but: int) -> None:
        for i, (r, e) in enumerate(zip(results, expected, strict=True)):
            if i != but:
                assert r.success and r.total_cost == e.total_cost and np.array_equal(r.states, e.states)

    with RayPool(spec, 1, chunk=4, progress="off") as pool:
        # Calls that end after their first problem: the unstarted rest is queued again.
        monkeypatch.setattr(ray_pool, "CALL_SECONDS", 0.0)
        plain = pool.solve_all(tasks[:1] + tasks[2:], value_gradients=False)
        same_as_local([plain[0], None, *plain[1:]], but=1)
        # A solve that ends past to.max_seconds inside a call is a timeout; the actor keeps serving.
        monkeypatch.setattr(ray_pool, "CALL_SECONDS", 10.0)
        before = set(pool.worker_pids)
        slow = pool.solve_all([tasks[0], OCPTask(np.array([77.0, 1.0, 0.0, 0.0]), 20), tasks[2]])
        assert [r.status == TIMEOUT_STATUS for r in slow] == [False, True, False]
        assert "to.max_seconds = 2 s; it took 2." in slow[1].message and slow[1].wall_time == 2
        assert slow[0].total_cost == expected[0].total_cost and slow[2].total_cost == expected[2].total_cost
        assert set(pool.worker_pids) == before and pool.last_phase.timeouts == 1
        # A stuck solve in a call of four: the call runs past its limit, its problems go again one
        # per call, and the stuck one alone times out, named as with the local pool.
        monkeypatch.setattr(ray_pool, "CALL_SECONDS", 0.5)
        started = time.perf_counter()
        results = pool.solve_all(tasks, value_gradients=False)
        elapsed = time.perf_counter() - started
        assert pool.worker_pids and not set(pool.worker_pids) & before  # ended and replaced
        assert pool.last_phase.timeouts == 1 and pool.last_phase.worker_deaths == 0
        assert pool.last_phase.failed == 1 and pool.last_phase.solved == 5
    assert [r.status == TIMEOUT_STATUS for r in results] == [False, True, False, False, False, False]
    assert "to.max_seconds = 2 s; its worker was ended" in results[1].message
    same_as_local(results, but=1)
    assert elapsed < 60  # two limits and two actor starts, not the hour the stuck solve sleeps


def test_all_actors_lost_ends_the_phase_with_workers_lost(
    cluster: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ray

    spec = load_config(DI).problem_spec
    monkeypatch.setattr(ray_pool, "REPLACEMENT_SECONDS", 1.0)
    with RayPool(spec, 2, progress="off") as pool:
        unplaceable_class = ray.remote(num_cpus=1, resources={"no_such_node": 1})(RayWorker)

        def unplaceable() -> object:  # replacements that no node can take, as when every node is gone
            handle = unplaceable_class.remote(spec)
            return ray_pool._Actor(handle, handle.ready.remote())

        killed: list[int] = []

        def kill_all() -> bool:
            if not killed:
                monkeypatch.setattr(pool, "_new_actor", unplaceable)
                killed.extend(pool.worker_pids)
                for pid in killed:
                    os.kill(pid, signal.SIGKILL)
            return False

        with pytest.raises(WorkersLost, match="every TO worker"):
            pool.solve_all(_di_tasks(8), should_stop=kill_all)


def test_workers_lost_in_training_leave_a_checkpoint_to_resume_from(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    start_training(Path(TOY), straight, seed=6, overrides=TINY_TOY, reporter=QUIET)
    solve_all = TOPool.solve_all
    phases: list[str] = []

    def lose_the_second_phase(self: TOPool, tasks: list[OCPTask], *args: object, **kwargs: object) -> list:
        phases.append("phase")
        if len(phases) == 2:
            raise WorkersLost("every TO worker was lost")
        return solve_all(self, tasks, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(TOPool, "solve_all", lose_the_second_phase)
    result = CliRunner().invoke(
        app, ["train", TOY, "--run-dir", str(cut), "--seed", "6", *set_options(TINY_TOY)]
    )
    assert result.exit_code == 1, result.output
    assert f"resume with: cacto train --resume {cut}" in result.stderr and "Traceback" not in result.output
    assert (cut / "checkpoints" / "0000015.h5").is_file()  # the end of iteration 1
    monkeypatch.setattr(TOPool, "solve_all", solve_all)
    resumed = start_training(None, resume=cut, reporter=QUIET)
    assert resumed.finished and resumed.to_episodes == 12
    a, b = ReplayBuffer.load(straight / "buffer.h5"), ReplayBuffer.load(cut / "buffer.h5")
    for key in a.data:
        assert np.array_equal(a.data[key], b.data[key]), key
    wa, wb = _weights(straight / "checkpoints/0000040.h5"), _weights(cut / "checkpoints/0000040.h5")
    for key in wa:
        assert torch.equal(wa[key], wb[key]), key


def test_auto_chunk_batches_a_long_queue_and_sends_single_problems_at_its_end() -> None:
    from cacto_cli.to.ray_pool import MAX_AUTO_CHUNK, auto_chunk

    assert auto_chunk(176, 2) == MAX_AUTO_CHUNK  # a grid's queue: full calls
    assert auto_chunk(30, 2) == 5  # a third of each actor's share
    assert [auto_chunk(p, 2) for p in (5, 1, 0)] == [1, 1, 1]  # the end of the phase: one per call
    assert auto_chunk(250, 0) == MAX_AUTO_CHUNK  # no actor started yet: never a division by zero
    # Calls fill CALL_SECONDS (0.5 s) at the measured time per problem, at least one problem.
    assert auto_chunk(176, 2, 0.025) == MAX_AUTO_CHUNK  # the double integrator's ~25 ms solves
    assert auto_chunk(176, 2, 0.1) == 5
    assert auto_chunk(250, 2, 1.66) == 1  # the car's: one per call
    assert auto_chunk(30, 2, 0.01) == 5  # the queue still bounds it


@pytest.mark.parametrize("chunk", [-1, 1.5, True])
def test_a_chunk_that_is_not_a_count_is_refused(chunk: object) -> None:
    from cacto_cli.errors import InvalidArgument

    with pytest.raises(InvalidArgument, match="chunk"):
        RayPool(load_config(TOY).problem_spec, 1, chunk=chunk)  # type: ignore[arg-type]
    result = CliRunner().invoke(app, ["config", "show", TOY, "--set", "executor.chunk=-1"])
    assert result.exit_code == 2 and "executor.chunk" in result.stderr


def test_an_empty_address_starts_a_ray_of_its_own(monkeypatch: pytest.MonkeyPatch) -> None:
    # Ray joins RAY_ADDRESS or the last cluster started on the machine (another user's, a test's)
    # for an address of None; "local" always starts a new one. The start itself is
    # test_ray_inprocess.py's; here ray.init only records what it was asked.
    import ray

    asked: list[object] = []

    def init(**kwargs: object) -> None:
        asked.append(kwargs.get("address"))
        raise ConnectionError("recorded")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    from cacto_cli.errors import UserInputError

    with pytest.raises(UserInputError, match=r"executor\.address"):
        RayPool(load_config(TOY).problem_spec, 1).start()
    with pytest.raises(UserInputError, match=r"executor\.address: no Ray cluster at 'auto'"):
        RayPool(load_config(TOY).problem_spec, 1, address="auto").start()
    assert asked == ["local", "auto"]
