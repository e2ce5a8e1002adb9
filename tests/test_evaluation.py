"""Evaluation of trained runs: policy grid-eval, the cached learning curve, --compare, cacto evaluate."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import EAGER, SMALL_NETS, TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.evaluation.comparison import IMPROVEMENT_RTOL, improvement, point_outcomes
from cacto_cli.evaluation.results import GridResult, summarize
from cacto_cli.evaluation.warm_starts import PolicyWarmStart
from cacto_cli.learning.checkpoint import latest_checkpoint
from cacto_cli.learning.reporting import Reporter
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir
from cacto_cli.to.runner import DIVERGED_STATUS, TOPool

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
QUIET = Reporter(quiet=True)
# Double integrator, H = 20: two iterations of 4 TO episodes, checkpoints at 10 and 20 updates.
PLANAR = [
    "task.horizon=20",
    "training.e_update=4",
    "training.updates_per_iteration=[10, 10]",
    "training.max_updates=20",
    "training.batch_size=16",
    "training.buffer_size=200",
    "training.td_steps=5",
    "training.checkpoint_every=10",
    *SMALL_NETS,
]
TOY = TINY_TOY
CAR = [
    "task.horizon=10",
    "training.e_update=2",
    "training.updates_per_iteration=[5]",
    "training.max_updates=5",
    "training.batch_size=8",
    "training.buffer_size=100",
    "training.td_steps=3",
    "training.checkpoint_every=5",
    "networks.critic_hidden=[8]",
    "networks.actor_hidden=[8]",
    "executor.workers=1",
    *EAGER,
]
GRID = ["--region", "hard", "--mesh", "5", "--workers", "1"]  # 4 x 3 = 12 points


def _train(config: str, run: Path, seed: int, overrides: list[str]) -> Path:
    start_training(PLUGINS / config, run, seed=seed, overrides=overrides, reporter=QUIET)
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two tiny double-integrator runs (CACTO-SL k_s = 1000 and CACTO k_s = 0) and a tiny toy run."""
    base = tmp_path_factory.mktemp("runs")
    return {
        "sl": _train("quickstart.yaml", base / "sl", 0, PLANAR),
        "plain": _train("quickstart.yaml", base / "plain", 1, [*PLANAR, "training.k_s=0"]),
        "toy": _train("single_integrator_1d.yaml", base / "toy", 0, TOY),
    }


def _fresh_copy(run: Path, target: Path) -> Path:
    """A copy of a run without its eval/ folder (each test owns its cache)."""
    shutil.copytree(run, target, ignore=shutil.ignore_patterns("eval"))
    return target


def _invoke(args: list[str]) -> dict:
    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


