"""The naive warm start as a challenger (training.compare_naive): which problems are solved again, that
the lower-cost solution is the one kept, that a run with it is deterministic and resumes exactly, and
that it can only lower a phase's TO costs against the same run without it."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from tiny_runs import SMALL_NETS, TINY_TOY
from train_rejections import assert_resume_refuses, assert_train_refuses

from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.learning.loop import TrainingLoop
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import RunDir, run_config_hash
from cacto_cli.storage import config_hash
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.runner import OCPTask, PhaseStats, TOPool

TOY = "plugins/single_integrator_1d.yaml"
DI = "plugins/double_integrator.yaml"
QUIET = Reporter(quiet=True)


class ScriptedPool:
    """An executor whose results are real toy solves with scripted costs and outcomes, one script per
    call: (total cost, success, fallback) per task, in order. Records the tasks of every call."""

    def __init__(self, template: SolveResult, scripts: list[list[tuple[float, bool, bool]]]) -> None:
        self.template = template
        self.scripts = scripts
        self.calls: list[list[OCPTask]] = []
        self.last_phase = PhaseStats()

    def solve_all(self, tasks: Any, **_: Any) -> list[SolveResult]:
        tasks = list(tasks)
        script = self.scripts[len(self.calls)]
        assert len(script) == len(tasks)
        self.calls.append(tasks)
        self.last_phase = PhaseStats(problems=len(tasks), timeouts=1)
        return [
            dataclasses.replace(self.template, total_cost=cost, success=ok, fallback=fb)
            for cost, ok, fb in script
        ]


def toy_trainer(tmp_path: Path, overrides: list[str]) -> TrainingLoop:
    loaded = load_config(TOY, [*TINY_TOY, "training.e_update=4", "training.seed=3", *overrides])
    return TrainingLoop(RunDir.create(tmp_path / "run", loaded.settings, loaded), QUIET)


def toy_solve(trainer: TrainingLoop) -> SolveResult:
    """One real solve of the toy problem (the arrays the scripted results carry)."""
    system = trainer.loaded.system
    with TOPool(trainer.loaded.problem_spec, 1, progress="off") as pool:
        (result,) = pool.solve_all([OCPTask(np.full(system.n, 0.5), system.horizon)])
    assert result.success and result.value_gradient is not None
    return result


def phase(trainer: TrainingLoop, pool: ScriptedPool, iteration: int = 1) -> dict[str, Any]:
    trainer.state.counters.iteration = iteration
    return trainer.run_to_phase(pool)  # type: ignore[arg-type]


def test_the_lower_cost_solution_is_kept_and_a_failed_one_is_replaced(tmp_path: Path) -> None:
    trainer = toy_trainer(tmp_path, ["training.compare_naive=1.0", "training.full_horizon_fraction=1.0"])
    template = toy_solve(trainer)
    first = [(5.0, True, False), (1.0, True, False), (math.nan, False, False), (3.0, True, True)]
    naive = [(2.0, True, False), (4.0, True, False), (7.0, True, False)]  # task 3 fell back already
    pool = ScriptedPool(template, [first, naive])
    row = phase(trainer, pool)

    policy_tasks, naive_tasks = pool.calls
    assert all(task.has_warm_start for task in policy_tasks)
    assert [t.x_init.tolist() for t in naive_tasks] == [t.x_init.tolist() for t in policy_tasks[:3]]
    assert not any(task.has_warm_start for task in naive_tasks)
    assert [t.horizon for t in naive_tasks] == [t.horizon for t in policy_tasks[:3]]
    assert (row["naive_challenged"], row["naive_better"]) == (3, 2)  # task 0 (gain 3) and task 2
    assert row["naive_mean_gain"] == pytest.approx(3.0)
    # Stored: 2 (naive), 1 (policy), 7 (naive, the policy's failed), 3 (policy's fallback).
    assert row["mean_to_cost"] == pytest.approx(np.mean([2.0, 1.0, 7.0, 3.0]))
    assert row["to_failures_iteration"] == 0
    assert trainer.state.buffer.size == 4 * (template.horizon + 1)
    assert trainer.state.counters.to_episodes == 4  # problems, not solves
    assert trainer.state.counters.to_timeouts == 2  # both calls' timeouts count


@pytest.mark.parametrize(("share", "expected"), [(0.5, [1, 3, 5, 7]), (0.25, [3, 7]), (0.3, [3, 6])])
def test_a_share_challenges_problems_spread_over_the_phase(
    tmp_path: Path, share: float, expected: list[int]
) -> None:
    trainer = toy_trainer(tmp_path, [f"training.compare_naive={share}", "training.e_update=8"])
    template = toy_solve(trainer)
    first = [(1.0, True, False)] * 8
    pool = ScriptedPool(template, [first, [(0.5, True, False)] * len(expected)])
    row = phase(trainer, pool)
    policy_tasks, naive_tasks = pool.calls
    assert [t.x_init.tolist() for t in naive_tasks] == [policy_tasks[i].x_init.tolist() for i in expected]
    assert row["naive_better"] == len(expected)


def test_the_first_phase_and_the_default_solve_each_problem_once(tmp_path: Path) -> None:
    on = toy_trainer(tmp_path / "on", ["training.compare_naive=1.0"])
    template = toy_solve(on)
    pool = ScriptedPool(template, [[(1.0, True, False)] * 4])
    assert "naive_challenged" not in phase(on, pool, iteration=0)  # naive warm starts already
    off = toy_trainer(tmp_path / "off", [])
    pool = ScriptedPool(template, [[(1.0, True, False)] * 4])
    assert "naive_challenged" not in phase(off, pool) and len(pool.calls) == 1


# The double integrator, whose obstacles give policy-warm-started TO other minima than the naive one.
TINY_DI = [
    *SMALL_NETS,
    "training.e_update=8",
    "training.full_horizon_fraction=1.0",
    "training.updates_per_iteration=[30]",
    "training.max_updates=60",
    "training.batch_size=32",
    "training.checkpoint_every=30",
]


def test_it_only_lowers_the_phase_costs_of_the_same_run_without_it(tmp_path: Path) -> None:
    rows = {}
    for name, extra in (("off", ["training.compare_naive=0"]), ("on", ["training.compare_naive=1.0"])):
        run = tmp_path / name
        start_training(Path(DI), run, seed=2, overrides=[*TINY_DI, *extra], reporter=QUIET)
        rows[name] = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    off, on = rows["off"], rows["on"]
    assert off[0]["mean_to_cost"] == on[0]["mean_to_cost"]  # the first phase: the same naive solves
    assert off[0]["critic_value_loss"] == on[0]["critic_value_loss"]  # so the same networks after it
    # The second phase solves the same problems from the same policy's warm starts; the challenger
    # keeps, per problem, the lower of that cost and the naive one.
    assert on[1]["naive_challenged"] == 8 and 0 < on[1]["naive_better"] <= 8
    assert on[1]["mean_to_cost"] < off[1]["mean_to_cost"]
    gain = on[1]["naive_better"] * on[1]["naive_mean_gain"] / 8
    assert off[1]["mean_to_cost"] - on[1]["mean_to_cost"] == pytest.approx(gain, rel=1e-9)


def _state(run: Path) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray]]:
    checkpoint = load_checkpoint(run / "checkpoints" / "0000040.h5")
    weights = {
        f"{name}.{key}": value
        for name in ("actor", "critic", "target_critic")
        for key, value in getattr(checkpoint, name).state_dict().items()
    }
    return weights, ReplayBuffer.load(run / "buffer.h5").data


def test_a_run_with_it_is_deterministic_and_resumes_exactly(tmp_path: Path) -> None:
    options = [*TINY_TOY, "training.compare_naive=1.0", "training.buffer_size=1000"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    start_training(Path(TOY), straight, seed=4, overrides=options, reporter=QUIET)
    first = start_training(Path(TOY), split, seed=4, overrides=options, iterations=1, reporter=QUIET)
    assert not first.finished
    assert start_training(None, resume=split, reporter=QUIET).finished
    (weights, data), (other_weights, other_data) = _state(straight), _state(split)
    for key in weights:
        assert torch.equal(weights[key], other_weights[key]), key
    for key in data:
        assert np.array_equal(data[key], other_data[key]), key
    rows = [json.loads(line) for line in (straight / "metrics.jsonl").read_text().splitlines()]
    assert "naive_challenged" not in rows[0] and rows[1]["naive_challenged"] == 6


def test_at_its_default_the_configuration_hash_is_as_before() -> None:
    resolved = load_config(TOY).data
    before = copy.deepcopy(resolved)
    del before["training"]["compare_naive"]
    assert run_config_hash(resolved) == run_config_hash(before)
    assert run_config_hash(resolved) != config_hash(resolved)
    changed = copy.deepcopy(resolved)
    changed["training"]["compare_naive"] = 0.5
    assert run_config_hash(changed) != run_config_hash(resolved)


@pytest.mark.parametrize(
    ("option", "expected"),
    [
        ("training.compare_naive=1.5", "training.compare_naive: must be in [0, 1], got 1.5"),
        ("training.compare_naive=all", "training.compare_naive: expected a number"),
    ],
)
def test_bad_values_are_one_line_and_exit_2(tmp_path: Path, option: str, expected: str) -> None:
    assert_train_refuses(tmp_path, TOY, option, expected)


def test_changing_it_on_resume_is_refused(tmp_path: Path) -> None:
    assert_resume_refuses(tmp_path, TOY, "training.compare_naive=1")
