"""The training loop's seams: one definition of each loss term, the TO-phase strategy registry, the
metrics sinks, and start_or_resume."""

from __future__ import annotations

import ast
import io
import json
import re
import tokenize
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cacto_cli.config import load_config
from cacto_cli.learning import phase_strategies
from cacto_cli.learning.loop import TrainingLoop, train
from cacto_cli.learning.phase_strategies import PhaseContext, PhaseProblems, PhaseStrategy, WarmStart
from cacto_cli.learning.reporting import Reporter
from cacto_cli.learning.start import start_or_resume
from cacto_cli.run_dir import RunDir
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.runner import OCPTask, PhaseStats, TOPool
from tests.tiny_runs import TINY_TOY

PACKAGE = Path(__file__).resolve().parents[1] / "cacto_cli"
TOY = "plugins/single_integrator_1d.yaml"
QUIET = Reporter(quiet=True)

# Each term of the update by the expression that defines it, and the one function that may hold it.
LOSS_TERMS = {
    "critic value loss": (r"torch\.mean\(squared\b", "critic_loss"),
    "Sobolev term": (r"logsym\(.*\)\s*-\s*logsym\(", "critic_loss"),
    "actor loss": (r"non_terminal\.sum\(\)", "actor_loss"),
    "actor regularization gradient": (r"\*\s*torch\.sign\(", "regularized_gradients"),
    "target update": (r"\.mul_\(1\.0 - tau\)", "soft_update"),
}


def code_only(source: str) -> list[str]:
    """The lines of ``source`` with every string and comment blanked (docstrings name the terms)."""
    lines = [list(line) for line in source.splitlines()]
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type not in (tokenize.STRING, tokenize.COMMENT):
            continue
        (start_row, start_col), (end_row, end_col) = token.start, token.end
        for row in range(start_row, end_row + 1):
            line = lines[row - 1]
            first = start_col if row == start_row else 0
            last = end_col if row == end_row else len(line)
            line[first:last] = " " * (last - first)
    return ["".join(line) for line in lines]


def enclosing_functions(path: Path, pattern: str) -> list[str]:
    """The innermost function around every code line of ``path`` that matches ``pattern``."""
    source = path.read_text()
    functions = [node for node in ast.walk(ast.parse(source)) if isinstance(node, ast.FunctionDef)]
    found = []
    for number, line in enumerate(code_only(source), start=1):
        if re.search(pattern, line):
            around = [f for f in functions if f.lineno <= number <= (f.end_lineno or f.lineno)]
            found.append(max(around, key=lambda f: f.lineno).name if around else "<module>")
    return found


@pytest.mark.parametrize("term", sorted(LOSS_TERMS))
def test_each_loss_term_is_written_once_in_the_package(term: str) -> None:
    pattern, function = LOSS_TERMS[term]
    hits = [
        (str(path.relative_to(PACKAGE)), name)
        for path in sorted(PACKAGE.rglob("*.py"))
        for name in enclosing_functions(path, pattern)
    ]
    assert [name for _, name in hits] == [function], hits
    definitions = [
        path for path in PACKAGE.rglob("*.py") if re.search(rf"^def {function}\(", path.read_text(), re.M)
    ]
    assert len(definitions) == 1, definitions


class FixedPool:
    """An executor that returns a copy of one solved result per task and records the tasks."""

    def __init__(self, template: SolveResult) -> None:
        self.template = template
        self.calls: list[list[OCPTask]] = []
        self.last_phase = PhaseStats()

    def solve_all(self, tasks: Any, **_: Any) -> list[SolveResult]:
        self.calls.append(list(tasks))
        self.last_phase = PhaseStats(problems=len(self.calls[-1]))
        return [self.template for _ in self.calls[-1]]


class ZeroControls(PhaseStrategy):
    """A warm-start kind made for the test: zero controls, no states."""

    name = "zero_controls"

    def applies(self, ctx: PhaseContext) -> bool:
        return ctx.iteration > 0

    def warm_starts(self, ctx: PhaseContext, problems: PhaseProblems) -> list[WarmStart]:
        return [(None, np.zeros((int(h), ctx.problem.system.m))) for h in problems.horizons]

    def review(
        self, ctx: PhaseContext, tasks: Any, results: list[SolveResult]
    ) -> tuple[list[SolveResult], dict[str, Any]]:
        return results, {"zero_controls_reviewed": len(results)}


