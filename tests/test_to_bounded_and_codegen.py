"""Every TO solve bounded by ``to.max_seconds`` in-process too (both solvers); compiled NLP
functions cached on disk (``to.codegen``, ``to.cache_dir``)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from cacto_cli.config import load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import run_config_hash
from cacto_cli.to import codegen, nlp
from cacto_cli.to.bounded import call_bounded
from cacto_cli.to.codegen import find_compiler
from cacto_cli.to.engine import TIMEOUT_STATUS, TrajectoryOptimizer
from cacto_cli.to.runner import TIMEOUT_STATUS as POOL_TIMEOUT_STATUS
from cacto_cli.to.runner import OCPTask, TOPool

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
ARM_HORIZON = 100


# The arm's solver settings before its config took hard bounds, compiled functions and robust
# solves: the slow solves these tests need to cut short, and builds fast enough for a 0.5 s limit.
ARM_AS_BEFORE = [
    f"task.horizon={ARM_HORIZON}",
    "to.control_bounds=penalty",
    "to.codegen=false",
    "to.max_violation_factor=10000",
    "to.rollout_retry=false",
]


@pytest.fixture(scope="module")
def arm() -> tuple:
    loaded = load_config(PLUGINS / "manipulator_3dof.yaml", ARM_AS_BEFORE)
    return loaded, OptimalControlProblem(loaded.system, loaded.cost)


def _hard_state(problem: OptimalControlProblem) -> np.ndarray:
    # A seeded arm state whose solve takes several seconds with either solver (> 100 iterations).
    return np.random.default_rng(0).uniform(-1.0, 1.0, problem.n)


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_in_process_solve_stops_at_max_seconds(arm: tuple, solver: str) -> None:
    loaded, problem = arm
    limit = 0.3
    optimizer = TrajectoryOptimizer(problem, {**loaded.data["to"], "solver": solver, "max_seconds": limit})
    optimizer.solver_for(ARM_HORIZON)  # the build is not part of the solve's limit
    start = time.perf_counter()
    result = optimizer.solve(_hard_state(problem), ARM_HORIZON)
    took = time.perf_counter() - start
    assert TIMEOUT_STATUS == POOL_TIMEOUT_STATUS  # what the pools and the counts understand
    assert result.status == TIMEOUT_STATUS and not result.success
    assert "to.max_seconds = 0.3 s" in result.message
    assert took < 10.0  # loosely: the unbounded solve takes ~6 s unloaded, longer on a busy machine
    assert result.wall_time >= limit * 0.9
    # The optimizer still serves: a short problem within the limit solves.
    quick = TrajectoryOptimizer(problem, {**loaded.data["to"], "solver": solver, "max_seconds": 30})
    assert quick.solve(np.full(problem.n, 0.1), 20).success


def test_forked_fatrop_solve_gives_the_in_process_numbers() -> None:
    loaded = load_config(PLUGINS / "dubins.yaml", ["task.horizon=30"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    forked = TrajectoryOptimizer(problem, loaded.data["to"])
    forked.fork_guard = True
    direct = TrajectoryOptimizer(problem, loaded.data["to"])
    direct.fork_guard = False
    x0 = np.array([6.0, -4.5, 0.3, 1.0, 0.0])
    a, b = forked.solve(x0, 30), direct.solve(x0, 30)
    assert a.success and a.status == b.status and a.iterations == b.iterations > 0
    assert a.total_cost == b.total_cost
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.multipliers, b.multipliers)


def test_pool_counts_a_solver_stopped_timeout(arm: tuple) -> None:
    # IPOPT stops itself at the limit inside the worker: a timeout result, counted, the worker kept.
    _, problem = arm
    spec = load_config(
        PLUGINS / "manipulator_3dof.yaml", [*ARM_AS_BEFORE, "to.solver=ipopt", "to.max_seconds=0.5"]
    ).problem_spec
    tasks = [OCPTask(_hard_state(problem), ARM_HORIZON), OCPTask(np.full(problem.n, 0.1), 5)]
    with TOPool(spec, 1, progress="off") as pool:
        results = pool.solve_all(tasks, value_gradients=False)
    assert results[0].status == TIMEOUT_STATUS and not results[0].success
    assert results[1].success
    assert pool.last_phase.timeouts == 1


# --- compiled NLP functions cached on disk (to.codegen) --------------------------------------------

needs_compiler = pytest.mark.skipif(find_compiler() is None, reason="no C compiler (cc, gcc or $CC)")


def _solve_fresh(problem: OptimalControlProblem, to: dict, x0: np.ndarray, horizon: int):
    return TrajectoryOptimizer(problem, to).solve(x0, horizon)


@needs_compiler
@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_codegen_matches_interpreted_and_is_cached_by_shape(tmp_path: Path, solver: str) -> None:
    loaded = load_config(PLUGINS / "double_integrator.yaml", ["task.horizon=12"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    base = {**loaded.data["to"], "solver": solver, "cache_dir": str(tmp_path)}
    x0 = np.array([5.0, -3.0, 1.0, 0.5])
    interpreted = _solve_fresh(problem, {**base, "codegen": "false"}, x0, 12)
    assert not (tmp_path / "to-codegen").exists()  # off compiles nothing
    compiled = _solve_fresh(problem, {**base, "codegen": "true"}, x0, 12)
    objects = sorted((tmp_path / "to-codegen").glob("*.o"))
    assert objects  # the stage's functions and the derivatives the solver asked for
    assert compiled.status == interpreted.status and compiled.success
    assert compiled.total_cost == pytest.approx(interpreted.total_cost, rel=1e-6)
    np.testing.assert_allclose(compiled.states, interpreted.states, atol=1e-6)
    # Another optimizer (as another process would) reuses the objects, and so does another
    # horizon: the compiled functions are those of one stage.
    stamps = [path.stat().st_mtime_ns for path in objects]
    again = _solve_fresh(problem, {**base, "codegen": "true"}, x0, 12)
    assert again.total_cost == compiled.total_cost
    other = _solve_fresh(problem, {**base, "codegen": "true"}, x0, 10)
    assert other.success
    assert sorted((tmp_path / "to-codegen").glob("*.o")) == objects
    assert [path.stat().st_mtime_ns for path in objects] == stamps


def test_codegen_without_a_compiler_runs_interpreted_with_one_warning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    monkeypatch.setattr(nlp, "_warned", set())
    loaded = load_config(PLUGINS / "double_integrator.yaml", ["task.horizon=8"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    to = {**loaded.data["to"], "codegen": "true", "cache_dir": str(tmp_path)}
    x0 = np.array([2.0, 1.0, 0.0, 0.0])
    first = _solve_fresh(problem, to, x0, 8)
    second = _solve_fresh(problem, to, x0, 6)
    assert first.success and second.success
    err = capsys.readouterr().err
    assert err.count("warning: to.codegen: true, but no C compiler") == 1
    assert not (tmp_path / "to-codegen").exists()
    # auto without a compiler is silent
    _solve_fresh(problem, {**to, "codegen": "auto"}, x0, 5)
    assert "warning" not in capsys.readouterr().err


def test_cache_dir_defaults_to_xdg_and_does_not_change_the_config_hash(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert codegen.codegen_dir("") == tmp_path / "cacto" / "to-codegen"
    assert codegen.codegen_dir(str(tmp_path / "mine")) == tmp_path / "mine" / "to-codegen"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert codegen.codegen_dir("") == Path.home() / ".cache" / "cacto" / "to-codegen"
    path = PLUGINS / "double_integrator.yaml"
    plain = run_config_hash(load_config(path, []).data)
    assert run_config_hash(load_config(path, [f"to.cache_dir={tmp_path}"]).data) == plain
    assert run_config_hash(load_config(path, ["to.codegen=off"]).data) == plain
    assert run_config_hash(load_config(path, ["to.codegen=on"]).data) != plain
    assert load_config(path, ["to.codegen=on"]).settings.to.codegen == "true"  # YAML reads on as true


def test_call_bounded_returns_raises_and_never_leaves_its_child() -> None:
    def stats() -> dict:
        return {"return_status": "x", "iter_count": 3, "fatrop": {"return_flag": 0, "big": [1] * 9}}

    before = _children()
    arrays, got = call_bounded(lambda: (np.arange(4.0), None, np.ones((2, 2))), stats, (0, 2), 30.0)
    np.testing.assert_array_equal(arrays[0], np.arange(4.0))
    np.testing.assert_array_equal(arrays[1], np.ones(4))
    assert got == {"return_status": "x", "iter_count": 3, "fatrop": {"return_flag": 0}}

    def fails() -> tuple:
        raise RuntimeError("evaluation failed at node 3")

    with pytest.raises(RuntimeError, match="evaluation failed at node 3"):
        call_bounded(fails, stats, (0,), 30.0)
    start = time.perf_counter()
    assert call_bounded(lambda: time.sleep(3600) or (), stats, (0,), 0.2) is None
    assert time.perf_counter() - start < 10.0

    class Interrupted(Exception):
        pass

    def interrupt(signum: int, frame: object) -> None:
        raise Interrupted

    previous = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.2)
        with pytest.raises(Interrupted):
            call_bounded(lambda: time.sleep(3600) or (), stats, (0,), 3600.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert _children() <= before  # the killed children were reaped, none is left sleeping


def _children() -> set[int]:
    """This process's child processes (Linux /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == os.getpid():
            found.add(int(stat.parent.name))
    return found
