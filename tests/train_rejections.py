"""Checks shared by the tests of training keys: a bad value is refused before a run directory is
made, and a key that fixes what a run computes may not change on resume."""

from __future__ import annotations

from pathlib import Path

from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.learning.reporting import Reporter


def assert_train_refuses(tmp_path: Path, config: str, option: str, expected: str) -> None:
    """`cacto train CONFIG --set OPTION` exits 2 with the one line ``expected`` and makes no run."""
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", config, "--run-dir", str(run), "--set", option])
    assert result.exit_code == 2, result.output
    assert expected in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not run.exists()


def assert_resume_refuses(tmp_path: Path, config: str, option: str) -> None:
    """`cacto train --resume RUN --set OPTION` on a tiny run of CONFIG exits 2 naming the key."""
    run = tmp_path / "run"
    start_training(Path(config), run, seed=1, overrides=TINY_TOY, iterations=1, reporter=Reporter(quiet=True))
    result = CliRunner().invoke(app, ["train", "--resume", str(run), "--set", option])
    assert result.exit_code == 2 and option.split("=", 1)[0] in result.output
