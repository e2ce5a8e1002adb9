"""`cacto study`: a tiny 2-variant × 2-seed study trained, interrupted, resumed, evaluated and
summarized; a rerun that does nothing; P3 on a hand-made curve; bad study files."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from tiny_runs import TINY_TOY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.evaluation.curves import CurvePoint, naive_as_fallback
from cacto_cli.learning.reporting import Reporter
from cacto_cli.run_dir import RunDir
from cacto_cli.study.evaluate import first_at_or_after
from cacto_cli.study.runner import StudyOutcome, run_study
from cacto_cli.study.runs import PARTIAL
from cacto_cli.study.spec import load_study
from cacto_cli.study.summary import (
    add_p3_ratios,
    automatic_levels,
    episodes_to_reach,
    first_reach,
    level_table,
    median_curve,
    summarize_run,
    summarize_variant,
)

REPO = Path(__file__).resolve().parents[1]
TOY = REPO / "plugins" / "single_integrator_1d.yaml"
SHIPPED = sorted((REPO / "examples" / "studies").glob("*.yaml"))
QUIET = Reporter(quiet=True)
# The toy's region "line" at mesh 2.5: 5 points. Tiny runs: 2 iterations of 6 episodes (15 + 25 updates).
EVALUATION = {"region": "line", "mesh": 2.5, "checkpoints": {"every_episodes": 6}}


def write_study(folder: Path, **changes: Any) -> Path:
    """A tiny study file (2 variants × 2 seeds of the toy) with ``changes`` to its top-level keys."""
    study = {
        "description": "tiny test study",
        "base": str(TOY),
        "out": str(folder / "out"),
        "seeds": [0, 1],
        "set": TINY_TOY,
        "variants": [
            {"name": "SL", "set": ["training.k_s=10"]},
            {"name": "CACTO", "set": ["training.k_s=0"]},
        ],
        "evaluation": EVALUATION,
        **changes,
    }
    path = folder / "tiny_study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path


class InterruptingReporter(Reporter):
    """Sends this process SIGINT after the first iteration of the ``at``-th training run."""

    def __init__(self, at: int) -> None:
        super().__init__(quiet=True)
        self.at = at
        self.runs = 0

    def line(self, text: str) -> None:
        if re.match(r"\[\d+/\d+\] \S+ seed \d+: (train|resume|start)", text):
            self.runs += 1

    def iteration_row(self, record: dict[str, Any]) -> None:
        if self.runs == self.at and record["iteration"] == 1:
            os.kill(os.getpid(), signal.SIGINT)


def _snapshot(out: Path) -> dict[str, int]:
    """Modification times of what the runs hold: configs, checkpoints, metrics, buffers, cached grids."""
    kept = ("config.yaml", "metrics.jsonl", "buffer.h5", "/checkpoints/", "/eval/cache/", "summary.json")
    files = [p for p in out.glob("*/s*/**/*") if p.is_file() and any(k in str(p) for k in kept)]
    assert len(files) > 20
    return {str(p): p.stat().st_mtime_ns for p in files}


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The study interrupted in its third run, resumed to the end, then run a third time."""
    folder = tmp_path_factory.mktemp("study")
    path = write_study(folder)
    spec = load_study(path)
    interrupted = run_study(spec, reporter=InterruptingReporter(at=3), progress="off")
    out = folder / "out"
    left = {
        "checkpoints": [u for u, _ in RunDir.open(out / "CACTO" / "s0").checkpoints()],
        "summary": (out / "summary.json").exists(),
        "next run": (out / "CACTO" / "s1").exists(),
    }
    resumed = run_study(load_study(path), reporter=QUIET, progress="off")
    return {"path": path, "out": out, "interrupted": interrupted, "left": left, "resumed": resumed}


def test_an_interrupted_study_stops_with_a_checkpoint(tiny_study: dict[str, Any]) -> None:
    interrupted: StudyOutcome = tiny_study["interrupted"]
    out = tiny_study["out"]
    assert interrupted.stopped_by_signal == signal.SIGINT
    assert interrupted.stopped_in == out / "CACTO" / "s0"
    assert interrupted.trained == [("SL", 0), ("SL", 1), ("CACTO", 0)]
    # Stopped after the first iteration: its checkpoint (15 updates) is the latest, nothing summarized.
    assert tiny_study["left"] == {"checkpoints": [10, 15], "summary": False, "next run": False}


