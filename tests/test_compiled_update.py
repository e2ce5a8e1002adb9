"""training.compile: the compiled network update against the eager one, exact resume of a compiled
run, and the choice between them (auto, true, false, untranslatable plugins).

Every compiled test uses the same networks, batch size and loss terms (COMPILED), so they share one
graph: the first compiles it (tens of seconds on a cold cache), the others load it from the cache.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch
from rich.console import Console
from test_casadi_torch import Passthrough
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.config import LoadedConfig, load_config
from cacto_cli.learning import compiled_update as compiled_module
from cacto_cli.learning import loop as loop_module
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.learning.compiled_update import compile_decision
from cacto_cli.learning.loop import TrainingLoop
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.schedules import schedule_learning_rates
from cacto_cli.run_dir import RunDir

TOY = Path("plugins/single_integrator_1d.yaml")
QUIET = Reporter(quiet=True)
# The tiny toy run with every term of the update: prioritized replay weights, L1 and L2.
LOSS_TERMS = ["training.prioritized=true", "training.reg_l1=1e-4", "training.reg_l2=1e-3"]
COMPILED = [*TINY_TOY, *LOSS_TERMS, "training.compile=true"]
EAGER = [*TINY_TOY, *LOSS_TERMS, "training.compile=false"]
# A learning rate that changes at every update (training.lr_schedule), down to 5 % at 30 updates.
COSINE = ["training.lr_schedule=cosine", "training.lr_final=0.05", "training.max_updates=30"]
needs_compiler = pytest.mark.skipif(
    compiled_module.find_cpp_compiler()[0] is None, reason="no working C++ compiler for torch.compile"
)


def recording_reporter() -> tuple[Reporter, io.StringIO]:
    text = io.StringIO()
    return Reporter(console=Console(file=text, width=200, force_terminal=False)), text


def new_trainer(loaded: LoadedConfig, path: Path, seed: int, reporter: Reporter) -> TrainingLoop:
    """A trainer on a new run directory at ``path``."""
    return TrainingLoop(RunDir.create(path, loaded.settings, loaded), reporter, seed=seed)


def random_batches(
    trainer: TrainingLoop, count: int, seed: int
) -> list[tuple[dict[str, torch.Tensor], torch.Tensor]]:
    """Batches shaped like the replay buffer's (float32 states, bool flags) with prioritized weights."""
    rng = np.random.default_rng(seed)
    system = trainer.loaded.system
    size = trainer.settings.batch_size
    out = []
    for _ in range(count):
        x = rng.uniform(system.sampling_low, system.sampling_high, size=(size, system.n))
        t = rng.integers(0, system.horizon, size=(size, 1)) * system.dt
        x_next = rng.uniform(system.sampling_low, system.sampling_high, size=(size, system.n))
        batch = {
            "state": np.concatenate([x, t], axis=1),
            "next_state": np.concatenate([x_next, t + 5 * system.dt], axis=1),
            "cost_to_go": rng.uniform(-2.0, 20.0, size=size),
            "value_gradient": rng.normal(0.0, 3.0, size=(size, system.n)),
            "done": rng.random(size) < 0.3,
            "terminal": rng.random(size) < 0.1,
        }
        tensors = {k: torch.as_tensor(v) for k, v in batch.items()}
        tensors = {k: (v.float() if v.is_floating_point() else v) for k, v in tensors.items()}
        out.append((tensors, torch.as_tensor(rng.uniform(0.2, 1.0, size=size), dtype=torch.float32)))
    return out


def relative_deviation(a: torch.Tensor, b: torch.Tensor) -> float:
    """‖a − b‖∞ / ‖a‖∞ (0 for two zero tensors)."""
    scale = float(a.abs().max())
    return float((a - b).abs().max()) / scale if scale > 0 else float((a - b).abs().max())


