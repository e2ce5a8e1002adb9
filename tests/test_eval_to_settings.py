"""TO settings at evaluation time: ``evaluate``/``grid-eval RUN --set to.KEY=VALUE`` (issue 25, item 7).

The overrides change how the run's problems are solved for one call: the results differ, are cached
apart from the run's own (whose cache keys stay what they were), and the outputs name them. Keys that
would change the problem or what was learned are refused.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.config import read_yaml
from cacto_cli.evaluation.evaluate import evaluate_run
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import EVALUATION_TO_KEYS, RunDir
from cacto_cli.settings import SCHEMA

REPO = Path(__file__).resolve().parents[1]
RELEASE = REPO / "tests" / "data" / "run_release"
EXPECTED = json.loads((REPO / "tests" / "data" / "run_release.json").read_text())
GRID = ["--region", "line", "--mesh", "2.5", "--workers", "1"]  # 5 points of the toy's line
ONE_ITERATION = ["--set", "to.max_iter=1"]  # far fewer than the ~5 a toy solve takes
MAX_ITER = "Maximum_Iterations_Exceeded"


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny 1-D toy run (checkpoints at 10, 20, 30 and 40 updates)."""
    run = tmp_path_factory.mktemp("toy") / "run"
    start_training(REPO / "plugins" / "single_integrator_1d.yaml", run, overrides=TINY_TOY,
                   reporter=Reporter(quiet=True))  # fmt: skip
    return run


def _copy(run: Path, target: Path) -> Path:
    shutil.copytree(run, target, ignore=shutil.ignore_patterns("eval"))
    return target


def _invoke(args: list[str]) -> tuple[dict[str, Any], str]:
    """The --json output of a command and what it printed to stderr."""
    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout), result.stderr


def _cache_files(run: Path) -> set[str]:
    return {p.name for p in (run / "eval" / "cache").rglob("*.json")}


def test_grid_eval_with_other_to_settings_solves_apart_and_reuses_its_own_cache(
    toy: Path, tmp_path: Path
) -> None:
    run = _copy(toy, tmp_path / "run")
    args = ["grid-eval", str(run), *GRID, "--warm-start", "both"]
    base, _ = _invoke(args)
    assert not base["naive_cached"] and base["to_overrides"] == {}
    assert base["naive"]["failures"] == 0 and base["policy"]["failures"] == 0
    base_files = _cache_files(run)
    base_summary = (run / "eval" / "0000040" / "line_mesh2.5" / "summary.json").read_text()

    limited, printed = _invoke([*args, *ONE_ITERATION])
    assert not limited["naive_cached"]  # the run's cached naive grid is not reused for other settings
    assert "grid line (naive)" in printed
    assert limited["to_overrides"] == {"max_iter": 1}
    assert limited["naive"]["failures"] > 0 and limited["policy"]["failures"] > 0
    limited_files = _cache_files(run)
    assert len(limited_files - base_files) == 2  # its own naive and policy entries
    out = run / "eval" / "0000040" / "line_mesh2.5_to.max_iter=1"  # beside the run's own outputs
    assert Path(limited["files"]["summary_json"]) == out / "summary.json"
    assert json.loads((out / "summary.json").read_text())["to_overrides"] == {"max_iter": 1}
    for name in ("grid_naive.json", "grid_policy.json"):
        record = json.loads((out / name).read_text())
        assert record["to_overrides"] == {"max_iter": 1}
        assert {p["status"] for p in record["points"] if not p["success"]} == {MAX_ITER}
    base_dir = run / "eval" / "0000040" / "line_mesh2.5"
    assert (base_dir / "summary.json").read_text() == base_summary  # left as it was
    assert "to_overrides" not in json.loads((base_dir / "grid_naive.json").read_text())

    again, printed = _invoke([*args, *ONE_ITERATION])
    assert again["naive_cached"] and again["naive"] == limited["naive"]
    assert "grid line (naive)" not in printed  # read back, not solved
    assert _cache_files(run) == limited_files  # nothing new

    plain, _ = _invoke(args)
    assert plain["naive_cached"] and plain["naive"] == base["naive"] and plain["to_overrides"] == {}


def test_settings_that_change_no_grid_keep_the_cache_and_a_curve_is_cached_per_setting(
    toy: Path, tmp_path: Path
) -> None:
    run = _copy(toy, tmp_path / "run")
    args = ["grid-eval", str(run), *GRID, "--all-checkpoints"]
    base, _ = _invoke(args)
    assert base["to_overrides"] == {} and not any(p["cached"] for p in base["points"])
    # The solver's memory and training's fallback change no grid result: the cache is read.
    same, _ = _invoke([*args, "--set", "to.solver_cache_mb=100", "--set", "to.fallback=none"])
    assert all(p["cached"] for p in same["points"])
    assert same["to_overrides"] == {"solver_cache_mb": 100, "fallback": "none"}
    assert [p["mean"] for p in same["points"]] == [p["mean"] for p in base["points"]]

    limited, _ = _invoke([*args, *ONE_ITERATION])
    assert not any(p["cached"] for p in limited["points"]) and len(limited["points"]) == len(base["points"])
    assert all(p["failures"] > 0 for p in limited["points"]) and limited["to_overrides"] == {"max_iter": 1}
    curve = run / "eval" / "learning_curve_line_mesh2.5_to.max_iter=1.json"
    assert Path(limited["files"]["json"]) == curve
    assert json.loads(curve.read_text())["to_overrides"] == {"max_iter": 1}
    assert "to_overrides" not in json.loads((run / "eval" / "learning_curve_line_mesh2.5.json").read_text())
    again, _ = _invoke([*args, *ONE_ITERATION])
    assert all(p["cached"] for p in again["points"])
    assert [p["failures"] for p in again["points"]] == [p["failures"] for p in limited["points"]]