def test_the_rerun_resumes_the_interrupted_run_without_duplicates(tiny_study: dict[str, Any]) -> None:
    resumed: StudyOutcome = tiny_study["resumed"]
    out = tiny_study["out"]
    states = {(p.variant, p.seed): p.state for p in resumed.plans}
    assert states[("CACTO", 0)] == PARTIAL
    assert resumed.trained == [("CACTO", 0), ("CACTO", 1)]  # the finished SL runs are not trained again
    assert resumed.stopped_by_signal is None
    for variant in ("SL", "CACTO"):
        for seed in (0, 1):
            records = [json.loads(line) for line in (out / variant / f"s{seed}" / "metrics.jsonl").open()]
            assert [(r["iteration"], r["updates"], r["to_episodes"]) for r in records] == [
                (1, 15, 6),
                (2, 40, 12),
            ]
    summary = json.loads((out / "summary.json").read_text())
    assert sorted((r["variant"], r["seed"]) for r in summary["runs"]) == [
        ("CACTO", 0),
        ("CACTO", 1),
        ("SL", 0),
        ("SL", 1),
    ]


def test_the_study_writes_the_summary_table_and_the_figure(tiny_study: dict[str, Any]) -> None:
    out = tiny_study["out"]
    summary = json.loads((out / "summary.json").read_text())
    assert [v["variant"] for v in summary["variants"]] == ["SL", "CACTO"]
    for variant in summary["variants"]:
        runs = [r for r in summary["runs"] if r["variant"] == variant["variant"]]
        # Independently: each run's learning curve as grid-eval writes it in the run directory.
        finals = []
        for run in runs:
            curve = json.loads(
                (out / run["run_dir"] / "eval" / "learning_curve_line_mesh2.5.json").read_text()
            )
            final = curve["points"][-1]
            assert (final["updates"], final["to_episodes"]) == (40, 12)
            assert run["final_mean"] == pytest.approx(final["mean"])
            assert run["final_fallback_mean"] == pytest.approx(final["fallback_mean"])
            assert run["policy_failures"] == final["failures"]
            assert run["improved"] == final["improved"] and run["worse"] == final["worse"]
            finals.append(final["fallback_mean"])
            assert run["wall_seconds"] > 0 and run["to_episodes"] == 12
        q1, median, q3 = np.percentile(finals, [25, 50, 75])
        assert variant["runs"] == 2 and variant["final_fallback_mean"] == pytest.approx(
            {"median": median, "q1": q1, "q3": q3}
        )
    assert summary["variants"][0]["p3_ratio"] in (None, 1.0)  # the reference against itself
    table = (out / "summary.md").read_text().splitlines()
    rows = [line for line in table if line.startswith("| SL |") or line.startswith("| CACTO |")]
    assert len(rows) == 2 + 4  # the variant table and the run table
    assert "| variant | runs | final mean with fallback, median [q1, q3] |" in "\n".join(table)
    assert "## TO episodes for the median curve to first reach a mean of L" in table
    compare = (out / "compare.csv").read_text().splitlines()
    assert compare[0].startswith("group,to_episodes,median,q1,q3,runs,fallback_median,")
    assert [line.split(",")[:2] for line in compare[1:]] == [
        [group, str(e)] for group in ("SL", "CACTO") for e in (0, 6, 12)
    ]
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The grid-eval outputs of the final checkpoint, as `grid-eval --warm-start both` writes them.
    assert (out / "SL" / "s0" / "eval" / "0000040" / "line_mesh2.5" / "comparison.csv").is_file()


def _strings(value: Any) -> list[str]:
    if isinstance(value, dict):
        return [s for v in value.values() for s in _strings(v)]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return [value] if isinstance(value, str) else []


