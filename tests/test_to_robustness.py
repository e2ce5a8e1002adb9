"""TO that never hangs and never poisons training: time limits, diverged warm starts, naive fallback,
bounded solver memory, clean stops, non-finite values named once, progress off a terminal."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from fake_plugins import NAN_COST_SOURCE, write_distribution
from tiny_runs import TINY_TOY

from cacto_cli import plugins, progress
from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.evaluation.grid import GridSpec, evaluate_grid
from cacto_cli.learning.checkpoint import list_checkpoints, load_checkpoint
from cacto_cli.learning.metrics import MetricsLog
from cacto_cli.learning.reporting import Reporter
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import METRICS_FILE
from cacto_cli.to.engine import TrajectoryOptimizer
from cacto_cli.to.runner import (
    DIVERGED_STATUS,
    NON_FINITE_STATUS,
    TIMEOUT_STATUS,
    OCPTask,
    PhaseInterrupted,
    TOPool,
)
from cacto_cli.to.solver_cache import SolverCache, resident_bytes
from cacto_cli.to.warm_start import warm_start_divergence

REPO = Path(__file__).resolve().parents[1]
PLUGINS = REPO / "plugins"
TOY = str(PLUGINS / "single_integrator_1d.yaml")
H = 20
QUIET = Reporter(quiet=True)


@pytest.fixture(scope="module")
def di():
    return load_config(PLUGINS / "double_integrator.yaml", [f"task.horizon={H}", "to.max_seconds=2"])


# --- diverged warm starts -------------------------------------------------------------------------


def test_divergence_rule_on_the_car() -> None:
    system = load_config(PLUGINS / "dubins.yaml").system
    states, controls = np.zeros((11, 5)), np.zeros((10, 2))
    assert warm_start_divergence(system, states, controls, 10.0) is None
    looping = states.copy()
    looping[:, 2] = np.linspace(0, 300, 11)  # the heading is an angle state: any value is fine
    assert warm_start_divergence(system, looping, controls, 10.0) is None
    fast = states.copy()
    fast[7, 3] = 101.0  # v beyond 10 × its box half-width (10) about the centre (0)
    assert "state v = 101 at node 7" in warm_start_divergence(system, fast, controls, 10.0)
    assert warm_start_divergence(system, fast, controls, 11.0) is None
    wild = controls.copy()
    wild[3, 0] = -21.0  # ω beyond 10 × control_max (2)
    assert "control omega = -21 at node 3" in warm_start_divergence(system, states, wild, 10.0)
    nan = controls.copy()
    nan[4, 1] = np.nan
    assert "not finite" in warm_start_divergence(system, states, nan, 10.0)


def test_warm_start_of_1e7_falls_back_to_naive_on_a_shipped_system(di) -> None:
    x0 = np.array([5.0, 1.0, 0.0, 0.0])
    huge = OCPTask(x0, H, np.full((H + 1, 4), 1e7), np.full((H, 2), 1e7))
    with TOPool(di.problem_spec, 1, progress="off") as pool:
        with_fallback = pool.solve_all([OCPTask(x0, H), huge], fallback=True)
        stats = pool.last_phase
        without = pool.solve_all([huge], fallback=False)[0]
    naive, fallen_back = with_fallback
    assert fallen_back.success and fallen_back.fallback and fallen_back.diverged_warm_start
    assert fallen_back.first_status == DIVERGED_STATUS
    assert fallen_back.total_cost == naive.total_cost  # the same naive problem, solved again
    assert fallen_back.value_gradient is not None
    assert (stats.fallbacks, stats.diverged_warm_starts, stats.failed, stats.solved) == (1, 1, 0, 2)
    assert not without.success and without.status == DIVERGED_STATUS
    assert "beyond 10× the sampling box" in without.message and math.isnan(without.total_cost)


def test_warm_start_of_1e7_falls_back_on_a_plugin_system(pendulum_plugin: Path) -> None:
    loaded = load_config(pendulum_plugin, ["task.horizon=30"])
    x0 = np.array([0.5, 0.0])
    task = OCPTask(x0, 30, np.full((31, 2), 1e7), np.full((30, 1), 1e7))
    with TOPool(loaded.problem_spec, 1, progress="off") as pool:
        (result,) = pool.solve_all([task], fallback=True)
    assert result.success and result.fallback and result.first_status == DIVERGED_STATUS


# --- time limit -----------------------------------------------------------------------------------


def test_stalled_solve_times_out_and_its_worker_is_replaced(di, faults) -> None:
    faults("stall_x0=123")
    tasks = [OCPTask(np.array([x, 1.0, 0.0, 0.0]), H) for x in (4.0, 123.0, 6.0, 8.0)]
    with TOPool(di.problem_spec, 2, progress="off") as pool:
        before = set(pool.worker_pids)
        started = time.perf_counter()
        results = pool.solve_all(tasks, value_gradients=False)
        elapsed = time.perf_counter() - started
        assert len(set(pool.worker_pids) - before) == 1  # the stuck worker was ended and replaced
        again = pool.solve_all(tasks[:1], value_gradients=False)  # the new worker serves
    assert [r.status == TIMEOUT_STATUS for r in results] == [False, True, False, False]
    assert all(r.success for i, r in enumerate(results) if i != 1)
    assert "to.max_seconds = 2 s" in results[1].message and pool.last_phase.timeouts == 0
    assert elapsed < 30  # 2 s limit plus a worker start, not the hour the stalled solve sleeps
    assert again[0].total_cost == results[0].total_cost


def test_timed_out_warm_start_falls_back_to_naive(di, faults) -> None:
    faults("stall_warm")
    x0 = np.array([7.0, -2.0, 0.0, 0.0])
    warm = OCPTask(x0, H, np.tile(x0, (H + 1, 1)), np.zeros((H, 2)))
    with TOPool(di.problem_spec, 1, progress="off") as pool:
        (result,) = pool.solve_all([warm], fallback=True)
        stats = pool.last_phase
    assert result.success and result.fallback and result.first_status == TIMEOUT_STATUS
    assert (stats.timeouts, stats.fallbacks, stats.failed) == (1, 1, 0)


def test_cacto_solve_obeys_the_time_limit(faults) -> None:
    from cacto_cli.commands.solve import solve_from_config

    faults("stall")
    out = solve_from_config(PLUGINS / "double_integrator.yaml", "10,0,0,0", 0.0, ["to.max_seconds=1"])
    assert out["status"] == TIMEOUT_STATUS and not out["success"] and out["total_cost"] is None


def test_should_stop_ends_a_stuck_phase_and_kills_its_workers(di, faults) -> None:
    faults("stall")
    tasks = [OCPTask(np.array([x, 0.0, 0.0, 0.0]), H) for x in (3.0, 4.0)]
    asked = time.perf_counter()
    pool = TOPool(
        load_config(PLUGINS / "double_integrator.yaml", [f"task.horizon={H}"]).problem_spec, 2, "off"
    )
    with pool, pytest.raises(PhaseInterrupted):
        pids = pool.worker_pids
        pool.solve_all(tasks, should_stop=lambda: time.perf_counter() - asked > 1.0)
    assert time.perf_counter() - asked < 10
    assert not any(_alive(pid) for pid in pids)


def test_heartbeat_lines_while_a_solve_is_stuck(
    di, faults, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    faults("stall")
    monkeypatch.setattr(progress, "HEARTBEAT_SECONDS", 0.5)
    with TOPool(di.problem_spec, 1, progress="line") as pool:
        pool.solve_all([OCPTask(np.array([3.0, 0.0, 0.0, 0.0]), H)], label="TO beat")
    lines = capsys.readouterr().err.splitlines()
    beats = [line for line in lines if line.startswith("TO beat: 0/1")]
    assert len(beats) >= 2  # ≥ 2 s stuck at 0.5 s per line
    assert lines[-1].startswith("TO beat: 1 problems, 0 solved, 1 failed, 1 timed out")


# --- fallback inside training ---------------------------------------------------------------------


def _iterations(run: Path) -> list[dict]:
    return [r for r in MetricsLog(run / METRICS_FILE).read() if r.get("type") == "iteration"]


@pytest.mark.parametrize("fallback", ["naive", "none"])
def test_failed_policy_solves_are_solved_again_from_naive(tmp_path: Path, faults, fallback: str) -> None:
    faults("fail_warm")
    run = tmp_path / "run"
    overrides = [*TINY_TOY, f"to.fallback={fallback}"]
    outcome = start_training(Path(TOY), run, seed=3, overrides=overrides, reporter=QUIET)
    first, second = _iterations(run)
    e_update = 6
    assert first["to_fallbacks"] == 0 and first["to_failures_iteration"] == 0  # the naive phase
    if fallback == "naive":
        assert second["to_fallbacks"] == e_update and second["to_failures_iteration"] == 0
        assert outcome.to_failures == 0
        assert second["buffer_size"] > first["buffer_size"]
    else:  # today's behaviour: the failed solves are lost
        assert second["to_fallbacks"] == 0 and second["to_failures_iteration"] == e_update
        assert outcome.to_failures == e_update
        assert second["buffer_size"] == first["buffer_size"]
    counters = load_checkpoint(list_checkpoints(run)[-1][1]).counters
    assert counters["to_fallbacks"] == second["to_fallbacks"]


# --- stops ----------------------------------------------------------------------------------------


def _set_options(overrides: list[str]) -> list[str]:
    return [part for o in overrides for part in ("--set", o)]


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(p) for p in text]
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _start_stuck_training(run: Path, env_extra: dict[str, str], workers: int = 1) -> subprocess.Popen:
    env = {**os.environ, **env_extra}
    command = [
        sys.executable,
        "-m",
        "cacto_cli",
        "train",
        TOY,
        "--run-dir",
        str(run),
        "--workers",
        str(workers),
    ]
    command += _set_options(TINY_TOY)
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _wait_for_workers(process: subprocess.Popen, count: int) -> list[int]:
    """The pids of the run's spawned TO workers, once ``count`` of them exist."""
    deadline = time.time() + 60
    while time.time() < deadline:
        spawned = [
            p for p in _children(process.pid) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()
        ]
        if len(spawned) >= count:
            return spawned
        time.sleep(0.2)
    raise AssertionError("the training run never started its TO workers")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_during_a_stuck_solve_exits_143_and_resume_finishes_identically(
    tmp_path: Path, faults
) -> None:
    run = tmp_path / "run"
    process = _start_stuck_training(run, {"CACTO_TEST_TO_FAULT": "stall"})
    workers = _wait_for_workers(process, 1)
    time.sleep(1.0)  # well inside the first (stalled) TO phase
    sent = time.perf_counter()
    process.send_signal(signal.SIGTERM)
    _out, err = process.communicate(timeout=30)
    assert time.perf_counter() - sent < 10
    assert process.returncode == 143, err
    assert f"cacto train --resume {run}" in err and "Traceback" not in err
    assert not any(_alive(pid) for pid in workers)
    checkpoint = load_checkpoint(run / "checkpoints/0000000.h5")
    assert checkpoint.counters["updates"] == 0 and checkpoint.counters["to_done"] == 0

    faults("")  # the resumed run solves normally
    resumed = start_training(None, resume=run, reporter=QUIET)
    assert resumed.finished
    reference = tmp_path / "reference"
    start_training(Path(TOY), reference, seed=0, overrides=TINY_TOY, reporter=QUIET)
    a = load_checkpoint(list_checkpoints(run)[-1][1])
    b = load_checkpoint(list_checkpoints(reference)[-1][1])
    for key, value in b.actor.state_dict().items():
        assert torch.equal(a.actor.state_dict()[key], value)
    assert a.counters == b.counters


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_the_parent_leaves_no_worker_alive(tmp_path: Path, faults) -> None:
    process = _start_stuck_training(tmp_path / "run", {"CACTO_TEST_TO_FAULT": "stall"}, workers=2)
    workers = _wait_for_workers(process, 2)
    process.kill()
    process.wait(timeout=10)
    deadline = time.time() + 10
    while any(_alive(pid) for pid in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers)


