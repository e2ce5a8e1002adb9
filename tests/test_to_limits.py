"""`to.max_iter: auto` and `to.max_seconds: auto`: limits measured by training's first TO phase.

The expected limits are computed here from the results the executor returned (iterations and
seconds of every solve), by the rule as docs/robust-to.md states it, and compared with what the run
wrote (metrics rows, checkpoints) and with the limits the executor of each phase ran with.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from tiny_runs import TINY_TOY
from train_rejections import assert_train_refuses

from cacto_cli.commands.train import start_training
from cacto_cli.evaluation.cache import cache_key
from cacto_cli.evaluation.grid import GridSpec
from cacto_cli.learning.checkpoint import latest_checkpoint, read_to_limits
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.to_limits import MeasuredLimits, observe
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import SCHEMA, TOSettings
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.executor_base import Executor

TOY = Path("plugins/single_integrator_1d.yaml")
QUIET = Reporter(quiet=True)
# Three iterations of 10 updates, 6 problems each.
THREE = [
    *TINY_TOY,
    "training.updates_per_iteration=[10]",
    "training.max_updates=30",
    "training.tracking=none",
]
AUTO = ["to.max_iter=auto", "to.max_seconds=auto"]

Calls = list[tuple[TOSettings, list[SolveResult]]]


@pytest.fixture
def calls(monkeypatch: pytest.MonkeyPatch) -> Calls:
    """Every phase's TO settings (as its executor has them) and the results it returned."""
    recorded: Calls = []
    original = Executor.solve_all

    def spy(self: Executor[Any], tasks: Any, *args: Any, **kwargs: Any) -> list[SolveResult]:
        results = original(self, tasks, *args, **kwargs)
        recorded.append((self.spec.to, list(results)))
        return results

    monkeypatch.setattr(Executor, "solve_all", spy)
    return recorded


def rows(run: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def measured_limits(results: list[SolveResult]) -> tuple[int, float, int]:
    """max_iter and max_seconds after a measuring phase, and the later tight max_iter."""
    ok = [r for r in results if r.success and not r.fallback]
    iterations = np.array([r.iterations for r in ok], dtype=float)
    seconds = np.array([r.wall_time + r.build_time for r in ok])
    max_iter = max(math.ceil(2 * np.percentile(iterations, 99)), 10)
    tight = max(math.ceil(2 * np.percentile(iterations, 50)), 10)
    return max_iter, max(4 * float(np.percentile(seconds, 99)), 2.0), tight


def test_auto_limits_are_measured_in_the_first_phase_then_tightened(tmp_path: Path, calls: Calls) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=3, overrides=[*THREE, *AUTO], reporter=QUIET)
    assert len(calls) == 3
    first, second, third = (to for to, _ in calls)
    assert (first.max_iter, first.max_seconds) == (3000, 600.0)  # generous while measuring
    max_iter, max_seconds, tight = measured_limits(calls[0][1])
    assert (second.max_iter, second.max_seconds) == (max_iter, pytest.approx(max_seconds, rel=1e-12))
    # The tight limit once 99 % of a p99 phase's solves fit in it (a failed one counts as past it).
    fits = [r.iterations if r.success and not r.fallback else max_iter + 1 for r in calls[1][1]]
    expected_third = tight if np.percentile(fits, 99) <= tight else max_iter
    assert third.max_iter == expected_third and third.max_seconds == second.max_seconds
    written = rows(run)
    assert [(r["to_max_iter"], r["to_max_seconds"]) for r in written] == [
        (to.max_iter, to.max_seconds) for to in (first, second, third)
    ]
    stored = read_to_limits(latest_checkpoint(run))  # type: ignore[arg-type]
    assert stored["measured_phase"] == 1 and stored["measured_solves"] == sum(r.success for r in calls[0][1])
    assert stored["max_seconds"] == second.max_seconds
    # The run keeps `auto`; its evaluations solve with the limits measured last.
    opened = RunDir.open(run)
    assert (opened.settings.to.max_iter, opened.settings.to.max_seconds) == ("auto", "auto")
    to = opened.loaded.problem_spec.to
    assert (to.max_iter, to.max_seconds) == (stored["max_iter"], stored["max_seconds"])
    key = cache_key(opened.loaded, GridSpec("line"), "naive")  # grid-eval's results are keyed by them
    assert (key["to"]["max_iter"], key["to"]["max_seconds"]) == (stored["max_iter"], stored["max_seconds"])


