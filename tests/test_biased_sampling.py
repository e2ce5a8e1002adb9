"""Biased initial-state sampling (training.biased_sampling): off draws exactly what the code drew
before it, on draws inside the box, concentrates where the score is high, and resumes exactly."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import pytest
import torch
from tiny_runs import TINY_TOY
from train_rejections import assert_resume_refuses, assert_train_refuses

from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.learning.biased_sampling import (
    choose_by_score,
    critic_values,
    disagreement_scores,
    draw_biased_states,
    usable_scores,
    value_gradient_scores,
)
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.learning.loop import TrainingLoop
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.replay_buffer import ReplayBuffer
from cacto_cli.learning.reporting import Reporter
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir, run_config_hash
from cacto_cli.storage import config_hash
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.runner import PhaseStats

TOY = "plugins/single_integrator_1d.yaml"
QUIET = Reporter(quiet=True)


class RecordingPool:
    """An executor that records a phase's tasks and reports every solve as failed (no TO runs)."""

    def __init__(self) -> None:
        self.tasks: list[Any] = []
        self.last_phase = PhaseStats()

    def solve_all(self, tasks: Any, **_: Any) -> list[SolveResult]:
        self.tasks = list(tasks)
        self.last_phase = PhaseStats(problems=len(tasks))
        empty = np.zeros(0)
        return [
            SolveResult(t.x_init, t.horizon, empty, empty, empty, math.nan, False, "stub", 0, 0.0)
            for t in tasks
        ]


def toy_trainer(tmp_path: Path, overrides: list[str], seed: int = 7) -> TrainingLoop:
    loaded = load_config(TOY, [*TINY_TOY, "training.e_update=40", f"training.seed={seed}", *overrides])
    return TrainingLoop(RunDir.create(tmp_path / "run", loaded.settings, loaded), QUIET)


def uniform_phase_draws(rng: np.random.Generator, trainer: TrainingLoop) -> tuple[np.ndarray, np.ndarray]:
    """What a TO phase drew before biased sampling existed, written out draw by draw."""
    system, count = trainer.loaded.system, trainer.settings.e_update
    x_init = rng.uniform(system.sampling_low, system.sampling_high, size=(count, system.n))
    t0_steps = rng.integers(1, system.horizon, size=count)
    t0_steps[rng.random(count) < trainer.settings.full_horizon_fraction] = 0
    return x_init, t0_steps