def test_the_written_summary_names_paths_relative_to_the_study_directory(tiny_study: dict[str, Any]) -> None:
    out: Path = tiny_study["out"]
    summary = json.loads((out / "summary.json").read_text())
    study = json.loads((out / "study.json").read_text())
    for record in (summary, study):
        absolute = [s for s in _strings(record) if Path(s).is_absolute() or str(out.parent) in s]
        assert not absolute, absolute
        assert (out / record["study"]).resolve() == tiny_study["path"].resolve()
        assert (out / record["out"]).resolve() == out.resolve()
    assert (out / study["base"]).resolve() == TOY.resolve()
    run_dirs = [p["run_dir"] for p in summary["planned"]] + [r["run_dir"] for r in summary["runs"]]
    assert sorted(set(run_dirs)) == ["CACTO/s0", "CACTO/s1", "SL/s0", "SL/s1"]
    for run_dir in run_dirs:
        assert RunDir.is_run_dir(out / run_dir)
    assert {Path(f).name for f in summary["files"].values()} >= {"study.json", "compare.csv", "compare.png"}
    assert all((out / f).is_file() for f in summary["files"].values())
    assert "# Study tiny_study\n" in (out / "summary.md").read_text()
    # --json prints the paths as given, for use from the current directory.
    printed = CliRunner().invoke(app, ["study", str(tiny_study["path"]), "--no-train", "--json"])
    assert printed.exit_code == 0, printed.output
    record = json.loads(printed.stdout)
    assert record["out"] == str(out) and record["study"] == str(tiny_study["path"])
    assert {r["run_dir"] for r in record["runs"]} == {str(out / d) for d in run_dirs}


@pytest.mark.parametrize("summary", sorted((REPO / "docs" / "figures").glob("*/summary.json")),
                         ids=lambda p: p.parent.name)  # fmt: skip
def test_the_published_summaries_name_no_machine_paths(summary: Path) -> None:
    record = json.loads(summary.read_text())
    assert not [s for s in _strings(record) if s.startswith(("/", "~")) or ":\\" in s]
    # Written into runs/studies/NAME by examples/studies/NAME.yaml: its study path resolves from
    # docs/figures/NAME as well (both three folders below the repository).
    assert (
        summary.parent / record["study"]
    ).resolve() == REPO / "examples" / "studies" / f"{summary.parent.name}.yaml"
    assert record["out"] == "." and all(not r["run_dir"].startswith("..") for r in record["runs"])
    assert f"# Study {summary.parent.name}\n" in summary.with_name("summary.md").read_text()