@needs_compiler
def test_compiled_update_agrees_with_the_eager_update_over_30_steps(tmp_path: Path) -> None:
    eager = new_trainer(load_config(TOY, EAGER), tmp_path / "eager", 4, QUIET)
    compiled = new_trainer(load_config(TOY, COMPILED), tmp_path / "compiled", 4, QUIET)
    assert eager.update.compiled is None and compiled.update.compiled is not None
    for a, b in zip(eager.state.critic.parameters(), compiled.state.critic.parameters(), strict=True):
        assert torch.equal(a, b)  # the same seed: the same starting point
    for step, (batch, weights) in enumerate(random_batches(eager, 30, seed=8)):
        stats_e, td_e = eager.update(batch, weights)
        stats_c, td_c = compiled.update(batch, weights)
        for name in ("value_loss", "gradient_loss", "actor_loss"):
            e, c = getattr(stats_e, name), getattr(stats_c, name)
            assert c == pytest.approx(e, rel=1e-5, abs=1e-7), (step, name)
        assert relative_deviation(td_e, td_c) < 1e-5, step
    for name in ("actor", "critic", "target_critic"):
        state_e = getattr(eager.state, name).state_dict()
        state_c = getattr(compiled.state, name).state_dict()
        for key in state_e:
            assert relative_deviation(state_e[key], state_c[key]) < 1e-5, (name, key)
    for name in ("actor_optimizer", "critic_optimizer"):
        opt_e, opt_c = getattr(eager.state, name), getattr(compiled.state, name)
        for p_e, p_c in zip(opt_e.param_groups[0]["params"], opt_c.param_groups[0]["params"], strict=True):
            s_e, s_c = opt_e.state[p_e], opt_c.state[p_c]
            assert float(s_e["step"]) == float(s_c["step"]) == 30.0
            for key in ("exp_avg", "exp_avg_sq"):
                assert relative_deviation(s_e[key], s_c[key]) < 1e-5, (name, key)


@needs_compiler
def test_a_cosine_schedule_runs_on_one_compiled_graph_and_agrees_with_eager(tmp_path: Path) -> None:
    eager = new_trainer(load_config(TOY, [*EAGER, *COSINE]), tmp_path / "eager", 4, QUIET)
    compiled = new_trainer(load_config(TOY, [*COMPILED, *COSINE]), tmp_path / "compiled", 4, QUIET)
    graphs_before = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    with torch._dynamo.config.patch(error_on_recompile=True):  # a recompilation raises
        for step, (batch, weights) in enumerate(random_batches(eager, 30, seed=8)):
            expected_lr = 5e-4 * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * step / 30)))
            for trainer in (eager, compiled):
                trainer.state.counters.updates = step  # what run_updates counts before this update
                schedule_learning_rates(trainer.state, trainer.settings)
                assert trainer.state.critic_optimizer.param_groups[0]["lr"] == pytest.approx(
                    expected_lr, rel=1e-12
                )
            stats_e, td_e = eager.update(batch, weights)
            stats_c, td_c = compiled.update(batch, weights)
            for name in ("value_loss", "gradient_loss", "actor_loss"):
                assert getattr(stats_c, name) == pytest.approx(getattr(stats_e, name), rel=1e-5, abs=1e-7)
            assert relative_deviation(td_e, td_c) < 1e-5, step
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] - graphs_before == 1
    assert compiled.update.compiled is not None  # no fallback to the eager update on the way
    for name in ("actor", "critic", "target_critic"):
        state_e, state_c = getattr(eager.state, name).state_dict(), getattr(compiled.state, name).state_dict()
        for key in state_e:
            assert relative_deviation(state_e[key], state_c[key]) < 1e-5, (name, key)


def weights_of(path: Path) -> dict[str, torch.Tensor]:
    checkpoint = load_checkpoint(path)
    out = {}
    for name in ("actor", "critic", "target_critic"):
        for key, value in getattr(checkpoint, name).state_dict().items():
            out[f"{name}.{key}"] = value
    for name, state in (
        ("actor", checkpoint.actor_optimizer_state),
        ("critic", checkpoint.critic_optimizer_state),
    ):
        for index, entry in state["state"].items():
            for key, value in entry.items():
                out[f"{name}_optimizer.{index}.{key}"] = torch.as_tensor(value)
    return out


@needs_compiler
@pytest.mark.parametrize("schedule", [[], ["training.lr_schedule=cosine"]], ids=["constant", "cosine"])
def test_compiled_run_resumes_bit_identically(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, schedule: list[str]
) -> None:
    straight, split, killed = tmp_path / "straight", tmp_path / "split", tmp_path / "killed"
    reporter, printed = recording_reporter()
    options = [*COMPILED, *schedule]
    start_training(TOY, straight, seed=6, overrides=options, reporter=reporter)
    lines = printed.getvalue()
    assert "training.compile: true, the network update is compiled" in lines
    assert "compiling the network update" in lines and "network update compiled in" in lines
    # A second run stopped after iteration 1 and resumed; its directory as it was right after the
    # periodic checkpoint at update 30 (inside iteration 2) is kept, as a kill there would leave it.
    real_save = loop_module.TrainingLoop.save

    def save_and_snapshot(self: TrainingLoop) -> Path:
        path = real_save(self)
        if self.state.counters.updates == 30 and not killed.exists():
            shutil.copytree(self.run.path, killed)
        return path

    monkeypatch.setattr(loop_module.TrainingLoop, "save", save_and_snapshot)
    first = start_training(TOY, split, seed=6, overrides=options, iterations=1, reporter=QUIET)
    assert first.updates == 15
    assert start_training(None, resume=split, reporter=QUIET).updates == 40
    assert start_training(None, resume=killed, reporter=QUIET).updates == 40
    expected = weights_of(straight / "checkpoints/0000040.h5")
    assert any("optimizer" in key for key in expected)
    for run in (split, killed):
        resumed = weights_of(run / "checkpoints/0000040.h5")
        assert resumed.keys() == expected.keys()
        for key in expected:
            assert torch.equal(expected[key], resumed[key]), (run.name, key)
        buf_a, buf_b = ReplayBuffer.load(straight / "buffer.h5"), ReplayBuffer.load(run / "buffer.h5")
        for key in buf_a.data:
            assert np.array_equal(buf_a.data[key], buf_b.data[key]), key
        assert np.array_equal(buf_a.priorities, buf_b.priorities)
    records = [json.loads(line) for line in (straight / "metrics.jsonl").read_text().splitlines()]
    assert records[0]["seconds_compile"] > 0 and "seconds_compile" not in records[1]
    assert all(np.isfinite(r["critic_value_loss"]) for r in records)