def phase_tasks(trainer: TrainingLoop, iteration: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    trainer.state.counters.iteration = iteration
    pool = RecordingPool()
    # Every stub solve fails into an empty buffer, which the phase check stops on; the draws are the
    # subject here, so the check stands aside.
    with mock.patch("cacto_cli.learning.loop.check_phase_stored"):
        row = trainer.run_to_phase(pool)  # type: ignore[arg-type]
    x_init = np.array([task.x_init for task in pool.tasks])
    t0_steps = np.array([task.t0_step for task in pool.tasks])
    return x_init, t0_steps, row


@pytest.mark.parametrize(
    ("overrides", "iteration"),
    [([], 0), ([], 3), (["training.biased_sampling=0.5"], 0)],
    ids=["default-first-phase", "default-later-phase", "on-but-first-phase"],
)
def test_off_draws_exactly_the_uniform_sequence(tmp_path: Path, overrides: list[str], iteration: int) -> None:
    trainer = toy_trainer(tmp_path, overrides)
    explicit = np.random.default_rng(7)
    expected_x, expected_t0 = uniform_phase_draws(explicit, trainer)
    x_init, t0_steps, row = phase_tasks(trainer, iteration)
    assert np.array_equal(x_init.reshape(expected_x.shape), expected_x)
    assert np.array_equal(t0_steps, expected_t0)
    # Not one extra random number: the generator stands where the explicit sequence left it.
    assert trainer.state.rng.bit_generator.state == explicit.bit_generator.state
    assert not any(key.startswith("biased") for key in row)


def test_on_keeps_start_steps_and_the_uniform_share_and_draws_the_rest_from_candidates(
    tmp_path: Path,
) -> None:
    trainer = toy_trainer(tmp_path, ["training.biased_sampling=0.25", "training.biased_candidates=3"])
    explicit = np.random.default_rng(7)
    expected_x, expected_t0 = uniform_phase_draws(explicit, trainer)
    system = trainer.loaded.system
    pool = explicit.uniform(system.sampling_low, system.sampling_high, size=(10, 3, system.n))
    x_init, t0_steps, row = phase_tasks(trainer, 1)
    assert np.array_equal(t0_steps, expected_t0)
    assert np.array_equal(x_init[10:], expected_x[10:])  # round(0.25 · 40) = 10 biased states first
    for i in range(10):
        assert any(np.array_equal(x_init[i], candidate) for candidate in pool[i]), i
    low, high = np.asarray(system.sampling_low), np.asarray(system.sampling_high)
    assert np.all((x_init >= low) & (x_init <= high))
    assert row["biased_states"] == 10 and row["biased_candidates"] == 30
    assert row["biased_score_chosen"] >= 0 and row["seconds_biased_sampling"] >= 0


def test_choose_by_score_draws_each_candidate_with_probability_proportional_to_its_score() -> None:
    weights = np.array([[1.0, 3.0, 0.0, 6.0], [0.0, 0.0, 0.0, 0.0]])
    # The inverse distribution function: boundaries of the cumulative shares 0.1, 0.4, 0.4, 1.0.
    uniforms = np.array([0.0, 0.0999, 0.1, 0.3999, 0.4, 0.9999])
    rows = np.repeat(weights[:1], len(uniforms), axis=0)
    assert choose_by_score(rows, uniforms).tolist() == [0, 0, 1, 1, 3, 3]
    draws = np.random.default_rng(0).random(40000)
    counts = np.bincount(choose_by_score(np.repeat(weights, 20000, axis=0), draws), minlength=4)
    first = np.bincount(choose_by_score(np.repeat(weights[:1], 40000, axis=0), draws), minlength=4)
    assert np.allclose(first / 40000, [0.1, 0.3, 0.0, 0.6], atol=0.01) and first[2] == 0
    assert counts.sum() == 40000
    zero_rows = choose_by_score(np.zeros((40000, 4)), draws)  # no information: uniform
    assert np.allclose(np.bincount(zero_rows, minlength=4) / 40000, 0.25, atol=0.01)


def test_unusable_scores_become_the_largest_finite_one() -> None:
    assert usable_scores(np.array([1.0, np.nan, 4.0, np.inf, -2.0])).tolist() == [1.0, 4.0, 4.0, 4.0, 0.0]
    assert usable_scores(np.array([np.nan, np.nan])).tolist() == [1.0, 1.0]


def test_biased_share_concentrates_where_the_score_is_high() -> None:
    """Score 9 on x > 0 and 1 elsewhere, M = 4 candidates: a chosen state lies in x > 0 with
    probability Σ_K C(4, K)/16 · 9K / (9K + 4 − K) (K candidates there), about 0.80."""
    low, high = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    rng = np.random.default_rng(3)
    count, candidates = 8000, 4
    x_init = rng.uniform(low, high, size=(count, 2))
    t0_steps = rng.integers(0, 10, size=count)
    seen: list[np.ndarray] = []

    def score(states: np.ndarray, starts: np.ndarray) -> np.ndarray:
        seen.append(starts)
        return np.where(states[:, 0] > 0, 9.0, 1.0)

    draw = draw_biased_states(rng, x_init, t0_steps, low, high, 0.5, candidates, score)
    expected = sum(
        math.comb(candidates, k) / 2**candidates * 9 * k / (9 * k + candidates - k) for k in range(1, 5)
    )
    biased = draw.x_init[: count // 2]
    share = float(np.mean(biased[:, 0] > 0))
    sigma = math.sqrt(expected * (1 - expected) / (count // 2))
    assert abs(share - expected) < 4 * sigma, (share, expected)
    assert abs(float(np.mean(draw.x_init[count // 2 :, 0] > 0)) - 0.5) < 0.04  # the uniform share
    assert np.all((draw.x_init >= low) & (draw.x_init <= high))
    # Each candidate is scored at the start step of the episode it may replace.
    assert np.array_equal(seen[0], np.repeat(t0_steps[: count // 2], candidates))
    assert draw.score_chosen == pytest.approx(9 * share + (1 - share), rel=1e-12)
    assert draw.score_candidates == pytest.approx(5.0, abs=0.1)
    # The same generator state gives the same states.
    rng_a, rng_b = np.random.default_rng(11), np.random.default_rng(11)
    a = draw_biased_states(rng_a, x_init, t0_steps, low, high, 0.5, candidates, score)
    b = draw_biased_states(rng_b, x_init, t0_steps, low, high, 0.5, candidates, score)
    assert np.array_equal(a.x_init, b.x_init)


def crafted_networks(problem: OptimalControlProblem, control: float, value: float) -> tuple[Actor, Critic]:
    """An actor that always outputs ``control`` and a critic that is ``value`` everywhere."""
    system = problem.system
    horizon_time = system.horizon * system.dt
    actor = Actor(system.n, system.m, system.state_scale, horizon_time, hidden=(8, 8))
    critic = Critic(system.n, system.state_scale, horizon_time, hidden=(8, 8))
    with torch.no_grad():
        actor.output.weight.zero_()
        actor.output.bias.fill_(control)
        critic.output.weight.zero_()
        critic.output.bias.fill_(value)
    return actor, critic


def test_disagreement_is_critic_against_the_actors_rollout_cost() -> None:
    loaded = load_config(TOY, ["task.horizon=20"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    actor, critic = crafted_networks(problem, control=0.3, value=-2.0)
    states = np.array([[-4.0], [-1.5], [0.5], [3.0]])
    starts = np.array([0, 5, 19, 12])
    scores = disagreement_scores(actor, critic, problem, 20)(states, starts)
    for i, (x0, t0) in enumerate(zip(states, starts, strict=True)):
        x, total = x0.copy(), 0.0  # one CasADi call per step: the constant control 0.3
        for _ in range(20 - t0):
            total += float(problem.running_cost(x, [0.3]))
            x = np.asarray(problem.dynamics(x, [0.3])).reshape(-1)
        total += float(problem.terminal_cost(x))
        assert scores[i] == pytest.approx(abs(-2.0 - total), rel=1e-5), i


def test_value_gradient_score_is_the_scaled_slope_of_the_critic() -> None:
    loaded = load_config("plugins/quickstart.yaml", ["networks.critic_hidden=[16, 16]"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    torch.manual_seed(0)
    system = problem.system
    critic = Critic(system.n, system.state_scale, system.horizon * system.dt, hidden=(16, 16)).double()
    states = np.random.default_rng(1).uniform(system.sampling_low, system.sampling_high, size=(5, system.n))
    starts = np.array([0, 3, 10, 30, 59])
    scores = value_gradient_scores(critic, problem)(states, starts)
    step = 1e-4
    scale = np.asarray(system.state_scale)
    for i in range(5):
        slope = np.zeros(system.n)
        for j in range(system.n):
            up, down = states[i : i + 1].copy(), states[i : i + 1].copy()
            up[0, j] += step
            down[0, j] -= step
            t = np.array([starts[i] * system.dt])
            slope[j] = (critic_values(critic, up, t) - critic_values(critic, down, t))[0] / (2 * step)
        assert scores[i] == pytest.approx(np.linalg.norm(slope * scale), rel=1e-3), i


def run_options(extra: list[str]) -> list[str]:
    return [*TINY_TOY, "training.biased_sampling=0.5", "training.buffer_size=1000", *extra]


def _state(run: Path) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray], list[dict[str, Any]]]:
    checkpoint = load_checkpoint(run / "checkpoints" / "0000040.h5")
    weights = {
        f"{name}.{key}": value
        for name in ("actor", "critic", "target_critic")
        for key, value in getattr(checkpoint, name).state_dict().items()
    }
    buffer = ReplayBuffer.load(run / "buffer.h5")
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return weights, buffer.data, rows


@pytest.mark.parametrize("score", ["disagreement", "value_gradient"])
def test_a_biased_run_is_deterministic_and_resumes_exactly(tmp_path: Path, score: str) -> None:
    options = run_options([f"training.biased_score={score}"])
    straight, again, split = tmp_path / "straight", tmp_path / "again", tmp_path / "split"
    start_training(Path(TOY), straight, seed=4, overrides=options, reporter=QUIET)
    start_training(Path(TOY), again, seed=4, overrides=options, reporter=QUIET)
    first = start_training(Path(TOY), split, seed=4, overrides=options, iterations=1, reporter=QUIET)
    assert not first.finished
    assert start_training(None, resume=split, reporter=QUIET).finished
    weights, data, rows = _state(straight)
    for other in (again, split):
        other_weights, other_data, other_rows = _state(other)
        for key in weights:
            assert torch.equal(weights[key], other_weights[key]), (other.name, key)
        for key in data:
            assert np.array_equal(data[key], other_data[key]), (other.name, key)
        for row, other_row in zip(rows, other_rows, strict=True):
            assert row.get("biased_score_chosen") == other_row.get("biased_score_chosen")
    assert "biased_states" not in rows[0]  # the first phase has no trained networks to score with
    assert rows[1]["biased_states"] == 3 and rows[1]["biased_candidates"] == 12


def test_a_biased_run_stores_other_states_than_the_uniform_one(tmp_path: Path) -> None:
    uniform, biased = tmp_path / "uniform", tmp_path / "biased"
    start_training(
        Path(TOY), uniform, seed=4, overrides=[*TINY_TOY, "training.buffer_size=1000"], reporter=QUIET
    )
    start_training(Path(TOY), biased, seed=4, overrides=run_options([]), reporter=QUIET)
    a, b = ReplayBuffer.load(uniform / "buffer.h5"), ReplayBuffer.load(biased / "buffer.h5")
    first_phase = int(json.loads((uniform / "metrics.jsonl").read_text().splitlines()[0])["buffer_size"])
    assert np.array_equal(a.data["state"][:first_phase], b.data["state"][:first_phase])
    assert not np.array_equal(a.data["state"][: a.size], b.data["state"][: b.size])


def test_new_keys_at_their_defaults_leave_the_configuration_hash_as_before() -> None:
    resolved = load_config(TOY).data
    before = copy.deepcopy(resolved)
    for key in ("biased_sampling", "biased_candidates", "biased_score"):
        del before["training"][key]  # the configuration as the code before the setting stored it
    assert run_config_hash(resolved) == run_config_hash(before)
    assert run_config_hash(resolved) != config_hash(resolved)  # they are left out, not hashed
    for key, value in (
        ("biased_sampling", 0.5),
        ("biased_candidates", 8),
        ("biased_score", "value_gradient"),
    ):
        changed = copy.deepcopy(resolved)
        changed["training"][key] = value
        assert run_config_hash(changed) != run_config_hash(resolved), key


@pytest.mark.parametrize(
    ("option", "expected"),
    [
        ("training.biased_sampling=1.5", "training.biased_sampling: must be in [0, 1], got 1.5"),
        ("training.biased_sampling=-0.1", "training.biased_sampling: must be in [0, 1], got -0.1"),
        ("training.biased_sampling=half", "training.biased_sampling: expected a number"),
        ("training.biased_candidates=1", "training.biased_candidates: must be in 2..1024, got 1"),
        ("training.biased_candidates=2.5", "training.biased_candidates: expected an integer"),
        ("training.biased_score=td", "training.biased_score: must be one of disagreement, value_gradient"),
    ],
)
def test_bad_values_are_one_line_and_exit_2(tmp_path: Path, option: str, expected: str) -> None:
    assert_train_refuses(tmp_path, TOY, option, expected)


def test_changing_it_on_resume_is_refused(tmp_path: Path) -> None:
    assert_resume_refuses(tmp_path, TOY, "training.biased_sampling=0.5")