def test_a_second_invocation_trains_and_solves_nothing(
    tiny_study: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    import cacto_cli.learning.loop as trainer
    import cacto_cli.to.runner as runner

    def refuse(*_args: Any, **_kwargs: Any) -> None:
        raise AssertionError("started work that was done already")

    monkeypatch.setattr(trainer, "train", refuse)
    monkeypatch.setattr(runner.TOPool, "__init__", refuse)
    before = _snapshot(tiny_study["out"])
    result = CliRunner().invoke(app, ["study", str(tiny_study["path"]), "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["trained"] == [] and record["solved_grids"] == 0
    assert {p["state"] for p in record["planned"]} == {"finished"}
    assert _snapshot(tiny_study["out"]) == before
    assert len(record["runs"]) == 4


def test_levels_from_the_study_file_give_the_table_of_first_reaches(tiny_study: dict[str, Any]) -> None:
    spec = yaml.safe_load(tiny_study["path"].read_text())
    summary = json.loads((tiny_study["out"] / "summary.json").read_text())
    curves = {v["variant"]: {int(e): m for e, m in v["median_curve"].items()} for v in summary["variants"]}
    levels = sorted({m for curve in curves.values() for m in curve.values()}, reverse=True)[:3]
    spec["levels"] = levels
    path = tiny_study["path"].with_name("with_levels.yaml")
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    result = CliRunner().invoke(app, ["study", str(path), "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["trained"] == [] and record["levels"]["values"] == levels
    # Independently: the first count of each median curve with fallback at or below the level.
    for row in record["levels"]["rows"]:
        for name, curve in curves.items():
            first = next((e for e in sorted(curve) if curve[e] <= row["level"]), None)
            assert row["episodes"][name] == first
        sl, cacto = row["episodes"]["SL"], row["episodes"]["CACTO"]
        assert row["ratio"]["CACTO"] == (cacto / sl if sl and cacto is not None else None)
    markdown = (tiny_study["out"] / "summary.md").read_text()
    assert "| level | SL | CACTO | CACTO / SL |" in markdown and "Levels: from the study file." in markdown


def test_one_study_at_a_time_per_directory_and_a_stale_lock_is_taken_over(tiny_study: dict[str, Any]) -> None:
    lock = tiny_study["out"] / ".study.lock"
    lock.write_text(f"{os.getppid()}\n")  # a live process: another study on this directory
    result = CliRunner().invoke(app, ["study", str(tiny_study["path"])])
    assert result.exit_code == 2
    assert f"another cacto study (pid {os.getppid()}) is running" in result.stderr
    # One that trains nothing runs beside it (from the caches) and leaves its lock alone.
    beside = CliRunner().invoke(app, ["study", str(tiny_study["path"]), "--no-train", "--json"])
    assert beside.exit_code == 0, beside.output
    record = json.loads(beside.stdout)
    assert record["trained"] == [] and len(record["runs"]) == 4 and record["train"] is False
    assert {p["action"] for p in record["planned"]} == {"finished (40 updates): skip training"}
    assert lock.read_text() == f"{os.getppid()}\n"
    dead = subprocess.Popen(["true"])
    dead.wait()
    lock.write_text(f"{dead.pid}\n")  # its process is gone: the lock is stale
    result = CliRunner().invoke(app, ["study", str(tiny_study["path"]), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["trained"] == [] and not lock.exists()


def test_a_stopped_study_exits_130_or_143_with_the_command_to_continue(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import cacto_cli.study.runner as command  # the command imports run_study from here when it runs

    path = write_study(tmp_path)

    def stopped_in_training(spec: Any, *_args: Any, **_kwargs: Any) -> StudyOutcome:
        return StudyOutcome(spec, [], [], stopped_by_signal=signal.SIGTERM, stopped_in=tmp_path / "run")

    def interrupted_in_an_evaluation(*_args: Any, **_kwargs: Any) -> StudyOutcome:
        raise KeyboardInterrupt

    monkeypatch.setattr(command, "run_study", stopped_in_training)
    result = CliRunner().invoke(app, ["study", str(path)])
    assert result.exit_code == 143
    assert f"continue with: cacto study {path}" in result.stderr
    monkeypatch.setattr(command, "run_study", interrupted_in_an_evaluation)
    result = CliRunner().invoke(app, ["study", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 130
    assert f"continue with: cacto study {path} --out {tmp_path / 'o'}" in result.stderr


def test_dry_run_lists_the_runs_and_writes_nothing(tmp_path: Path) -> None:
    path = write_study(tmp_path)
    result = CliRunner().invoke(app, ["study", str(path), "--dry-run", "--json", "--only", "CACTO"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert [(p["variant"], p["seed"], p["action"]) for p in record["planned"]] == [
        ("SL", 0, "not selected (--only)"),
        ("SL", 1, "not selected (--only)"),
        ("CACTO", 0, "train, 40 updates"),
        ("CACTO", 1, "train, 40 updates"),
    ]
    assert not (tmp_path / "out").exists()


def test_no_train_reports_an_unfinished_run_and_trains_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import cacto_cli.learning.loop as trainer

    def refuse(*_args: Any, **_kwargs: Any) -> None:
        raise AssertionError("--no-train trained a run")

    monkeypatch.setattr(trainer, "train", refuse)
    path = write_study(tmp_path)
    spec = load_study(path)
    unstarted = spec.run_path(spec.variants[0], 0)
    RunDir.create(unstarted, spec.variants[0].settings_for(0, "test")).release()  # config, no checkpoint
    before = sorted(p.name for p in unstarted.iterdir())
    planned = CliRunner().invoke(app, ["study", str(path), "--no-train", "--dry-run", "--json"])
    assert planned.exit_code == 0, planned.output
    actions = {(p["variant"], p["seed"]): p["action"] for p in json.loads(planned.stdout)["planned"]}
    assert set(actions.values()) == {"not trained (--no-train), left out of the summary"}
    result = CliRunner().invoke(app, ["study", str(path), "--no-train", "--json"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["trained"] == [] and record["runs"] == [] and record["train"] is False
    assert [v["runs"] for v in record["variants"]] == [0, 0]
    assert sorted(p.name for p in unstarted.iterdir()) == before
    assert not spec.run_path(spec.variants[1], 0).exists()
    both = CliRunner().invoke(app, ["study", str(path), "--no-train", "--only", "SL"])
    assert both.exit_code == 2 and len(both.stderr.strip().splitlines()) == 1
    assert "--no-train trains none" in both.stderr


def test_p3_and_the_levels_on_hand_made_median_curves() -> None:
    # naive 100, final 10: the gap is 90, so within 10 % means <= 19, first reached at 200 episodes.
    assert episodes_to_reach({0: 100.0, 100: 60.0, 200: 15.0, 300: 12.0, 400: 10.0}) == 200
    assert episodes_to_reach({0: 100.0, 100: 19.0, 200: 30.0, 400: 10.0}) == 100  # first, not last
    assert episodes_to_reach({0: 10.0, 100: 12.0, 200: 11.0}) is None  # no gain over naive
    assert episodes_to_reach({0: 10.0, 100: 10.0 - 1e-12}) is None  # a round-off gain is none
    # P3 is taken on the median curve with fallback; the solved-only median (here falling to 0 at
    # once, as a curve whose failing points are left out can) plays no part.
    rows_a = [
        {"to_episodes": e, "fallback_median": v, "median": 0.0}
        for e, v in ((0, 100.0), (400, 50.0), (800, 10.0))
    ]
    rows_b = [
        {"to_episodes": e, "fallback_median": v, "median": 0.0}
        for e, v in ((0, 100.0), (25, 90.0), (3600, 15.0), (4000, 10.0))
    ]
    variants = [summarize_variant("SL", [], 0, rows_a), summarize_variant("CACTO", [], 0, rows_b)]
    add_p3_ratios(variants, "SL")
    assert [(v["p3_episodes"], v["p3_ratio"]) for v in variants] == [(800, 1.0), (3600, 4.5)]
    curves = {"SL": median_curve(rows_a), "CACTO": median_curve(rows_b)}
    assert first_reach(curves["CACTO"], 90.0) == 25 and first_reach(curves["CACTO"], 5.0) is None
    table = level_table(curves, [95.0, 50.0, 12.0, 5.0], "SL")
    assert [(r["level"], r["episodes"], r["ratio"]["CACTO"]) for r in table] == [
        (95.0, {"SL": 400, "CACTO": 25}, 25 / 400),
        (50.0, {"SL": 400, "CACTO": 3600}, 9.0),
        (12.0, {"SL": 800, "CACTO": 4000}, 5.0),
        (5.0, {"SL": None, "CACTO": None}, None),
    ]
    # Automatic levels: half, 90 % and all of the way from the naive mean (100) to the final one (10).
    assert automatic_levels(100.0, 10.0) == pytest.approx((55.0, 19.0, 10.0))
    assert automatic_levels(100.0, 10.0)[-1] == 10.0  # exactly the final value, so the reference reaches it
    assert automatic_levels(10.0, 12.0) == () and automatic_levels(None, 1.0) == ()


def test_a_run_summary_takes_the_naive_cost_where_the_final_policy_failed() -> None:
    naive_summary = {"points": 3, "solved": 3, "failures": 0, "mean": 30.0}
    naive = CurvePoint("naive", 0, 0, 0, "naive", naive_summary, None, True, naive_as_fallback(naive_summary))
    final = CurvePoint(
        "0000040",
        40,
        12,
        2,
        "policy",
        {"points": 3, "solved": 2, "failures": 1, "mean": 5.0},
        {"improved": 2, "worse": 0, "same": 0, "policy_failures": 1},
        True,
        {"points": 3, "counted": 3, "fallbacks": 1, "unsolved": 0, "mean": 15.0},
    )
    run = summarize_run("SL", 0, Path("run"), [naive, final], [])
    assert (run.final_fallback_mean, run.final_mean, run.policy_failures) == (15.0, 5.0, 1)
    assert run.fallback_curve == {0: 30.0, 12: 15.0} and run.curve == {0: 30.0, 12: 5.0}
    assert run.failures_curve == {0: 0.0, 12: 1.0}
    assert run.p3_episodes == 12


def test_checkpoints_at_or_after_each_target() -> None:
    assert first_at_or_after([10, 15, 20, 40], [5, 15, 16, 41]) == [10, 15, 20]


BAD_STUDIES = [
    ({"varients": []}, "varients: unknown key (did you mean 'variants'?)"),
    ({"variants": [{"name": "A", "sets": []}]}, "variants[0].sets: unknown key (did you mean 'set'?)"),
    ({"variants": [{"name": "A", "set": ["training.k_s"]}]}, "variants.A.set[0]: expected KEY=VALUE"),
    ({"variants": [{"name": "A", "set": ["training.k_S=0"]}]}, "variants.A.set: training.k_S: unknown key"),
    ({"variants": [{"name": "A", "set": ["training.k_s=-1"]}]}, "variants.A.set: training.k_s:"),
    ({"variants": [{"name": "A"}, {"name": "A"}]}, "variants[1].name: 'A' is used twice"),
    ({"variants": [{"name": "a/b"}]}, "variants[0].name: 'a/b': use letters"),
    ({"base": "nowhere.yaml"}, "base: nowhere.yaml: no such configuration file"),
    ({"seeds": [0, -1]}, "seeds: expected integers >= 0"),
    ({"set": ["training.seed=3"]}, "set[0]: training.seed is set by the study's seeds"),
    ({"evaluation": {"region": "hard"}}, "evaluation.region: unknown region 'hard'; valid regions: line"),
    ({"evaluation": {"checkpoints": {"each": 5}}}, "evaluation.checkpoints.each: unknown rule"),
    ({"evaluation": {"fix": {"v": 1.0}}}, "evaluation.fix.v: unknown state"),
    ({"reference": "B"}, "reference: unknown variant 'B'"),
    ({"levels": 75}, "levels: expected 'auto' or a list of region mean costs"),
    ({"levels": [75, "60"]}, "levels[1]: expected a finite number, got '60'"),
    ({"levels": [75, float("nan")]}, "levels[1]: expected a finite number, got nan"),
    ({"levels": [50, 50]}, "levels: a level is listed twice"),
]


@pytest.mark.parametrize(("changes", "message"), BAD_STUDIES, ids=[m.split(":")[0] for _c, m in BAD_STUDIES])
def test_a_bad_study_file_exits_2_with_one_line_naming_the_key(
    tmp_path: Path, changes: dict[str, Any], message: str
) -> None:
    path = write_study(tmp_path, **changes)
    result = CliRunner().invoke(app, ["study", str(path), "--dry-run"])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path}: {message}" in lines[0], lines


def test_unknown_only_and_a_run_made_with_another_configuration_exit_2(tmp_path: Path) -> None:
    path = write_study(tmp_path)
    result = CliRunner().invoke(app, ["study", str(path), "--only", "CACT", "--dry-run"])
    assert result.exit_code == 2
    assert "--only: unknown variant 'CACT' (did you mean 'CACTO'?)" in result.stderr
    spec = load_study(path)
    other = spec.variants[0].settings_for(7, "test")  # seed 7 where the study wants seed 0
    RunDir.create(spec.run_path(spec.variants[0], 0), other)
    result = CliRunner().invoke(app, ["study", str(path), "--dry-run"])
    assert result.exit_code == 2
    assert "made with another configuration" in result.stderr and "training.seed differs" in result.stderr


@pytest.mark.parametrize("study", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_the_shipped_studies_are_valid(study: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["study", str(study), "--dry-run", "--json", "--out", str(tmp_path / "s")]
    )
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    assert record["planned"] and all(p["state"] == "new" for p in record["planned"])


def test_a_checkpoint_past_max_updates_inside_the_last_iteration_is_not_finished(tmp_path: Path) -> None:
    """Iterations of 15 and 25 updates with max_updates 20: the run ends at 40; its checkpoint at 30
    (checkpoint_every 10) is past max_updates but inside the last iteration."""
    from cacto_cli.study.runs import FINISHED, plan_runs, train_run

    path = write_study(tmp_path, seeds=[0], set=[*TINY_TOY, "training.max_updates=20"])
    spec = load_study(path)
    sl = [v for v in spec.variants if v.name == "SL"]
    (run,) = plan_runs(spec, sl)
    train_run(run, 1, Reporter(quiet=True))
    (done,) = plan_runs(spec, sl)
    assert (done.state, done.updates) == (FINISHED, 40)
    (run.path / "checkpoints" / "0000040.h5").unlink()
    (inside,) = plan_runs(spec, sl)
    assert (inside.state, inside.updates) == (PARTIAL, 30)
