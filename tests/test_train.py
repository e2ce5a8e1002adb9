"""`cacto train`: run-directory layout, exact resume, refusal to overwrite, signals, bad losses."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.errors import InternalFailure
from cacto_cli.learning import updates as updates_module
from cacto_cli.learning.checkpoint import list_checkpoints, load_checkpoint
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.reporting import Reporter

TOY = "plugins/single_integrator_1d.yaml"
TINY = TINY_TOY
QUIET = Reporter(quiet=True)


def set_options(overrides: list[str]) -> list[str]:
    """["a=1", "b=2"] -> ["--set", "a=1", "--set", "b=2"]."""
    return [part for item in overrides for part in ("--set", item)]


def test_train_tiny_toy_leaves_run_directory(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), "--seed", "3", *set_options(TINY)])
    assert result.exit_code == 0, result.output
    assert "finished: 40 updates, 12 TO episodes" in result.output
    assert (run / "config.yaml").is_file()
    assert (run / "buffer.h5").is_file()
    updates = [u for u, _ in list_checkpoints(run)]
    assert updates == [10, 15, 20, 30, 40]  # every 10 updates, and at each iteration end
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in records] == [1, 2]
    assert [r["updates"] for r in records] == [15, 40]
    assert [r["to_episodes"] for r in records] == [6, 12]
    for key in (
        "critic_value_loss",
        "critic_gradient_loss",
        "actor_loss",
        "mean_to_cost",
        "seconds_to",
        "seconds_updates",
    ):
        assert np.isfinite(records[-1][key]), key
    checkpoint = load_checkpoint(run / "checkpoints" / "0000040.h5")
    assert checkpoint.counters["updates"] == 40 and checkpoint.counters["to_episodes"] == 12
    buffer = ReplayBuffer.load(run / "buffer.h5")
    # Each of the 12 episodes stores its H+1 nodes, H = 20 - t0 step.
    assert buffer.total_added == checkpoint.counters["buffer_total_added"] > 12
    with h5py.File(run / "checkpoints" / "0000040.h5") as handle:
        assert "actor" in handle and "critic" in handle and "target_critic" in handle


def _weights(path: Path) -> dict[str, torch.Tensor]:
    checkpoint = load_checkpoint(path)
    out = {}
    for name in ("actor", "critic", "target_critic"):
        for key, value in getattr(checkpoint, name).state_dict().items():
            out[f"{name}.{key}"] = value
    return out


def without_timings(row: dict[str, object]) -> dict[str, object]:
    """A metrics row without its wall times, which differ between two runs of the same computation."""
    return {k: v for k, v in row.items() if not k.startswith("seconds_") and k != "ms_per_update"}


# A cosine learning-rate schedule changes the rate at every update; a resumed run must follow it.
SCHEDULES = pytest.mark.parametrize(
    "schedule", [[], ["training.lr_schedule=cosine"]], ids=["constant", "cosine"]
)


@SCHEDULES
def test_resume_equals_uninterrupted_run(tmp_path: Path, schedule: list[str]) -> None:
    straight, split = tmp_path / "straight", tmp_path / "split"
    options = [*TINY, *schedule]
    start_training(Path(TOY), straight, seed=5, overrides=options, reporter=QUIET)
    first = start_training(Path(TOY), split, seed=5, overrides=options, iterations=1, reporter=QUIET)
    assert not first.finished and first.updates == 15
    second = start_training(None, resume=split, reporter=QUIET)
    assert second.finished and second.updates == 40
    a, b = _weights(straight / "checkpoints/0000040.h5"), _weights(split / "checkpoints/0000040.h5")
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    buf_a, buf_b = ReplayBuffer.load(straight / "buffer.h5"), ReplayBuffer.load(split / "buffer.h5")
    assert (buf_a.position, buf_a.size, buf_a.total_added) == (buf_b.position, buf_b.size, buf_b.total_added)
    for key in buf_a.data:
        assert np.array_equal(buf_a.data[key], buf_b.data[key]), key
    lines_a = [json.loads(x) for x in (straight / "metrics.jsonl").read_text().splitlines()]
    lines_b = [json.loads(x) for x in (split / "metrics.jsonl").read_text().splitlines()]
    assert [r["updates"] for r in lines_a] == [r["updates"] for r in lines_b]
    assert lines_a[-1]["critic_value_loss"] == lines_b[-1]["critic_value_loss"]
    assert [without_timings(r) for r in lines_a] == [without_timings(r) for r in lines_b]


@SCHEDULES
def test_resume_mid_iteration_from_periodic_checkpoint(tmp_path: Path, schedule: list[str]) -> None:
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    options = [*TINY, *schedule]
    start_training(Path(TOY), straight, seed=2, overrides=options, reporter=QUIET)
    start_training(Path(TOY), cut, seed=2, overrides=options, reporter=QUIET)
    # Pretend the run was killed right after the checkpoint at update 30 (inside iteration 2).
    for path in (cut / "checkpoints").glob("*.h5"):
        if int(path.stem) > 30:
            path.unlink()
    start_training(None, resume=cut, reporter=QUIET)
    a, b = _weights(straight / "checkpoints/0000040.h5"), _weights(cut / "checkpoints/0000040.h5")
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_new_run_never_overwrites_a_non_empty_directory(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "notes.txt").write_text("keep me")
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), "--set", "executor.workers=1"])
    assert result.exit_code == 2
    assert "not empty" in result.output and "--resume" in result.output
    assert (run / "notes.txt").read_text() == "keep me"


def test_resume_refuses_changes_to_the_algorithm(tmp_path: Path) -> None:
    run = tmp_path / "run"
    start_training(Path(TOY), run, seed=1, overrides=TINY, iterations=1, reporter=QUIET)
    result = CliRunner().invoke(app, ["train", "--resume", str(run), "--set", "training.k_s=0"])
    assert result.exit_code == 2
    assert "training.k_s" in result.output


def test_resume_without_checkpoint_is_bad_input(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["train", "--resume", str(tmp_path / "missing")])
    assert result.exit_code == 2
    assert "no such run directory" in result.output


def test_non_finite_loss_stops_with_message_and_keeps_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = updates_module.update_step
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        stats, td = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 22:
            stats.value_loss = float("nan")
        return stats, td

    monkeypatch.setattr(updates_module, "update_step", poisoned)
    run = tmp_path / "run"
    with pytest.raises(InternalFailure, match="non-finite loss at update 22"):
        start_training(Path(TOY), run, seed=0, overrides=TINY, reporter=QUIET)
    assert [u for u, _ in list_checkpoints(run)] == [10, 15, 20]
    load_checkpoint(run / "checkpoints/0000020.h5")


def test_sigterm_writes_checkpoint_and_prints_resume_hint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    overrides = [
        o for o in TINY if not o.startswith(("training.max_updates", "training.updates_per_iteration"))
    ]
    overrides += ["training.max_updates=1000000", "training.updates_per_iteration=[1000000]"]
    command = [sys.executable, "-m", "cacto_cli", "train", TOY, "--run-dir", str(run)]
    command += set_options(overrides)
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not list_checkpoints(run) and time.time() < deadline:
        time.sleep(0.2)
    process.send_signal(signal.SIGTERM)
    _out, err = process.communicate(timeout=60)
    assert process.returncode == 143, err
    assert f"cacto train --resume {run}" in err
    assert "Traceback" not in err
    latest = list_checkpoints(run)[-1][0]
    assert latest > 10
    assert load_checkpoint(run / f"checkpoints/{latest:07d}.h5").counters["updates"] == latest


def test_cuda_without_a_gpu_is_refused_before_the_run_directory_exists(tmp_path: Path) -> None:
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    run = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", TOY, "--run-dir", str(run), "--set", "training.device=cuda"])
    assert result.exit_code == 2
    assert "training.device" in result.output
    assert not run.exists()


@pytest.mark.parametrize(
    "options",
    [
        ["training.prioritized=true"],
        ["training.monte_carlo=true"],
        ["training.k_s=0"],
        ["networks.critic_type=elu"],
        ["networks.critic_type=relu"],
        ["networks.critic_type=sine-elu"],
    ],
    ids=["prioritized", "monte-carlo", "plain-cacto", "elu", "relu", "sine-elu"],
)
def test_training_variants_run_to_the_end(tmp_path: Path, options: list[str]) -> None:
    outcome = start_training(Path(TOY), tmp_path / "run", seed=0, overrides=TINY + options, reporter=QUIET)
    assert outcome.finished and outcome.updates == 40
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert np.isfinite(records[-1]["critic_value_loss"])
    if "training.k_s=0" in options:
        assert records[-1]["critic_gradient_loss"] == 0.0
    else:
        assert records[-1]["critic_gradient_loss"] > 0.0
    if "training.prioritized=true" in options:
        buffer = ReplayBuffer.load(tmp_path / "run" / "buffer.h5")
        assert buffer.prioritized and len(set(buffer.priorities[: buffer.size].round(12))) > 1


@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_full_horizon_fraction_starts_that_share_of_episodes_at_time_zero(
    tmp_path: Path, fraction: float
) -> None:
    # 2 iterations of 6 episodes, H = 20; the buffer keeps every node so each episode can be counted.
    overrides = [*TINY, "training.buffer_size=1000", f"training.full_horizon_fraction={fraction}"]
    outcome = start_training(Path(TOY), tmp_path / "run", seed=3, overrides=overrides, reporter=QUIET)
    assert outcome.to_failures == 0
    buffer = ReplayBuffer.load(tmp_path / "run" / "buffer.h5")
    times = buffer.data["state"][: buffer.size, -1]
    full_episodes = int(np.sum(times == 0.0))  # only an episode that starts at t = 0 stores a node there
    if fraction == 0.0:
        assert full_episodes == 0  # the reference's sampling: start steps in 1 … T−1
    elif fraction == 1.0:
        assert full_episodes == 12 and buffer.size == 12 * 21
    else:
        assert 0 < full_episodes < 12