def toy_loop(path: Path, overrides: list[str] = ()) -> TrainingLoop:  # type: ignore[assignment]
    loaded = load_config(TOY, [*TINY_TOY, "training.e_update=3", *overrides])
    return TrainingLoop(RunDir.create(path, loaded.settings, loaded), QUIET)


def test_a_new_warm_start_kind_is_one_class_and_one_registry_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    registry = dict(phase_strategies.PHASE_STRATEGIES)
    entries = list(registry.items())
    at = [name for name, _ in entries].index("policy")  # asked before the policy's rollout
    monkeypatch.setattr(
        phase_strategies,
        "PHASE_STRATEGIES",
        dict([*entries[:at], (ZeroControls.name, ZeroControls), *entries[at:]]),
    )
    loop = toy_loop(tmp_path / "run")
    system = loop.loaded.system

    with TOPool(loop.loaded.problem_spec, 1, progress="off") as real:
        (template,) = real.solve_all([OCPTask(np.full(system.n, 0.5), system.horizon)], value_gradients=True)
    pool = FixedPool(template)
    loop.state.counters.iteration = 0
    loop.run_to_phase(pool)  # type: ignore[arg-type]
    assert not any(task.has_warm_start for task in pool.calls[0])  # iteration 0: naive, not the new kind
    loop.state.counters.iteration = 1
    row = loop.run_to_phase(pool)  # type: ignore[arg-type]
    tasks = pool.calls[1]
    assert all(t.warm_states is None and t.warm_controls is not None for t in tasks)
    assert [t.warm_controls.shape for t in tasks] == [(t.horizon, system.m) for t in tasks]  # type: ignore[union-attr]
    assert row["zero_controls_reviewed"] == 3
    assert loop.state.buffer.total_added == 6 * template.states.shape[0]  # both phases stored


def test_metrics_sinks_receive_every_row_written_to_metrics_jsonl(tmp_path: Path) -> None:
    loaded = load_config(TOY, [*TINY_TOY, "training.seed=2"])
    run = RunDir.create(tmp_path / "run", loaded.settings, loaded)
    received: list[dict[str, Any]] = []
    try:
        outcome = train(run, 1, False, reporter=QUIET, sinks=[received.append])
    finally:
        run.release()
    assert outcome.finished and outcome.iterations == 2
    written = [json.loads(line) for line in run.metrics_path.read_text().splitlines()]
    assert json.loads(json.dumps(received)) == written
    assert [row["updates"] for row in received] == [15, 40]


def test_start_or_resume_creates_reopens_and_starts_over(tmp_path: Path) -> None:
    settings = load_config(TOY, TINY_TOY).settings
    path = tmp_path / "run"
    with start_or_resume(path, settings, existing=False) as started:
        assert started.created and not started.resume
        started.run.metrics_path.write_text('{"updates": 3}\n')
        started.run.buffer_path.write_bytes(b"partial")
        (started.run.checkpoint_dir / "0000010.h5").write_bytes(b"")  # a checkpoint: kept on failure
    printed: list[str] = []

    class Lines(Reporter):
        def line(self, text: str) -> None:
            printed.append(text)

    (path / "checkpoints" / "0000010.h5").unlink()
    with start_or_resume(path, settings, reporter=Lines(quiet=True)) as started:  # killed before a checkpoint
        assert not started.created and not started.resume
        assert not started.run.metrics_path.exists() and not started.run.buffer_path.exists()
    assert printed == [f"{path}: no checkpoint yet; the run starts from the beginning"]
    (path / "checkpoints" / "0000010.h5").write_bytes(b"")
    with start_or_resume(path, settings, existing=True) as started:
        assert started.resume
    fresh = tmp_path / "fresh"
    with pytest.raises(RuntimeError, match="boom"), start_or_resume(fresh, settings):
        raise RuntimeError("boom")
    assert not fresh.exists()  # failed before its first checkpoint: nothing is left behind
