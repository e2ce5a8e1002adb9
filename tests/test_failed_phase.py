"""A TO phase in which every solve fails: one line and exit 2 (the settings' doing) or 1 (cacto's),
nothing left behind by a new run; with data already in the buffer the run goes on with a warning."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.learning.phase_checks import (
    NoSolutionStored,
    NoSolutionStoredInternal,
    check_phase_stored,
    status_counts,
)
from cacto_cli.learning.reporting import Reporter
from cacto_cli.to.engine import SolveResult

REPO = Path(__file__).resolve().parents[1]
TOY = str(REPO / "plugins" / "single_integrator_1d.yaml")


def result(success: bool, status: str, message: str = "") -> SolveResult:
    return SolveResult(
        x_init=np.zeros(1), horizon=2, states=np.zeros((3, 1)), controls=np.zeros((2, 1)),
        node_costs=np.zeros(3), total_cost=0.0 if success else math.nan, success=success, status=status,
        iterations=1, wall_time=0.0, message=message, value_gradient=np.zeros((3, 1)) if success else None,
    )  # fmt: skip


def test_an_all_failed_first_phase_is_one_line_exit_2_and_leaves_no_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = ["train", TOY, "--run-dir", str(run)]
    for option in [*TINY_TOY, "to.max_iter=1"]:
        args += ["--set", option]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 2, out.output
    errors = [line for line in out.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in out.output
    assert "TO phase 1: no TO solution could be stored" in errors[0]
    assert "Maximum_Iterations_Exceeded × 6" in errors[0] and "to.max_iter" in errors[0]
    assert not run.exists()


def test_a_phase_that_stores_nothing_into_a_filled_buffer_warns_and_goes_on() -> None:
    warnings: list[str] = []
    failed = [result(False, "Maximum_Iterations_Exceeded")] * 3
    check_phase_stored(failed, 120, "TO phase 4", warnings.append)
    assert warnings == [
        "warning: TO phase 4: no TO solution could be stored (Maximum_Iterations_Exceeded × 3); training "
        "goes on with the 120 records already in the replay buffer"
    ]
    check_phase_stored([*failed, result(True, "Solve_Succeeded")], 0, "TO phase 1", warnings.append)
    assert len(warnings) == 1  # one stored solution: nothing to say


def test_the_exit_code_says_whose_failure_it_was() -> None:
    with pytest.raises(NoSolutionStoredInternal) as internal:
        workers = [result(False, "Worker_Error", "ValueError('x')"), result(False, "Worker_Died")]
        check_phase_stored(workers, 0, "TO phase 1", print)
    assert internal.value.exit_code == 1 and "every TO worker failed" in str(internal.value)
    with pytest.raises(NoSolutionStored) as user:
        check_phase_stored([result(False, "Worker_Died"), result(False, "timeout", "ran past 2 s")], 0,
                           "TO phase 1", print)  # fmt: skip
    assert user.value.exit_code == 2 and "the first says: ran past 2 s" in str(user.value)
    fallback = result(False, "Infeasible_Problem_Detected")
    fallback.fallback, fallback.first_status = True, "Diverged_Warm_Start"
    assert status_counts([fallback]) == {
        "Diverged_Warm_Start, then Infeasible_Problem_Detected from the naive warm start": 1
    }


class Lines(Reporter):
    """A quiet reporter that keeps the lines it is given."""

    def __init__(self) -> None:
        super().__init__(quiet=True)
        self.lines: list[str] = []

    def line(self, text: str) -> None:
        self.lines.append(text)


def test_a_later_phase_that_stores_nothing_is_a_warning_and_the_run_finishes(
    tmp_path: Path, faults: Callable[[str], None]
) -> None:
    faults("fail_warm")  # phase 2 is warm-started from the policy: every solve fails, no fallback
    reporter = Lines()
    run = tmp_path / "run"
    outcome = start_training(
        Path(TOY), run, seed=3, overrides=[*TINY_TOY, "to.fallback=none"], reporter=reporter
    )
    assert outcome.finished and outcome.to_failures == 6
    warned = [line for line in reporter.lines if line.startswith("warning: TO phase 2:")]
    assert warned == [
        "warning: TO phase 2: no TO solution could be stored (Forced_Failure × 6); training goes on with "
        f"the {outcome_buffer(run)} records already in the replay buffer"
    ]


def outcome_buffer(run: Path) -> int:
    """The records the first phase stored (the buffer's size in the first iteration's row)."""
    from cacto_cli.learning.metrics import MetricsLog

    rows = [r for r in MetricsLog(run / "metrics.jsonl").read() if r.get("type") == "iteration"]
    return int(rows[0]["buffer_size"])