# --- non-finite values and solver chatter ---------------------------------------------------------


@pytest.fixture
def sqrt_cost(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    root = write_distribution(
        tmp_path / "nan", NAN_COST_SOURCE, dist="sqrt_cost_dist", module="sqrt_cost_plugin", entry_name="sqrt"
    )
    monkeypatch.syspath_prepend(str(root))
    plugins.clear_registry_cache()
    yield
    plugins.clear_registry_cache()
    sys.modules.pop("sqrt_cost_plugin", None)


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_nan_cost_away_from_the_sample_point_is_named_once(sqrt_cost, capfd, solver: str) -> None:
    config = REPO / "plugins/double_integrator.yaml"
    loaded = load_config(config, ["cost={name: sqrt_cost}", f"task.horizon={H}", f"to.solver={solver}"])
    tasks = [OCPTask(np.array([x, 0.0, 0.0, 0.0]), H) for x in (-12.0, -9.0, 2.0, 4.0)]
    with TOPool(loaded.problem_spec, 2, progress="line") as pool:
        results = pool.solve_all(tasks, value_gradients=False, label="TO nan")
    assert [r.status for r in results[:2]] == [NON_FINITE_STATUS] * 2
    err = capfd.readouterr().err
    named = [line for line in err.splitlines() if "non-finite" in line]
    assert len(named) == 1, err
    assert "2 solves" in named[0] and "cost 'sqrt_cost' (sqrt_cost_plugin)" in named[0]
    assert "running cost is not finite at node 0: x = [-12, 0, 0, 0]" in named[0]
    assert "CasADi" not in err  # no warning flood


@pytest.mark.parametrize("verbose", [False, True])
def test_solver_warnings_are_counted_not_flooded(sqrt_cost, capfd, verbose: bool) -> None:
    config = REPO / "plugins/double_integrator.yaml"
    loaded = load_config(config, ["cost={name: edge_cost}", f"task.horizon={H}", "to.solver=ipopt"])
    with TOPool(loaded.problem_spec, 1, progress="line", verbose=verbose) as pool:
        pool.solve_all([OCPTask(np.zeros(4), H)], value_gradients=False, label="TO edge")
    err = capfd.readouterr().err
    named = [line for line in err.splitlines() if "non-finite values in 1 solve" in line]
    assert len(named) == 1 and "cost 'edge_cost' (sqrt_cost_plugin)" in named[0], err
    if verbose:  # the solver's own words, after the phase
        assert "--- TO edge: solver output of problem 0 ---" in err and "NaN detected" in err
    else:
        assert "CasADi" not in err
        assert "TO edge: 1 solve printed solver warnings; rerun with --verbose to see them" in err


# --- solver cache ---------------------------------------------------------------------------------


def test_solver_cache_evicts_least_recently_used_within_its_budget() -> None:
    cache: SolverCache[str] = SolverCache(100)
    assert cache.put("a", "A", 40) == [] and cache.put("b", "B", 40) == []
    assert cache.get("a") == "A"  # now b is the least recently used
    assert cache.put("c", "C", 40) == ["b"]
    assert list(cache) == ["a", "c"] and cache.total_bytes == 80 and cache.evictions == 1
    assert cache.put("huge", "H", 500) == ["a", "c"]  # the newest stays even beyond the budget
    assert list(cache) == ["huge"]
    # Sizes are at least the median bytes per stage seen so far.
    sizer: SolverCache[str] = SolverCache(3000)
    assert sizer.estimate(1000, 10) == 1000
    assert sizer.estimate(0, 20) == 2000 and sizer.estimate(None, 5) == 500
    sizer.put("x", "X", 2000)
    sizer.put("y", "Y", 2000)  # evicts x: from now on freed memory is reused and measures small
    assert sizer.evictions == 1
    assert sizer.estimate(10, 10) == 1000  # the fresh-memory rate still holds


def test_solver_cache_bounds_memory_and_rebuilds_the_same_solver(di) -> None:
    problem = OptimalControlProblem(di.system, di.cost)
    bounded = TrajectoryOptimizer(problem, {**di.data["to"], "solver_cache_mb": 8})
    x0 = np.array([9.0, 2.0, 0.0, 0.0])
    first = bounded.solve(x0, 64)
    start = resident_bytes()
    for horizon in range(40, 64):
        bounded.solve(x0, horizon)
    grown = None if start is None else resident_bytes() - start
    assert bounded.solvers.total_bytes <= 8 * 2**20 and len(bounded.solvers) < 24
    assert 64 not in bounded.cached_horizons and bounded.solvers.evictions > 0
    again = bounded.solve(x0, 64)  # rebuilt after its eviction
    assert again.build_time > 0 and again.total_cost == first.total_cost
    np.testing.assert_array_equal(again.states, first.states)
    if grown is not None:  # 24 solvers of 40–63 stages are ~110 MB when all kept
        assert grown < 50 * 2**20


# --- grid evaluation measures the policy without fallback ------------------------------------------


def test_grid_eval_counts_diverged_policy_warm_starts_as_failures(di) -> None:
    def exploding(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count = len(states)
        return np.full((count, H + 1, 4), 1e7), np.zeros((count, H, 2))

    result = evaluate_grid(di, GridSpec("hard", 5.0), exploding, workers=1, progress="off")
    assert result.summary["failures"] == result.points == result.summary["diverged_warm_starts"]
    assert set(result.statuses) == {DIVERGED_STATUS} and result.summary["timeouts"] == 0
