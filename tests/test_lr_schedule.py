"""training.lr_schedule: the cosine learning rates against the closed form, at the factor and in the
optimizers of a run; constant leaves everything as before; the keys' hash and their bad values."""

from __future__ import annotations

import copy
import io
import itertools
import json
import math
from pathlib import Path

import pytest
import torch
from rich.console import Console
from tiny_runs import TINY_TOY
from train_rejections import assert_resume_refuses, assert_train_refuses

from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.learning.checkpoint import list_checkpoints, load_checkpoint
from cacto_cli.learning.lr_schedule import lr_factor
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import run_config_hash

TOY = "plugins/single_integrator_1d.yaml"
QUIET = Reporter(quiet=True)
LR_CRITIC, LR_ACTOR = 5e-4, 1e-3  # the defaults, which TINY_TOY keeps


@pytest.mark.parametrize("final", [0.0, 0.1])
def test_cosine_factor_at_known_points(final: float) -> None:
    n_max = 400
    expected = {
        0: 1.0,
        100: final + (1 - final) * (2 + math.sqrt(2)) / 4,  # ½(1 + cos π/4)
        200: final + (1 - final) / 2,
        300: final + (1 - final) * (2 - math.sqrt(2)) / 4,
        400: final,
        1000: final,  # the last iteration may pass max_updates: the rate stays at the end value
    }
    for updates, value in expected.items():
        assert lr_factor("cosine", updates, n_max, final) == pytest.approx(value, abs=1e-15), updates
        assert lr_factor("constant", updates, n_max, final) == 1.0
    values = [lr_factor("cosine", n, n_max, final) for n in range(n_max + 1)]
    assert all(a > b for a, b in itertools.pairwise(values))  # strictly decreasing to N


def stored_learning_rates(path: Path) -> tuple[float, float]:
    checkpoint = load_checkpoint(path)
    return (
        checkpoint.critic_optimizer_state["param_groups"][0]["lr"],
        checkpoint.actor_optimizer_state["param_groups"][0]["lr"],
    )


@pytest.mark.parametrize("final", [0.0, 0.1])
def test_a_cosine_run_holds_the_closed_form_rates_at_each_checkpoint(tmp_path: Path, final: float) -> None:
    run = tmp_path / "run"
    options = [*TINY_TOY, "training.lr_schedule=cosine", f"training.lr_final={final}"]
    text = io.StringIO()
    reporter = Reporter(console=Console(file=text, width=300, force_terminal=False))
    start_training(Path(TOY), run, seed=3, overrides=options, reporter=reporter)
    n_max = 40
    checkpoints = list_checkpoints(run)
    assert [n for n, _ in checkpoints] == [10, 15, 20, 30, 40]
    for updates, path in checkpoints:
        # What the next update uses: lr0·(f + (1 − f)·½(1 + cos(π n / N))), written out here.
        factor = final + (1 - final) * 0.5 * (1 + math.cos(math.pi * updates / n_max))
        critic, actor = stored_learning_rates(path)
        assert critic == pytest.approx(LR_CRITIC * factor, rel=1e-12, abs=1e-18), updates
        assert actor == pytest.approx(LR_ACTOR * factor, rel=1e-12, abs=1e-18), updates
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    halfway = 0.5 * (1 + math.cos(math.pi * 15 / n_max))
    assert rows[0]["lr_critic"] == pytest.approx(LR_CRITIC * (final + (1 - final) * halfway), rel=1e-12)
    assert rows[1]["lr_actor"] == pytest.approx(LR_ACTOR * final, rel=1e-12, abs=1e-18)
    printed = [line for line in text.getvalue().splitlines() if line.startswith("iteration=")]
    assert len(printed) == 2
    assert f"lr_critic={rows[0]['lr_critic']:.3g}" in printed[0]
    assert f"lr_actor={rows[1]['lr_actor']:.3g}" in printed[1]


def weights(path: Path) -> dict[str, torch.Tensor]:
    checkpoint = load_checkpoint(path)
    return {
        f"{name}.{key}": value
        for name in ("actor", "critic", "target_critic")
        for key, value in getattr(checkpoint, name).state_dict().items()
    }


def test_constant_schedule_keeps_the_rates_and_a_flat_cosine_trains_the_same(tmp_path: Path) -> None:
    constant, flat, cosine = tmp_path / "constant", tmp_path / "flat", tmp_path / "cosine"
    start_training(Path(TOY), constant, seed=2, overrides=TINY_TOY, reporter=QUIET)
    # lr_final 1: the cosine schedule sets every rate to exactly lr0, so the run is the same run.
    flat_options = [*TINY_TOY, "training.lr_schedule=cosine", "training.lr_final=1"]
    start_training(Path(TOY), flat, seed=2, overrides=flat_options, reporter=QUIET)
    start_training(
        Path(TOY), cosine, seed=2, overrides=[*TINY_TOY, "training.lr_schedule=cosine"], reporter=QUIET
    )
    for updates, path in list_checkpoints(constant):
        assert stored_learning_rates(path) == (LR_CRITIC, LR_ACTOR), updates
    rows = [json.loads(line) for line in (constant / "metrics.jsonl").read_text().splitlines()]
    assert not any(key.startswith("lr_") for row in rows for key in row)
    reference = weights(constant / "checkpoints/0000040.h5")
    same = weights(flat / "checkpoints/0000040.h5")
    lowered = weights(cosine / "checkpoints/0000040.h5")
    assert all(torch.equal(reference[key], same[key]) for key in reference)
    assert not all(torch.equal(reference[key], lowered[key]) for key in reference)


def test_the_keys_at_their_defaults_leave_the_configuration_hash_as_before() -> None:
    resolved = load_config(TOY).data
    before = copy.deepcopy(resolved)
    for key in ("lr_schedule", "lr_final"):
        del before["training"][key]  # the configuration as the code before the setting stored it
    assert run_config_hash(resolved) == run_config_hash(before)
    for key, value in (("lr_schedule", "cosine"), ("lr_final", 0.0)):
        changed = copy.deepcopy(resolved)
        changed["training"][key] = value
        assert run_config_hash(changed) != run_config_hash(resolved), key


@pytest.mark.parametrize(
    ("option", "expected"),
    [
        (
            "training.lr_schedule=linear",
            "training.lr_schedule: must be one of constant, cosine, got 'linear'",
        ),
        ("training.lr_final=1.5", "training.lr_final: must be in [0, 1], got 1.5"),
        ("training.lr_final=-0.1", "training.lr_final: must be in [0, 1], got -0.1"),
        ("training.lr_final=low", "training.lr_final: expected a number"),
    ],
)
def test_bad_values_are_one_line_and_exit_2(tmp_path: Path, option: str, expected: str) -> None:
    assert_train_refuses(tmp_path, TOY, option, expected)


def test_changing_the_schedule_on_resume_is_refused(tmp_path: Path) -> None:
    assert_resume_refuses(tmp_path, TOY, "training.lr_schedule=cosine")
