"""Duplicate YAML keys, the figure format of `cacto solve --plot`, the file modes of a run directory,
and the message of a non-finite loss before the first checkpoint."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.config import read_yaml
from cacto_cli.errors import UserInputError
from cacto_cli.learning.reporting import Reporter

REPO = Path(__file__).resolve().parents[1]
TOY = REPO / "plugins" / "single_integrator_1d.yaml"


def test_a_key_given_twice_is_refused_with_both_lines(tmp_path: Path) -> None:
    path = tmp_path / "twice.yaml"
    path.write_text(
        "system:\n  name: single_integrator_1d\ntraining:\n  e_update: 5\n  k_s: 1\n  e_update: 7\n"
    )
    with pytest.raises(
        UserInputError, match=r"line 6.*duplicate key 'e_update' \(first on line 4, again on line 6\)"
    ):
        read_yaml(path)
    path.write_text("training:\n  e_update: 5\ncost:\n  name: x\ntraining:\n  k_s: 1\n")
    out = CliRunner().invoke(app, ["config", "show", str(path)])
    assert out.exit_code == 2 and "duplicate key 'training' (first on line 1, again on line 5)" in out.output
    assert len(out.output.strip().splitlines()) == 1


def test_merge_keys_may_still_be_overridden(tmp_path: Path) -> None:
    path = tmp_path / "merge.yaml"
    path.write_text("base: &b {e_update: 5, k_s: 1}\ntraining:\n  <<: *b\n  e_update: 7\n")
    assert read_yaml(path)["training"] == {"e_update": 7, "k_s": 1}


def test_solve_refuses_a_figure_format_before_solving(tmp_path: Path) -> None:
    out = CliRunner().invoke(app, ["solve", str(TOY), "--x0", "1.0", "--plot", str(tmp_path / "out.txt")])
    assert out.exit_code == 2
    assert (
        out.output.startswith("error: --plot ") and "supported formats:" in out.output and "png" in out.output
    )
    assert len(out.output.strip().splitlines()) == 1 and not (tmp_path / "out.txt").exists()


def test_run_files_follow_the_umask(tmp_path: Path) -> None:
    previous = os.umask(0o022)
    try:
        run = tmp_path / "run"
        start_training(TOY, run, seed=1, overrides=TINY_TOY, iterations=1, reporter=Reporter(quiet=True))
    finally:
        os.umask(previous)
    written = [run / "config.yaml", run / "buffer.h5", *(run / "checkpoints").glob("*.h5")]
    assert len(written) >= 3
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, path


def test_gitignore_names_the_virtual_environment() -> None:
    assert ".venv/" in (REPO / ".gitignore").read_text().splitlines()


def test_a_non_finite_loss_before_the_first_checkpoint_does_not_point_at_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cacto_cli.learning import updates

    def nan_update(self: updates.NetworkUpdater, batch: object, weights: object) -> object:
        stats, td = original(self, batch, weights)
        return type(stats)(**{**stats.__dict__, "value_loss": float("nan")}), td

    original = updates.NetworkUpdater.__call__
    monkeypatch.setattr(updates.NetworkUpdater, "__call__", nan_update)
    run = tmp_path / "run"
    args = ["train", str(TOY), "--run-dir", str(run)]
    for option in TINY_TOY:
        args += ["--set", option]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 1
    line = [text for text in out.output.splitlines() if text.startswith("internal error:")]
    assert len(line) == 1 and "non-finite loss at update 1" in line[0]
    assert "no checkpoint was written yet" in line[0] and "checkpoints" not in line[0].split(";")[-1]
    assert not run.exists()
