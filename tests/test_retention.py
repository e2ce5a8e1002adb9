"""Checkpoint retention: training.keep_checkpoints during training and ``cacto runs prune``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.learning.checkpoint import list_checkpoints, load_checkpoint
from cacto_cli.learning.retention import plan_retention, referenced_checkpoints
from cacto_cli.run_dir import RunDir, run_config_hash
from cacto_cli.study.spec import load_study

REPO = Path(__file__).resolve().parents[1]
TOY = str(REPO / "plugins" / "single_integrator_1d.yaml")
RELEASE = REPO / "tests" / "data" / "run_release"


def _sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def _train_toy(run: Path, keep: int) -> None:
    """The tiny toy run (seed 2) with ``training.keep_checkpoints=keep``; it must finish."""
    args = ["train", TOY, "--run-dir", str(run), "--seed", "2"]
    result = CliRunner().invoke(app, [*args, *_sets([*TINY_TOY, f"training.keep_checkpoints={keep}"])])
    assert result.exit_code == 0, result.output


def _updates(run: Path) -> list[int]:
    return [u for u, _ in list_checkpoints(run)]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny toy run keeping every checkpoint: 10, 15, 20, 30, 40."""
    run = tmp_path_factory.mktemp("retention") / "all"
    _train_toy(run, keep=0)
    assert _updates(run) == [10, 15, 20, 30, 40]
    return run


def test_training_keeps_the_last_n_and_the_same_final_state(full_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "two"
    _train_toy(run, keep=2)
    assert _updates(run) == [30, 40]
    # Pruning changes neither what is trained nor the hash (keep_checkpoints is a resumable key).
    ours, theirs = (
        load_checkpoint(run / "checkpoints/0000040.h5"),
        load_checkpoint(full_run / "checkpoints/0000040.h5"),
    )
    assert ours.config_hash == theirs.config_hash
    for key, value in ours.actor.state_dict().items():
        assert value.equal(theirs.actor.state_dict()[key]), key
    assert (run / "buffer.h5").read_bytes() == (full_run / "buffer.h5").read_bytes()
    resolved = RunDir.open(run).resolved
    assert run_config_hash(resolved) == run_config_hash(
        {**resolved, "training": {**resolved["training"], "keep_checkpoints": 0}}
    )


def test_prune_keeps_latest_recent_and_referenced(full_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    # An evaluation output of checkpoint 15 and a cache entry naming checkpoint 10 by its file.
    (run / "eval" / "0000015" / "line").mkdir(parents=True)
    (run / "eval" / "cache" / "line").mkdir(parents=True)
    entry = {"checkpoint": {"file": str(run / "checkpoints" / "0000010.h5"), "name": "0000010"}}
    (run / "eval" / "cache" / "line" / "policy-0000010-x.json").write_text(json.dumps(entry))
    assert referenced_checkpoints(run) == {"0000010", "0000015"}
    dry = CliRunner().invoke(app, ["runs", "prune", str(run), "--keep", "1", "--dry-run", "--json"])
    assert dry.exit_code == 0, dry.output
    assert [e["updates"] for e in json.loads(dry.stdout)["removed"]] == [20, 30]
    assert _updates(run) == [10, 15, 20, 30, 40]  # nothing removed by a dry run
    result = CliRunner().invoke(app, ["runs", "prune", str(run), "--keep", "1"])
    assert result.exit_code == 0, result.output
    assert "removed 2 checkpoints" in result.output
    assert _updates(run) == [10, 15, 40]
    kept = {u: why for u, _, why in plan_retention(run, 1).kept}
    assert kept[40].startswith("latest") and "evaluation" in kept[10] and "evaluation" in kept[15]
    # The pruned run resumes from its latest checkpoint.
    resumed = CliRunner().invoke(app, ["train", "--resume", str(run), "--set", "training.max_updates=50"])
    assert resumed.exit_code == 0, resumed.output
    assert "resumed from" in resumed.output and "0000040.h5" in resumed.output
    assert _updates(run) == [10, 15, 40, 50, 60, 65]  # the run's keep_checkpoints is 0: all kept


def test_prune_defaults_to_the_runs_setting_and_keep_zero_keeps_all(tmp_path: Path) -> None:
    run = tmp_path / "release"
    shutil.copytree(RELEASE, run)
    shutil.rmtree(run / "eval")
    assert CliRunner().invoke(app, ["runs", "prune", str(run), "--keep", "0"]).exit_code == 0
    assert _updates(run) == [20, 40]
    result = CliRunner().invoke(app, ["runs", "prune", str(run)])  # keep_checkpoints: 5 (default)
    assert result.exit_code == 0 and _updates(run) == [20, 40]
    assert CliRunner().invoke(app, ["runs", "prune", str(run), "--keep", "1"]).exit_code == 0
    assert _updates(run) == [40]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--keep", "-1"], "--keep: must be >= 0"),
        (["--keep", "x"], "--keep"),
    ],
)
def test_bad_keep_exits_2(tmp_path: Path, args: list[str], message: str) -> None:
    run = tmp_path / "release"
    shutil.copytree(RELEASE, run)
    result = CliRunner().invoke(app, ["runs", "prune", str(run), *args])
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output
    assert _updates(run) == [20, 40]


def test_prune_of_a_missing_run_exits_2(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["runs", "prune", str(tmp_path / "nowhere")])
    assert result.exit_code == 2 and "no such run directory" in result.output


def test_a_bad_keep_checkpoints_setting_exits_2(tmp_path: Path) -> None:
    args = [
        "train",
        TOY,
        "--run-dir",
        str(tmp_path / "r"),
        *_sets([*TINY_TOY, "training.keep_checkpoints=-2"]),
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "training.keep_checkpoints" in result.output


def _study(folder: Path, extra: list[str]) -> Path:
    study = {
        "base": TOY,
        "out": str(folder / "out"),
        "seeds": [0],
        "set": [*TINY_TOY, *extra],
        "variants": [{"name": "SL", "set": []}, {"name": "three", "set": ["training.keep_checkpoints=3"]}],
        "evaluation": {"region": "line", "mesh": 2.5, "checkpoints": "all"},
    }
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path


def test_a_studys_runs_keep_every_checkpoint_unless_it_says_otherwise(tmp_path: Path) -> None:
    """A study's learning curves pick among the checkpoints on disk after training: its runs keep
    them all by default; a study (or variant) that sets keep_checkpoints gets what it asks."""
    spec = load_study(_study(tmp_path, []))
    kept = {v.name: v.data["training"]["keep_checkpoints"] for v in spec.variants}
    assert kept == {"SL": 0, "three": 3}
    spec = load_study(_study(tmp_path, ["training.keep_checkpoints=2"]))
    assert {v.data["training"]["keep_checkpoints"] for v in spec.variants} == {2, 3}
