"""Region-grid evaluation: the functions, their outputs, and ``cacto grid-eval`` on the DI Hard Region."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.options import parse_fix
from cacto_cli.config import load_config
from cacto_cli.errors import InternalFailure, UserInputError
from cacto_cli.evaluation.comparison import fallback_costs, fallback_summary, improvement, point_outcomes
from cacto_cli.evaluation.curves import aggregate, value_at
from cacto_cli.evaluation.grid import GridSpec, evaluate_grid
from cacto_cli.evaluation.outputs import write_grid_outputs
from cacto_cli.evaluation.results import GridResult, summarize
from cacto_cli.problem import rollout_naive

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
DI = PLUGINS / "double_integrator.yaml"


@pytest.fixture(scope="module")
def short_di():
    return load_config(DI, ["task.horizon=30"])


def test_summarize_statistics_over_solved_points() -> None:
    costs = np.array([1.0, 2.0, 3.0, 4.0, 100.0, np.nan])
    successes = np.array([True, True, True, True, False, False])
    s = summarize(costs, successes, np.full(6, 0.5))
    assert (s["points"], s["solved"], s["failures"]) == (6, 4, 2)
    assert s["mean"] == pytest.approx(2.5) and s["median"] == pytest.approx(2.5)
    assert (s["min"], s["max"]) == (1.0, 4.0)
    assert s["q1"] == pytest.approx(1.75) and s["q3"] == pytest.approx(3.25)
    assert s["mean_solve_time_s"] == pytest.approx(0.5)
    empty = summarize(np.array([np.nan]), np.array([False]))
    assert empty["mean"] is None and empty["failures"] == 1


def test_parse_fix() -> None:
    names = ("x", "y", "vx", "vy")
    assert parse_fix(["vx=1.5", " vy = -2"], names) == {"vx": 1.5, "vy": -2.0}
    with pytest.raises(UserInputError, match="unknown state 'speed'"):
        parse_fix(["speed=1"], names)
    with pytest.raises(UserInputError, match="not a number"):
        parse_fix(["vx=fast"], names)
    with pytest.raises(UserInputError, match="NAME=VALUE"):
        parse_fix(["vx"], names)


def test_unknown_region_names_the_valid_ones(short_di) -> None:
    with pytest.raises(UserInputError, match=r"unknown region 'easy'; valid regions: full, hard"):
        evaluate_grid(short_di, GridSpec("easy"))


def test_fixing_an_axis_is_refused(short_di) -> None:
    with pytest.raises(UserInputError, match="grid axis"):
        evaluate_grid(short_di, GridSpec("hard", fix={"x": 1.0}))


def test_custom_warm_start_callable_and_outputs(short_di, tmp_path: Path) -> None:
    """A warm-start callable (the interface a policy will use) equal to naive gives the naive costs."""
    horizon, m = short_di.system.horizon, short_di.system.m
    calls = []

    def naive_batch(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        calls.append(states.shape)
        pairs = [rollout_naive(x, horizon, m) for x in states]
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])

    naive = evaluate_grid(short_di, GridSpec("hard", 5.0, {"vx": 0.5}), None, progress="off")
    custom = evaluate_grid(short_di, GridSpec("hard", 5.0, {"vx": 0.5}), naive_batch, progress="off")
    assert calls == [(12, 4)] and naive.points == 12
    assert [len(v) for v in naive.axis_values] == [4, 3]
    assert np.all(naive.initial_states[:, 2] == 0.5)
    np.testing.assert_allclose(custom.costs, naive.costs, rtol=1e-9)
    assert custom.warm_start == "custom" and naive.warm_start == "naive"
    paths = write_grid_outputs(naive, tmp_path / "out", stem="grid_naive")
    assert all(p.exists() for p in paths.values()) and paths["png"].name == "grid_naive.png"


def test_warm_start_of_the_wrong_shape_is_an_internal_failure(short_di) -> None:
    def broken(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((len(states), 3, 4)), np.zeros((len(states), 2, 2))

    with pytest.raises(InternalFailure, match="warm start returned states"):
        evaluate_grid(short_di, GridSpec("hard", 5.0), broken, progress="off")


def test_grid_eval_policy_on_a_config_needs_a_run_directory(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["grid-eval", str(DI), "--warm-start", "policy", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "run directory" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_grid_eval_unknown_region_cli(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["grid-eval", str(DI), "--region", "nowhere", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "valid regions: full, hard" in result.stderr


def test_grid_eval_naive_hard_region_176_points(tmp_path: Path) -> None:
    """The full double-integrator Hard Region (T = 200) with the naive warm start, on two workers."""
    out = tmp_path / "grid"
    start = time.perf_counter()
    args = ["grid-eval", str(DI), "--region", "hard", "--warm-start", "naive", "--workers", "2", "--json"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    elapsed = time.perf_counter() - start
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout)
    assert printed["summary"]["points"] == 176 and printed["summary"]["failures"] == 0
    assert printed["shape"] == [16, 11] and printed["horizon"] == 200
    files = {k: Path(v) for k, v in printed["files"].items()}
    assert files == {"csv": out / "grid.csv", "json": out / "grid.json", "png": out / "grid.png"}
    assert files["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    record = json.loads(files["json"].read_text())
    with files["csv"].open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(record["points"]) == 176
    csv_costs = np.array([float(r["cost"]) for r in rows])
    json_costs = np.array([p["cost"] for p in record["points"]])
    np.testing.assert_allclose(csv_costs, json_costs, rtol=1e-15)
    assert all(r["success"] == "1" for r in rows) and all(p["success"] for p in record["points"])
    assert record["summary"] == printed["summary"]
    assert record["summary"]["mean"] == pytest.approx(csv_costs.mean(), rel=1e-12)
    assert record["summary"]["median"] == pytest.approx(np.median(csv_costs), rel=1e-12)
    # The grid: x in 0..15, y in -5..5 at 1 m, x varying slowest; velocities zero, t = 0.
    xs = np.array([float(r["x"]) for r in rows]).reshape(16, 11)
    ys = np.array([float(r["y"]) for r in rows]).reshape(16, 11)
    np.testing.assert_array_equal(xs[:, 0], np.arange(16.0))
    np.testing.assert_array_equal(ys[0], np.arange(-5.0, 6.0))
    assert all(float(r["vx"]) == 0.0 and float(r["vy"]) == 0.0 for r in rows)
    print(f"grid-eval hard (176 points, 2 workers) took {elapsed:.1f} s")


def _crafted_grid(costs: list[float], successes: list[bool], warm_start: str) -> GridResult:
    """A grid result with the given per-point outcomes (no solve), on points (i, 0, 0, 0)."""
    n = len(costs)
    states = np.zeros((n, 4))
    states[:, 0] = np.arange(n)
    statuses = ["Solve_Succeeded" if ok else "Diverged_Warm_Start" for ok in successes]
    cost_array = np.array(costs, dtype=float)
    ok = np.array(successes, dtype=bool)
    return GridResult(
        config_path="crafted.yaml",
        system="double_integrator",
        cost_name="reach_avoid",
        region="hard",
        warm_start=warm_start,
        axes=("x",),
        axis_values=[np.arange(n, dtype=float)],
        mesh=1.0,
        fix={},
        state_names=("x", "y", "vx", "vy"),
        t0=0.0,
        horizon=10,
        workers=1,
        initial_states=states,
        costs=cost_array,
        successes=ok,
        statuses=statuses,
        iterations=np.zeros(n, dtype=int),
        times=np.zeros(n),
        wall_time=0.0,
        summary=summarize(cost_array, ok),
    )


def test_the_mean_with_fallback_takes_the_naive_cost_where_the_policy_failed() -> None:
    naive = _crafted_grid([10.0, 20.0, 30.0, 40.0, 50.0], [True, True, True, False, False], "naive")
    # Point 1: the policy failed with a (meaningless) lower cost recorded; point 2: failed, no cost;
    # point 3: only the policy solved; point 4: both failed.
    policy = _crafted_grid([5.0, 1.0, float("nan"), 35.0, 7.0], [True, False, False, True, False], "policy")
    costs, from_naive = fallback_costs(naive, policy)
    np.testing.assert_array_equal(costs[:4], [5.0, 20.0, 30.0, 35.0])
    assert np.isnan(costs[4]) and from_naive.tolist() == [False, True, True, False, False]
    fallback = fallback_summary(naive, policy)
    assert (fallback["points"], fallback["counted"], fallback["fallbacks"], fallback["unsolved"]) == (
        5,
        4,
        2,
        1,
    )
    assert fallback["mean"] == pytest.approx((5 + 20 + 30 + 35) / 4)
    assert fallback["median"] == pytest.approx(25.0) and (fallback["min"], fallback["max"]) == (5.0, 35.0)
    assert policy.summary["mean"] == pytest.approx((5 + 35) / 2)  # the solved-only mean, for contrast
    # A failed policy point is never improved, whatever cost it recorded.
    assert point_outcomes(naive, policy) == [
        "improved",
        "policy failed",
        "policy failed",
        "naive failed",
        "both failed",
    ]
    gain = improvement(naive, policy)
    assert (gain["improved"], gain["worse"], gain["policy_failures"]) == (1, 0, 3)


def test_runs_with_different_checkpoints_are_compared_at_their_latest_count_at_or_before() -> None:
    early = {0: 100.0, 200: 80.0, 400: 40.0}
    late = {0: 100.0, 300: 60.0, 400: 20.0, 600: 10.0}
    assert [value_at(late, e) for e in (0, 100, 300, 350, 600, 700)] == [100.0, 100.0, 60.0, 60.0, 10.0, None]
    rows = aggregate({"g": [early, late]})
    by_count = {r["to_episodes"]: (r["median"], r["runs"]) for r in rows}
    # 200: early's 80 and late's naive 100; 300: 80 and 60; 600: only late is still running.
    assert by_count == {
        0: (100.0, 2),
        200: (90.0, 2),
        300: (70.0, 2),
        400: (30.0, 2),
        600: (10.0, 1),
    }
    assert aggregate({"g": [{0: 1.0, 5: None}]})[1:] == []  # a count without a value has no row