def test_evaluate_with_other_to_settings(toy: Path, tmp_path: Path) -> None:
    run = _copy(toy, tmp_path / "run")
    opened = RunDir.open(run)
    plain = evaluate_run(opened, "latest", None, 1, tmp_path / "plain", "off", toy_points=3)
    assert all(p.success for p in plain.policy) and all(n.success for n in plain.naive)
    result = CliRunner().invoke(app, ["evaluate", str(run), "--x0", "2", "--x0=-4", "--workers", "1",
                                      *ONE_ITERATION])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "TO settings set for this evaluation (--set): to.max_iter=1" in result.stdout
    written = json.loads((run / "eval" / "0000040" / "evaluate_to.max_iter=1" / "evaluate.json").read_text())
    assert written["to_overrides"] == {"max_iter": 1}
    assert [s["x0"] for s in written["states"]] == [[2.0], [-4.0]]
    assert {(s["to_policy_status"], s["to_naive_status"]) for s in written["states"]} == {
        (MAX_ITER, MAX_ITER)
    }
    assert not (run / "eval" / "0000040" / "evaluate").exists()


def test_the_release_run_keeps_its_cache_and_solves_overrides_apart(tmp_path: Path) -> None:
    """The cache keys of a call without --set are those an earlier release wrote."""
    run = tmp_path / "run_release"
    shutil.copytree(RELEASE, run)
    args = ["grid-eval", str(run), *EXPECTED["learning_curve"]["args"], "--workers", "1"]
    limited, _ = _invoke([*args, "--set", "to.max_seconds=5"])
    assert not any(p["cached"] for p in limited["points"])  # 60 s solved them: not this setting's
    plain, _ = _invoke(args)
    points = {p["checkpoint"]: p for p in plain["points"]}
    for name, figures in EXPECTED["learning_curve"]["points"].items():
        assert points[name]["cached"] and points[name]["mean"] == figures["mean"], name


def test_overrides_are_this_calls_only_and_checkpoints_still_load(toy: Path, tmp_path: Path) -> None:
    run = _copy(toy, tmp_path / "run")
    stored = (run / "config.yaml").read_text()
    opened = RunDir.open(run)
    digest = opened.config_hash
    opened.use_overrides(["to.max_seconds=5", "to.solver=ipopt", "to.tol=1e-4", "executor.workers=1"])
    assert opened.to_overrides == {"max_seconds": 5.0, "solver": "ipopt", "tol": 1e-4}
    assert opened.loaded.problem_spec.to.solver == "ipopt" and opened.loaded.settings.to.max_seconds == 5.0
    assert opened.config_hash == digest and (run / "config.yaml").read_text() == stored
    latest = opened.latest_checkpoint()
    assert latest is not None and opened.load_policy(latest).updates == 40
    assert load_checkpoint(latest).config_hash == digest
    assert read_yaml(run / "config.yaml")["to"]["solver"] == "fatrop"


def test_every_listed_key_is_a_to_setting_an_evaluation_accepts(toy: Path) -> None:
    assert "control_bounds" not in EVALUATION_TO_KEYS
    for key in EVALUATION_TO_KEYS:
        spec = SCHEMA["to"][key]  # a TO setting
        value = json.dumps(spec.default) if not isinstance(spec.default, str) else spec.default
        opened = RunDir.open(toy)
        opened.use_overrides([f"to.{key}={value}"])
        assert list(opened.to_overrides) == [key]
        assert getattr(opened.settings.to, key) == spec.default


@pytest.mark.parametrize("command", ["grid-eval", "evaluate"])
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("to.control_bounds=hard", "--set to.control_bounds: a run directory's configuration is fixed"),
        ("task.horizon=5", "--set task.horizon: a run directory's configuration is fixed"),
        ("training.k_s=0", "--set training.k_s: a run directory's configuration is fixed"),
        ("cost.w_u=1", "--set cost.w_u: a run directory's configuration is fixed"),
        ("to.max_iterr=3", "--set to.max_iterr: not a TO setting (did you mean 'to.max_iter'?)"),
        ("to.max_iter=0", "--set to.max_iter: must be > 0, got 0"),
        ("to.max_seconds=soon", "--set to.max_seconds:"),
        ("to.solver=snopt", "--set to.solver: must be one of fatrop, ipopt, got 'snopt'"),
    ],
)
def test_a_refused_key_or_bad_value_exits_2_with_one_line(
    toy: Path, command: str, override: str, message: str
) -> None:
    result = CliRunner().invoke(app, [command, str(toy), "--workers", "1", "--set", override])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    if "fixed" in message:
        assert "executor.*" in lines[0] and "to.max_seconds" in lines[0]