def test_a_resumed_run_continues_with_the_stored_limits(tmp_path: Path, calls: Calls) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=3, overrides=[*THREE, *AUTO], iterations=1, reporter=QUIET)
    after_first = read_to_limits(latest_checkpoint(run))  # type: ignore[arg-type]
    assert after_first["stage"] == "p99" and after_first["measured_phase"] == 1
    calls.clear()
    assert start_training(None, resume=run, reporter=QUIET).finished
    resumed = calls[0][0]
    assert (resumed.max_iter, resumed.max_seconds) == (after_first["max_iter"], after_first["max_seconds"])
    final = read_to_limits(latest_checkpoint(run))  # type: ignore[arg-type]
    # Not measured again: the same measurement, from the same phase.
    for key in ("measured_phase", "measured_solves", "iterations_p99", "iterations_p50", "seconds_p99"):
        assert final[key] == after_first[key], key


def test_explicit_numbers_are_never_replaced(tmp_path: Path, calls: Calls) -> None:
    run = tmp_path / "run"
    explicit = [*THREE, "to.max_iter=77", "to.max_seconds=auto"]
    start_training(TOY, run, seed=3, overrides=explicit, reporter=QUIET)
    assert [to.max_iter for to, _ in calls] == [77, 77, 77]
    assert calls[0][0].max_seconds == 600.0 and calls[1][0].max_seconds == measured_limits(calls[0][1])[1]
    assert [r["to_max_iter"] for r in rows(run)] == [77, 77, 77]


def test_without_auto_nothing_changes(tmp_path: Path, calls: Calls) -> None:
    run = tmp_path / "run"
    start_training(TOY, run, seed=3, overrides=THREE, reporter=QUIET)
    stored = RunDir.open(run).settings.to
    assert all(to == stored for to, _ in calls)
    assert not any("to_max_iter" in r or "to_max_seconds" in r for r in rows(run))
    assert read_to_limits(latest_checkpoint(run)) == {}  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("option", "expected"),
    [
        ("to.max_iter=fast", "to.max_iter: expected an integer or auto, got 'fast'"),
        ("to.max_seconds=soon", "to.max_seconds: expected a number or auto, got 'soon'"),
        ("to.max_iter=0", "to.max_iter: must be > 0, got 0"),
        ("to.max_seconds=-1", "to.max_seconds: must be > 0, got -1"),
    ],
)
def test_bad_values_are_one_line_and_exit_2(tmp_path: Path, option: str, expected: str) -> None:
    assert_train_refuses(tmp_path, str(TOY), option, expected)


def test_auto_outside_training_is_the_generous_first_phase_limit() -> None:
    to = TOSettings(max_iter="auto", max_seconds="auto")
    assert to.auto_limits and (to.iteration_limit, to.seconds_limit) == (3000, 600.0)
    assert to.with_limits() == dataclasses.replace(to, max_iter=3000, max_seconds=600.0)
    assert to.with_limits(40, 3.5) == dataclasses.replace(to, max_iter=40, max_seconds=3.5)
    explicit = TOSettings(max_iter=12, max_seconds=7.0)
    assert explicit.with_limits(40, 3.5) == explicit
    assert "auto" in SCHEMA["to"]["max_iter"].allowed and "auto" in SCHEMA["to"]["max_seconds"].allowed


def _result(iterations: int, success: bool = True, fallback: bool = False) -> SolveResult:
    empty = np.zeros((0,))
    return SolveResult(empty, 1, empty, empty, empty, 0.0, success, "", iterations, 0.1, fallback=fallback)


def test_a_failed_first_attempt_keeps_the_limit_from_tightening() -> None:
    to = TOSettings(max_iter="auto")
    limits = observe(to, MeasuredLimits(), [_result(i) for i in (2, 4, 6, 8, 40)], phase=1)
    assert limits.stage == "p99" and limits.max_iter == math.ceil(2 * np.percentile([2, 4, 6, 8, 40], 99))
    fast = [_result(3)] * 98
    # 2 % of the first attempts failed: the 99th percentile is past any limit.
    naive, failed = _result(3, fallback=True), _result(2, success=False)
    assert observe(to, limits, [*fast, naive, naive], phase=2) == limits
    assert observe(to, limits, [*fast, failed, naive], phase=2) == limits
    tightened = observe(to, limits, [*fast, _result(5), naive], phase=2)
    assert tightened.stage == "p50" and tightened.max_iter == max(math.ceil(2 * 6.0), 10)
    assert observe(to, MeasuredLimits(), [_result(3, success=False)], phase=1) == MeasuredLimits()
    assert observe(TOSettings(), MeasuredLimits(), fast, phase=1) == MeasuredLimits()