def test_grid_eval_policy_writes_consistent_outputs(runs: dict[str, Path], tmp_path: Path) -> None:
    run = _fresh_copy(runs["sl"], tmp_path / "run")
    printed = _invoke(["grid-eval", str(run), *GRID])
    out = run / "eval" / "0000020" / "hard_mesh5"  # default: RUN_DIR/eval/<checkpoint>/<region>
    files = {k: Path(v) for k, v in printed["files"].items()}
    assert files["policy_csv"] == out / "grid_policy.csv" and files["summary_json"] == out / "summary.json"
    assert printed["warm_start"] == "policy" and printed["naive"] is None
    assert printed["checkpoint"]["updates"] == 20 and printed["checkpoint"]["to_episodes"] == 8
    assert printed["shape"] == [4, 3] and printed["horizon"] == 20
    for key in ("policy_png", "trajectories_png"):
        assert files[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    record = json.loads(files["policy_json"].read_text())
    rows = _rows(files["policy_csv"])
    assert len(rows) == len(record["points"]) == 12
    csv_costs = np.array([float(r["cost"]) for r in rows])
    np.testing.assert_allclose(csv_costs, [p["cost"] for p in record["points"]], rtol=1e-15)
    ok = np.array([r["success"] == "1" for r in rows])
    assert record["summary"] == printed["policy"] == json.loads(files["summary_json"].read_text())["policy"]
    assert record["summary"]["mean"] == pytest.approx(csv_costs[ok].mean(), rel=1e-12)
    assert record["warm_start"] == "policy"
    # The warm start is the actor's rollout from each x0 (t = 0, full horizon): the rollout costs match.
    opened = RunDir.open(run)
    loaded = opened.loaded
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    warm = PolicyWarmStart(opened.load_policy(latest_checkpoint(run)).actor, problem, 0, 20)
    states = np.array([[float(r[n]) for n in loaded.system.state_names] for r in rows])
    warm(states)
    assert printed["rollout"]["mean"] == pytest.approx(np.nanmean(warm.costs()), rel=1e-9)


def test_both_reports_per_point_costs_and_the_improvement_count(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    run = _fresh_copy(runs["sl"], tmp_path / "run")
    printed = _invoke(["grid-eval", str(run), *GRID, "--warm-start", "both", "--out", str(tmp_path / "o")])
    files = {k: Path(v) for k, v in printed["files"].items()}
    assert {"naive_csv", "policy_csv", "comparison_csv", "difference_png", "trajectories_png"} <= set(files)
    rows = _rows(files["comparison_csv"])
    assert len(rows) == 12
    naive = np.array([float(r["naive_cost"]) for r in rows])
    policy = np.array([float(r["policy_cost"]) for r in rows])
    np.testing.assert_array_equal(naive, [float(r["cost"]) for r in _rows(files["naive_csv"])])
    np.testing.assert_array_equal(policy, [float(r["cost"]) for r in _rows(files["policy_csv"])])
    both_ok = np.array([r["naive_success"] == r["policy_success"] == "1" for r in rows])
    lower = both_ok & (policy < naive - IMPROVEMENT_RTOL * np.maximum(1.0, np.abs(naive)))
    gain = printed["improvement"]
    assert gain["improved"] == int(lower.sum()) == sum(int(r["improved"]) for r in rows)
    assert gain["compared"] == int(both_ok.sum())
    assert gain["mean_difference"] == pytest.approx((policy - naive)[both_ok].mean(), abs=1e-9)
    assert printed["naive"]["points"] == printed["policy"]["points"] == 12


def _fail_policy_points(monkeypatch: pytest.MonkeyPatch, failed: list[int]) -> None:
    """Policy-warm-started grids of grid-eval report the points ``failed`` as diverged warm starts."""
    import cacto_cli.evaluation.run_eval as run_eval

    solve = run_eval.evaluate_grid

    def failing(*args: object, **kwargs: object) -> GridResult:
        result = solve(*args, **kwargs)  # type: ignore[arg-type]
        if result.warm_start != "policy":
            return result
        costs, successes = result.costs.copy(), result.successes.copy()
        costs[failed], successes[failed] = np.nan, False
        statuses = [DIVERGED_STATUS if i in failed else s for i, s in enumerate(result.statuses)]
        summary = summarize(costs, successes, result.times, statuses)
        return dataclasses.replace(
            result, costs=costs, successes=successes, statuses=statuses, summary=summary
        )

    monkeypatch.setattr(run_eval, "evaluate_grid", failing)


def test_both_gives_the_mean_with_the_naive_cost_where_the_policy_failed(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = _fresh_copy(runs["sl"], tmp_path / "run")
    _fail_policy_points(monkeypatch, [0, 5])
    out = tmp_path / "o"
    printed = _invoke(["grid-eval", str(run), *GRID, "--warm-start", "both", "--out", str(out)])
    naive = _rows(out / "grid_naive.csv")
    policy = _rows(out / "grid_policy.csv")
    assert [r["success"] for r in policy].count("0") == 2
    # Independently, from the per-point CSVs: the policy's cost, the naive one at the failed points
    # (a point where both failed is left out).
    expected = [
        float(p["cost"]) if p["success"] == "1" else float(n["cost"]) if n["success"] == "1" else np.nan
        for n, p in zip(naive, policy, strict=True)
    ]
    fallback = printed["policy_with_fallback"]
    assert fallback["mean"] == pytest.approx(np.nanmean(expected), rel=1e-12)
    unsolved = sum(1 for n, p in zip(naive, policy, strict=True) if n["success"] == p["success"] == "0")
    assert (fallback["points"], fallback["fallbacks"], fallback["unsolved"]) == (12, 2 - unsolved, unsolved)
    assert printed["policy"]["failures"] == 2 and printed["policy"]["diverged_warm_starts"] == 2
    solved = [float(p["cost"]) for p in policy if p["success"] == "1"]
    assert printed["policy"]["mean"] == pytest.approx(np.mean(solved), rel=1e-12)
    rows = _rows(out / "comparison.csv")
    np.testing.assert_array_equal([float(r["fallback_cost"]) for r in rows], expected)
    assert [r["outcome"] for r in rows if r["policy_success"] == "0"] == ["policy failed"] * 2
    assert json.loads((out / "summary.json").read_text())["policy_with_fallback"] == fallback
    table = CliRunner().invoke(app, ["grid-eval", str(run), *GRID, "--warm-start", "both", "--out", str(out)])
    assert table.exit_code == 0, table.output
    assert re.search(
        r"policy, naive fallback\s+│\s+12\s+│\s+" + re.escape(f"{fallback['mean']:.5g}"), table.stdout
    )


def test_the_learning_curve_takes_the_naive_cost_where_a_cached_policy_grid_failed(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    run = _fresh_copy(runs["sl"], tmp_path / "run")
    _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints"])
    cache = run / "eval" / "cache" / "hard"
    (naive_path,) = cache.glob("naive-naive-*.json")
    naive = {p["index"]: p for p in json.loads(naive_path.read_text())["record"]["points"]}
    (entry_path,) = cache.glob("policy-0000020-*.json")
    entry = json.loads(entry_path.read_text())
    stored = entry["record"]["points"]
    failed = [p["index"] for p in stored if naive[p["index"]]["success"]][:3]
    for point in stored:
        if point["index"] in failed:  # as a diverged warm start is stored
            point.update(cost=None, success=False, status=DIVERGED_STATUS)
    costs = np.array([np.nan if p["cost"] is None else p["cost"] for p in stored])
    entry["record"]["summary"] = summarize(costs, np.array([p["success"] for p in stored]))
    entry_path.write_text(json.dumps(entry))
    points = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints"])["points"]
    assert [p["cached"] for p in points] == [True, True, True]  # the edited entry is read as it is
    expected = [
        p["cost"] if p["success"] else naive[p["index"]]["cost"] if naive[p["index"]]["success"] else None
        for p in stored
    ]
    expected_mean = np.mean([c for c in expected if c is not None])
    final = points[-1]
    assert final["fallback_mean"] == pytest.approx(expected_mean, rel=1e-12)
    assert final["mean"] == pytest.approx(np.mean([p["cost"] for p in stored if p["success"]]), rel=1e-12)
    unsolved = expected.count(None)
    failures = sum(1 for p in stored if not p["success"])
    assert (final["failures"], final["fallbacks"], final["unsolved"]) == (failures, 3, unsolved)
    assert points[0]["fallback_mean"] == points[0]["mean"]  # the naive reference: nothing to fall back from
    rows = _rows(run / "eval" / "learning_curve_hard_mesh5.csv")
    assert list(rows[0])[:14] == [
        "checkpoint", "updates", "to_episodes", "iteration", "warm_start", "mean", "median", "q1", "q3",
        "failures", "improved", "worse", "mean_difference", "cached",
    ]  # fmt: skip
    assert float(rows[-1]["fallback_mean"]) == final["fallback_mean"] and rows[-1]["fallbacks"] == "3"


def test_improvement_counts_on_known_costs(runs: dict[str, Path]) -> None:
    from cacto_cli.evaluation.grid import GridSpec, evaluate_grid

    loaded = RunDir.open(runs["sl"]).loaded
    naive = evaluate_grid(loaded, GridSpec("hard", 7.5), None, progress="off")  # 3 x 2 points
    assert naive.successes.all()
    costs = naive.costs.copy()
    costs[0] -= 1.0  # improved
    costs[1] += 2.0  # worse
    costs[2] *= 1 + 1e-9  # the same minimum up to round-off
    costs[3] -= 3.0
    successes = naive.successes.copy()
    successes[5] = False
    policy = dataclasses.replace(naive, costs=costs, successes=successes, warm_start="policy")
    assert point_outcomes(naive, policy) == ["improved", "worse", "same", "improved", "same", "policy failed"]
    gain = improvement(naive, policy)
    assert (gain["improved"], gain["worse"], gain["same"], gain["policy_failures"]) == (2, 1, 2, 1)
    assert gain["mean_difference"] == pytest.approx((-1.0 + 2.0 - 3.0 + costs[2] - naive.costs[2]) / 5)


def test_all_checkpoints_learning_curve_is_cached(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = _fresh_copy(runs["sl"], tmp_path / "run")
    first = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints"])
    points = first["points"]
    assert [p["checkpoint"] for p in points] == ["naive", "0000010", "0000020"]
    assert [p["to_episodes"] for p in points] == [0, 4, 8]  # from the checkpoint counters
    assert [p["cached"] for p in points] == [False, False, False]
    rows = _rows(run / "eval" / "learning_curve_hard_mesh5.csv")
    assert [int(r["to_episodes"]) for r in rows] == [0, 4, 8]
    assert [float(r["mean"]) for r in rows] == [p["mean"] for p in points]
    assert (run / "eval" / "learning_curve_hard_mesh5.png").read_bytes()[:4] == b"\x89PNG"

    def no_solves(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("a cached evaluation solved TO")

    with monkeypatch.context() as patch:
        patch.setattr(TOPool, "solve_all", no_solves)
        second = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints"])
    assert [p["cached"] for p in second["points"]] == [True, True, True]
    assert [p["mean"] for p in second["points"]] == [p["mean"] for p in points]
    # A checkpoint without a cached result (as a new one would be) is the only one solved again.
    for path in (run / "eval" / "cache" / "hard").glob("policy-0000010-*.json"):
        path.unlink()
    third = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints"])
    assert [p["cached"] for p in third["points"]] == [True, False, True]
    assert third["points"][1]["mean"] == pytest.approx(points[1]["mean"], rel=1e-9)


def test_every_episodes_thins_the_learning_curve_and_the_comparison(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    run = _fresh_copy(runs["sl"], tmp_path / "run")  # iteration ends at 10 and 20 updates (4, 8 episodes)
    thinned = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints", "--every-episodes", "8"])
    assert [p["checkpoint"] for p in thinned["points"]] == ["naive", "0000020"]
    full = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints"])["points"]
    assert [p["cached"] for p in full] == [True, False, True]  # the thinned curve's grids were reused
    assert full[2]["mean"] == thinned["points"][1]["mean"]
    every4 = _invoke(["grid-eval", str(run), *GRID, "--all-checkpoints", "--every-episodes", "4"])
    assert [p["checkpoint"] for p in every4["points"]] == ["naive", "0000010", "0000020"]
    other = _fresh_copy(runs["plain"], tmp_path / "plain")
    out = tmp_path / "cmp"
    compared = _invoke(
        ["grid-eval", str(run), str(other), "--compare", *GRID, "--every-episodes", "8", "--out", str(out)]
    )
    assert sorted({int(r["to_episodes"]) for r in _rows(out / "compare.csv")}) == [0, 8]
    assert compared["evaluated"] == 2  # the plain run's naive and final grids; the first run's were cached
    for args in (["--every-episodes", "8"], ["--all-checkpoints", "--every-episodes", "0"]):
        result = CliRunner().invoke(app, ["grid-eval", str(run), *GRID, *args])
        assert result.exit_code == 2 and "--every-episodes" in result.output
        assert len(result.output.strip().splitlines()) == 1


def test_compare_writes_median_and_quartiles_per_group(runs: dict[str, Path], tmp_path: Path) -> None:
    sl, plain = _fresh_copy(runs["sl"], tmp_path / "sl"), _fresh_copy(runs["plain"], tmp_path / "plain")
    out = tmp_path / "cmp"
    printed = _invoke(["grid-eval", str(sl), str(plain), "--compare", *GRID, "--out", str(out)])
    assert printed["groups"] == {"CACTO-SL (k_s=1000)": [str(sl)], "CACTO (k_s=0)": [str(plain)]}
    with (out / "compare.csv").open() as handle:
        header = handle.readline().strip()
    # The original columns first (the mean over solved points), then the mean with fallback.
    assert header == (
        "group,to_episodes,median,q1,q3,runs,fallback_median,fallback_q1,fallback_q3,failures_median,failures_max"
    )
    rows = _rows(out / "compare.csv")
    assert (out / "compare.png").read_bytes()[:4] == b"\x89PNG"
    for group in printed["groups"]:
        mine = [r for r in rows if r["group"] == group]
        assert [int(r["to_episodes"]) for r in mine] == [0, 4, 8]
        assert all(r["runs"] == "1" for r in mine)
    # The per-run curves came from (and went into) each run's cache.
    curve = {
        int(p["to_episodes"]): p["mean"]
        for p in _invoke(["grid-eval", str(sl), *GRID, "--all-checkpoints"])["points"]
    }
    sl_rows = [r for r in rows if r["group"] == "CACTO-SL (k_s=1000)"]
    assert [float(r["median"]) for r in sl_rows] == [curve[e] for e in (0, 4, 8)]
    points = _invoke(["grid-eval", str(sl), *GRID, "--all-checkpoints"])["points"]
    assert [float(r["fallback_median"]) for r in sl_rows] == [p["fallback_mean"] for p in points]

    labelled = _invoke(
        ["grid-eval", "--compare", "--label", f"all={sl},all={plain}", *GRID, "--out", str(out / "l")]
    )
    assert labelled["evaluated"] == 0  # everything cached by the first comparison
    plain_curve = {
        int(p["to_episodes"]): p["mean"]
        for p in _invoke(["grid-eval", str(plain), *GRID, "--all-checkpoints"])["points"]
    }
    for row in labelled["rows"]:
        pair = [curve[row["to_episodes"]], plain_curve[row["to_episodes"]]]
        assert row["group"] == "all" and row["runs"] == 2
        assert row["median"] == pytest.approx(np.median(pair))
        assert (row["q1"], row["q3"]) == pytest.approx(tuple(np.percentile(pair, [25, 75])))


def test_car_headings_are_the_same_for_every_invocation_and_run(tmp_path: Path) -> None:
    car_runs = [_train("dubins.yaml", tmp_path / f"car{seed}", seed, CAR) for seed in (0, 1)]
    args = ["--region", "hard", "--mesh", "7.5", "--workers", "1"]  # 3 x 2 points
    headings = []
    for run in (car_runs[0], car_runs[0], car_runs[1]):
        printed = _invoke(["grid-eval", str(run), *args, "--out", str(tmp_path / f"o{len(headings)}")])
        headings.append([float(r["theta"]) for r in _rows(Path(printed["files"]["policy_csv"]))])
    assert headings[0] == headings[1] == headings[2]
    assert len(set(headings[0])) == 6 and all(-np.pi <= h <= np.pi for h in headings[0])


def test_evaluate_toy_writes_value_gradient_and_policy_plots(runs: dict[str, Path], tmp_path: Path) -> None:
    run = _fresh_copy(runs["toy"], tmp_path / "toy")
    printed = _invoke(["evaluate", str(run), "--workers", "1"])
    files = {k: Path(v) for k, v in printed["files"].items()}
    assert files["value_png"].parent == run / "eval" / "0000040" / "evaluate"
    for key in ("value_png", "value_gradient_png", "policy_png", "trajectories_png"):
        assert files[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", key
    toy = _rows(files["toy_csv"])
    assert len(toy) == 101 and float(toy[0]["x"]) == -5.0 and float(toy[-1]["x"]) == 5.0
    assert all(np.isfinite(float(r[k])) for r in toy for k in ("critic_value", "ddp_vx_naive", "actor_u"))
    states = printed["states"]
    assert len(states) == 9  # the system's evaluation states
    assert len(_rows(files["csv"])) == 9
    # Pure rollout cost: running costs + terminal cost of the actor's rollout from x0.
    opened = RunDir.open(run)
    loaded = opened.loaded
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    warm = PolicyWarmStart(opened.load_policy(latest_checkpoint(run)).actor, problem, 0, 20)
    rollout_states, rollout_controls = warm(np.array([s["x0"] for s in states]))
    expected = [
        problem.trajectory_costs(s, c).sum() for s, c in zip(rollout_states, rollout_controls, strict=True)
    ]
    np.testing.assert_allclose([s["rollout_cost"] for s in states], expected, rtol=1e-12)
    assert all(s["to_policy_cost"] is not None and s["to_naive_cost"] is not None for s in states)


def test_evaluate_given_states_on_a_planar_run(runs: dict[str, Path], tmp_path: Path) -> None:
    args = ["evaluate", str(runs["sl"]), "--x0", "10,0,0,0", "--x0=-10,5,0,0", "--checkpoint", "10"]
    printed = _invoke([*args, "--workers", "1", "--out", str(tmp_path)])
    assert [s["x0"] for s in printed["states"]] == [[10.0, 0.0, 0.0, 0.0], [-10.0, 5.0, 0.0, 0.0]]
    assert printed["checkpoint"]["updates"] == 10
    assert (tmp_path / "trajectories.png").is_file() and not (tmp_path / "value.png").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["grid-eval", "{empty}"], "no checkpoint files"),
        (["evaluate", "{empty}"], "no checkpoint files"),
        (["grid-eval", "{sl}", "--region", "nowhere"], "valid regions: full, hard"),
        (["grid-eval", "{sl}", "--checkpoint", "7"], "no such checkpoint (available updates: 10, 20)"),
        (["evaluate", "{sl}", "--checkpoint", "latest7"], "expected a number of updates or 'latest'"),
        (["grid-eval", "{sl}", "--compare"], "--compare needs at least two run directories"),
        (["grid-eval", "{sl}", "{plain}", "--compare", "--label", "oops"], "expected NAME=RUN"),
        (["grid-eval", "{sl}", "--compare", "--label", "=x"], "both parts non-empty"),
        (["grid-eval", "{sl}", "{plain}"], "several run directories need --compare"),
        (["grid-eval", "{sl}", "--all-checkpoints", "--checkpoint", "10"], "drop --checkpoint"),
        (["grid-eval", "{sl}", "--warm-start", "greedy"], "must be one of naive, policy, both"),
        (["grid-eval", "{sl}", "--set", "task.horizon=5"], "--set task.horizon: a run directory's"),
        (["evaluate", "{sl}", "--set", "training.k_s=0"], "only executor.* and to.max_seconds"),
        (["grid-eval", "{sl}", "--set", "executor.kind=slurm"], "executor.kind: must be one of local, ray"),
        (["grid-eval", "{di}", "--checkpoint", "10"], "needs a run directory"),
        (["grid-eval", "{empty}/..", "--region", "hard"], "not a cacto run directory"),
        (["evaluate", "{sl}", "--x0", "1,2"], "expected 4 comma-separated numbers"),
        (["evaluate", "{nowhere}"], "no such run directory"),
    ],
)
def test_bad_input_exits_2_with_one_line(
    runs: dict[str, Path], tmp_path: Path, args: list[str], message: str
) -> None:
    empty = tmp_path / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    shutil.copy(runs["sl"] / "config.yaml", empty / "config.yaml")
    names = {
        "empty": str(empty),
        "sl": str(runs["sl"]),
        "plain": str(runs["plain"]),
        "di": str(PLUGINS / "double_integrator.yaml"),
        "nowhere": str(tmp_path / "missing"),
    }
    result = CliRunner().invoke(app, [a.format(**names) for a in args])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.output