def no_compiler(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(compiled_module, "find_cpp_compiler", lambda: (None, "no C++ compiler found (test)"))


def test_compile_true_without_a_compiler_is_bad_input(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    no_compiler(monkeypatch)
    run = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        [
            "train",
            str(TOY),
            "--run-dir",
            str(run),
            "--set",
            "training.compile=true",
            "--set",
            "executor.workers=1",
        ],
    )
    assert result.exit_code == 2, result.output
    assert "training.compile: true needs a working C++ compiler" in result.output
    assert "Traceback" not in result.output
    assert not run.exists()


def test_auto_without_a_compiler_or_on_cuda_runs_eager(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert compile_decision("false", torch.device("cpu")) == (False, "")
    assert compile_decision("auto", torch.device("cuda"))[0] is False
    no_compiler(monkeypatch)
    reporter, printed = recording_reporter()
    trainer = new_trainer(
        load_config(TOY, [*TINY_TOY, "training.compile=auto"]), tmp_path / "run", 0, reporter
    )
    assert trainer.update.compiled is None
    assert (
        "training.compile: auto, off: no C++ compiler found (test); the eager update runs"
        in printed.getvalue()
    )


def test_untranslatable_dynamics_keep_the_eager_update(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(compiled_module, "find_cpp_compiler", lambda: ("g++", "C++ compiler g++"))
    loaded = load_config(TOY, [*TINY_TOY, "training.compile=true"])
    passthrough = Passthrough(1)
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    dynamics = ca.Function("f", [x, u], [loaded.system.dynamics(x, passthrough(u))], ["x", "u"], ["x_next"])
    patched = dataclasses.replace(loaded, system=dataclasses.replace(loaded.system, dynamics=dynamics))
    reporter, printed = recording_reporter()
    trainer = new_trainer(patched, tmp_path / "run", 0, reporter)
    assert trainer.update.compiled is None
    assert "training.compile: the eager update runs" in printed.getvalue()
    assert "OP_CALL" in trainer.problem.untranslated["dynamics"]


def test_compile_accepts_yaml_booleans_and_auto(tmp_path: Path) -> None:
    for text, expected in (("true", "true"), ("false", "false"), ("auto", "auto"), ("True", "true")):
        assert load_config(TOY, [f"training.compile={text}"]).data["training"]["compile"] == expected
    result = CliRunner().invoke(
        app, ["train", str(TOY), "--run-dir", str(tmp_path / "r"), "--set", "training.compile=fast"]
    )
    assert result.exit_code == 2
    assert "training.compile" in result.output and "auto, true, false" in result.output


def test_a_failed_compilation_falls_back_to_the_eager_update(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(compiled_module, "find_cpp_compiler", lambda: ("g++", "C++ compiler g++"))
    reporter, printed = recording_reporter()
    trainer = new_trainer(load_config(TOY, COMPILED), tmp_path / "run", 2, reporter)
    reference = new_trainer(load_config(TOY, EAGER), tmp_path / "eager", 2, QUIET)

    def broken(*_args: object) -> None:
        raise RuntimeError("C++ compile error\nmore detail")

    assert trainer.update.compiled is not None
    trainer.update.compiled._function = broken
    for batch, weights in random_batches(trainer, 3, seed=9):
        stats, td = trainer.update(batch, weights)
        expected, expected_td = reference.update(batch, weights)
        assert stats == expected and torch.equal(td, expected_td)
    assert trainer.update.compiled is None
    lines = [line for line in printed.getvalue().splitlines() if "compilation failed" in line]
    assert lines == [
        "training.compile: compilation failed (RuntimeError: C++ compile error); the eager update runs"
    ]
