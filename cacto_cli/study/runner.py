"""``run_study``: train every (variant, seed) run that is not finished, evaluate the finished ones,
and write the comparison figure and the summary table into the study directory.

Resumable at every step: a finished run is not trained again, an interrupted one resumes from its
latest checkpoint, grid results come from each run's evaluation cache, and the outputs are rewritten
whole from the runs (never appended to).
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cacto_cli.errors import UserInputError
from cacto_cli.evaluation.curves import CurvePoint, compare_rows
from cacto_cli.evaluation.outputs import write_compare
from cacto_cli.files import ensure_dir
from cacto_cli.learning.metrics import MetricsLog
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import RunDir
from cacto_cli.settings import check_workers
from cacto_cli.study.evaluate import RunEvaluation, evaluate_run
from cacto_cli.study.lock import study_lock
from cacto_cli.study.runs import FINISHED, PlannedRun, plan_runs, train_run
from cacto_cli.study.spec import StudySpec, portable_path
from cacto_cli.study.summary import (
    AUTO_LEVEL_FRACTIONS,
    RunSummary,
    add_p3_ratios,
    automatic_levels,
    level_table,
    median_curve,
    summarize_run,
    summarize_variant,
    write_atomic,
    write_summary,
)


@dataclass
class StudyOutcome:
    """What :func:`run_study` did (or, with ``dry_run``, would do)."""

    spec: StudySpec
    plans: list[PlannedRun]
    selected: list[str]  # the variants whose runs may be trained
    dry_run: bool = False
    trained: list[tuple[str, int]] = field(default_factory=list)
    solved_grids: int = 0
    runs: list[RunSummary] = field(default_factory=list)
    variants: list[dict[str, Any]] = field(default_factory=list)
    levels: dict[str, Any] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    stopped_by_signal: int | None = None
    stopped_in: Path | None = None
    train: bool = True  # False: --no-train, nothing is trained whatever the variant

    def action_of(self, planned: PlannedRun) -> str:
        """What this invocation does with a run, in words: a finished run is only evaluated, and
        one of a variant that is not selected (``--only``, ``--no-train``) is left as it is."""
        if planned.variant in self.selected or planned.state == FINISHED:
            return planned.action()
        return "not selected (--only)" if self.train else "not trained (--no-train), left out of the summary"

    def record(self, relative_to: Path | None = None) -> dict[str, Any]:
        """The summary as plain data: with ``relative_to`` (summary.json, in the study directory) every
        path relative to that folder, else (``--json``) as given, usable from the current directory."""
        evaluation = self.spec.evaluation
        where = str if relative_to is None else lambda path: portable_path(path, relative_to)
        runs = [r.row() for r in self.runs]
        for run in runs:
            run["run_dir"] = where(run["run_dir"])
        return {
            "study": where(self.spec.path),
            "description": self.spec.description,
            "out": where(self.spec.out),
            "region": evaluation.region,
            "mesh": evaluation.mesh,
            "fix": dict(evaluation.fix),
            "checkpoints": evaluation.checkpoints.describe(),
            "reference": self.spec.reference,
            "dry_run": self.dry_run,
            "train": self.train,
            "planned": [
                {
                    "variant": p.variant,
                    "seed": p.seed,
                    "run_dir": where(p.path),
                    "state": p.state,
                    "updates": p.updates,
                    "action": self.action_of(p),
                }
                for p in self.plans
            ],
            "trained": [{"variant": v, "seed": s} for v, s in self.trained],
            "solved_grids": self.solved_grids,
            "variants": self.variants,
            "levels": self.levels,
            "runs": runs,
            "files": {k: where(v) for k, v in self.files.items()},
        }


def _reference_lines(variants: Sequence[dict[str, Any]]) -> dict[str, float]:
    """One naive line when every variant shares the naive mean, else one per variant."""
    values = {v["variant"]: v["naive_mean"] for v in variants if v["naive_mean"] is not None}
    distinct = list(values.values())
    if distinct and all(math.isclose(x, distinct[0], rel_tol=1e-9, abs_tol=1e-12) for x in distinct):
        return {"naive": distinct[0]}
    return {f"naive ({name})": value for name, value in values.items()}


def run_study(
    spec: StudySpec,
    only: Sequence[str] | None = None,
    workers: int | None = None,
    dry_run: bool = False,
    reporter: Reporter | None = None,
    progress: str = "auto",
    train: bool = True,
) -> StudyOutcome:
    """Train, evaluate and summarize a study (see the module docstring); ``only``: train only these
    variants (the evaluation and the summary still cover every finished run); ``train=False``: train
    nothing, only evaluate and summarize the finished runs."""
    reporter = reporter or Reporter()
    if workers is not None:
        check_workers(workers)
    if only and not train:
        raise UserInputError("--only names the variants to train; --no-train trains none: give one of them")
    selected = [spec.variant(name).name for name in only] if only else [v.name for v in spec.variants]
    if not train:
        selected = []
    if dry_run:
        return StudyOutcome(spec, plan_runs(spec), selected, dry_run=True, train=train)
    # Every run directory and the training settings checked before the study directory is created.
    _check_training_possible(spec, plan_runs(spec), selected)
    out = ensure_dir(spec.out)
    # The lock keeps two invocations from training the same runs; one that trains none may run
    # beside a training one (every file either writes is replaced atomically, and the evaluation
    # caches are per checkpoint), e.g. to summarize a study while its last runs train.
    with study_lock(out) if train else contextlib.nullcontext(out):
        # Planned again under the lock: another invocation may have moved the runs on meanwhile.
        outcome = StudyOutcome(spec, plan_runs(spec), selected, train=train)
        outcome.files["study_json"] = write_atomic(out / "study.json", json.dumps(spec.record(out), indent=2))
        evaluations = _train_and_evaluate(outcome, workers, reporter, progress)
        if outcome.stopped_by_signal is None:
            _summarize(outcome, evaluations)
    return outcome


def _train_and_evaluate(
    outcome: StudyOutcome, workers: int | None, reporter: Reporter, progress: str
) -> dict[tuple[str, int], RunEvaluation]:
    """Each run in turn: trained unless finished (or not selected), then evaluated if finished."""
    spec, plans = outcome.spec, outcome.plans
    evaluations: dict[tuple[str, int], RunEvaluation] = {}
    for k, planned in enumerate(plans, start=1):
        label = f"[{k}/{len(plans)}] {planned.variant} seed {planned.seed}"
        finished = planned.state == FINISHED
        if not finished and planned.variant in outcome.selected:
            reporter.line(f"{label}: {planned.action()} in {planned.path}")
            trained = train_run(planned, workers, reporter)
            outcome.trained.append((planned.variant, planned.seed))
            if trained.stopped_by_signal is not None:
                outcome.stopped_by_signal = trained.stopped_by_signal
                outcome.stopped_in = planned.path
                return evaluations
            finished = trained.finished
        if not finished:
            reporter.line(f"{label}: not finished, left out of the summary")
            continue
        reporter.line(f"{label}: evaluating {planned.path}")
        checkpoints = spec.checkpoints_of(spec.variant(planned.variant))
        evaluation = evaluate_run(RunDir.open(planned.path), spec.evaluation, checkpoints, workers, progress)
        evaluations[(planned.variant, planned.seed)] = evaluation
        outcome.solved_grids += evaluation.solved_grids
    return evaluations


def _check_training_possible(spec: StudySpec, plans: Sequence[PlannedRun], selected: Sequence[str]) -> None:
    """cuda without a GPU or compile: true without a compiler, refused before any run starts."""
    from cacto_cli.learning.compiled_update import compile_decision
    from cacto_cli.learning.state import select_device

    seen: set[tuple[str, str]] = set()
    for planned in plans:
        if planned.state == FINISHED or planned.variant not in selected:
            continue
        training = planned.settings.training
        if (training.compile, training.device) not in seen:
            seen.add((training.compile, training.device))
            compile_decision(training.compile, select_device(training.device))


def _summarize(outcome: StudyOutcome, evaluations: dict[tuple[str, int], RunEvaluation]) -> None:
    """The per-run and per-variant numbers, the level table, compare.csv/png and summary.json/md."""
    spec = outcome.spec
    planned_count = {v.name: len(spec.seeds) for v in spec.variants}
    by_variant: dict[str, list[RunSummary]] = {v.name: [] for v in spec.variants}
    points: dict[str, list[list[CurvePoint]]] = {v.name: [] for v in spec.variants}
    for (variant, seed), evaluation in evaluations.items():
        metrics = MetricsLog(evaluation.run_dir / "metrics.jsonl").read()
        summary = summarize_run(variant, seed, evaluation.run_dir, evaluation.points, metrics)
        by_variant[variant].append(summary)
        points[variant].append(evaluation.points)
        outcome.runs.append(summary)
    rows = compare_rows({name: curves for name, curves in points.items() if curves})
    outcome.variants = [
        summarize_variant(name, runs, planned_count[name], [r for r in rows if r["group"] == name])
        for name, runs in by_variant.items()
    ]
    add_p3_ratios(outcome.variants, spec.reference)
    outcome.levels = _levels(spec, outcome.variants, rows)
    out = spec.out
    if rows:
        title = (
            f"{spec.path.stem}: {spec.evaluation.region} region mean cost, median and quartiles over seeds"
        )
        for key, path in write_compare(rows, out, title, _reference_lines(outcome.variants)).items():
            outcome.files[f"compare_{key}"] = path
    outcome.files.update(write_summary(out, outcome.record(out)))


def _levels(
    spec: StudySpec, variants: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]]
) -> dict[str, Any]:
    """The study file's levels (or the automatic ones) and the episodes each median curve needs."""
    if spec.levels is not None:
        levels, source = spec.levels, "from the study file"
    else:
        reference = next(v for v in variants if v["variant"] == spec.reference)
        levels = automatic_levels(reference["naive_mean"], reference["final_fallback_mean"]["median"])
        shares = ", ".join(f"{f:.0%}" for f in AUTO_LEVEL_FRACTIONS)
        source = (
            f"automatic, {shares} of the way from the naive mean to `{spec.reference}`'s final median "
            "with fallback (set `levels:` in the study file to choose them)"
        )
    curves = {v["variant"]: median_curve([r for r in rows if r["group"] == v["variant"]]) for v in variants}
    return {
        "values": list(levels),
        "source": source,
        "rows": level_table({k: c for k, c in curves.items() if c}, levels, spec.reference),
    }
