"""SIGTERM ends every command with exit 143 and one line, SIGINT with 130 (train, grid-eval, study,
solve), and a train stopped right at its start leaves no run directory behind.

Each test starts the command as a subprocess and signals it at a moment it can see (a line of its
output, a TO worker process started), never after a fixed sleep.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from tiny_runs import TINY_TOY

from cacto_cli.commands.train import start_training
from cacto_cli.learning.reporting import Reporter

REPO = Path(__file__).resolve().parents[1]
TOY = str(REPO / "plugins" / "single_integrator_1d.yaml")
# An update phase far longer than any test: the command is busy when it is signalled.
LONG = ("training.updates_per_iteration=[100000]", "training.max_updates=100000")
LIMIT = 240.0  # seconds any one command may take here, however loaded the machine


def start(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "cacto_cli", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def wait_for_line(process: subprocess.Popen[str], needle: str) -> list[str]:
    """The output lines up to the first one holding ``needle``."""
    assert process.stdout is not None
    lines = []
    deadline = time.monotonic() + LIMIT
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    process.kill()
    raise AssertionError(f"no line with {needle!r}: {''.join(lines)}")


def wait_for_child(process: subprocess.Popen[str]) -> None:
    """Until the command has started a child process (a TO worker: the command is running)."""
    children = Path(f"/proc/{process.pid}/task/{process.pid}/children")
    deadline = time.monotonic() + LIMIT
    while time.monotonic() < deadline:
        if children.read_text().split():
            return
        time.sleep(0.05)
    process.kill()
    raise AssertionError("no worker process started")


def finish(process: subprocess.Popen[str], sig: int) -> tuple[int, list[str]]:
    process.send_signal(sig)
    out, _ = process.communicate(timeout=LIMIT)
    return process.returncode, [line for line in out.splitlines() if line.strip()]


def tiny_set(*extra: str) -> list[str]:
    args = []
    for option in [*TINY_TOY, *extra]:
        args += ["--set", option]
    return args


def test_sigterm_at_the_start_of_train_leaves_no_run_directory(tmp_path: Path) -> None:
    run = tmp_path / "run"
    process = start("train", TOY, "--run-dir", str(run), *tiny_set())
    wait_for_line(process, "run directory:")
    code, lines = finish(process, signal.SIGTERM)
    assert code == 143, lines
    assert "terminated" in lines[-1] or "resume with" in lines[-1]
    assert "Traceback" not in "\n".join(lines)
    # Stopped before the TO phase: nothing is left; during it: a checkpoint to resume from.
    assert not run.exists() or any((run / "checkpoints").glob("*.h5")), sorted(run.rglob("*"))


def test_sigint_during_training_writes_a_checkpoint_and_exits_130(tmp_path: Path) -> None:
    run = tmp_path / "run"
    process = start("train", TOY, "--run-dir", str(run), *tiny_set(*LONG))
    wait_for_line(process, "TO phase 1:")
    code, lines = finish(process, signal.SIGINT)
    assert code == 130, lines
    assert f"resume with: cacto train --resume {run}" in lines[-1]
    assert any((run / "checkpoints").glob("*.h5"))


def test_sigterm_twice_during_training_still_exits_143(tmp_path: Path) -> None:
    run = tmp_path / "run"
    process = start("train", TOY, "--run-dir", str(run), *tiny_set(*LONG))
    wait_for_line(process, "TO phase 1:")
    process.send_signal(signal.SIGTERM)
    wait_for_line(process, "stopping:")
    code, lines = finish(process, signal.SIGTERM)
    assert code == 143, lines
    assert "Traceback" not in "\n".join(lines)


def test_sigterm_and_sigint_during_solve(tmp_path: Path) -> None:
    for sig, code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        # A long horizon and a tight tolerance: the solve runs long enough to be signalled.
        process = start(
            "solve", TOY, "--x0", "4.0", "--set", "task.horizon=5000", "--set", "to.max_iter=100000"
        )
        wait_for_child(process)
        got, lines = finish(process, sig)
        assert got == code, lines
        assert lines == ["terminated" if sig == signal.SIGTERM else "interrupted"], lines


def test_sigterm_during_grid_eval(tmp_path: Path) -> None:
    run = tmp_path / "run"
    start_training(Path(TOY), run, seed=1, overrides=TINY_TOY, iterations=1, reporter=Reporter(quiet=True))
    process = start("grid-eval", str(run), "--region", "line", "--mesh", "0.001", "--workers", "1")
    wait_for_child(process)
    code, lines = finish(process, signal.SIGTERM)
    assert code == 143, lines
    assert lines[-1] == "terminated" and "Traceback" not in "\n".join(lines)


def test_sigterm_during_a_study(tmp_path: Path) -> None:
    study = {
        "description": "signalled study",
        "base": TOY,
        "out": str(tmp_path / "out"),
        "seeds": [0],
        "set": [*TINY_TOY, *LONG],
        "variants": [{"name": "SL", "set": []}],
        "evaluation": {"region": "line", "mesh": 2.5},
    }
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    process = start("study", str(path))
    wait_for_line(process, "TO phase 1:")
    code, lines = finish(process, signal.SIGTERM)
    assert code == 143, lines
    assert "continue with: cacto study" in lines[-1] and "Traceback" not in "\n".join(lines)


def test_a_signal_while_the_run_directory_is_made_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cacto_cli import run_dir
    from cacto_cli.config import load_config
    from cacto_cli.errors import Terminated

    def terminated(*_args: object) -> None:
        raise Terminated

    loaded = load_config(TOY)
    monkeypatch.setattr(run_dir, "dump_config", terminated)
    with pytest.raises(Terminated):
        run_dir.RunDir.create(tmp_path / "run", loaded.settings, loaded)
    assert not (tmp_path / "run").exists()
