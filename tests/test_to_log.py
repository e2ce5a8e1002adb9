"""Every failure explained: the per-problem TO log of training (to_problems.jsonl), the phase's
summary line, --verbose's line per failure, the executor's on_result callback (local and Ray), the
solver statuses in sentences (the docs' table included), and ``cacto solve --from-log``."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fake_plugins import ACROBOT_SOURCE, write_distribution
from tiny_runs import TINY_ACROBOT, TINY_TOY
from typer.testing import CliRunner

from cacto_cli import plugins
from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.learning.metrics import MetricsLog
from cacto_cli.learning.reporting import Reporter
from cacto_cli.to import engine, statuses
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.ray_pool import RayPool, ray_module
from cacto_cli.to.runner import TOPool
from cacto_cli.to.tasks import DIVERGED_STATUS, TIMEOUT_STATUS, OCPTask

REPO = Path(__file__).resolve().parents[1]
TOY = str(REPO / "plugins" / "single_integrator_1d.yaml")
FAIL_ABOVE, STALL_ABOVE = 0.5, 3.0
# Phase 1 (naive): x0 > 3 times out, 0.5 < x0 <= 3 fails. Phase 2 (the policy's warm starts): every
# problem fails first (the same two, and the warm-started ones below 0.5) and falls back to naive,
# which solves those below 0.5 and fails the others again.
FAULTS = f"fail_x0_above={FAIL_ABOVE};stall_x0_above={STALL_ABOVE};fail_warm_x0_below={FAIL_ABOVE}"
OVERRIDES = [*TINY_TOY, "to.max_seconds=1.5"]
E_UPDATE = 6  # TINY_TOY's training.e_update
VERBOSE_LINE = re.compile(r"^TO phase (\d+): episode (\d+) (\S+) after [\d.]+ s from x0 = \[", re.M)


def _no_nan(text: str) -> Any:
    raise ValueError(f"not JSON: {text}")


def read_log(path: Path) -> list[dict[str, Any]]:
    """The log's lines, refusing NaN and Infinity (JSON has neither)."""
    return [json.loads(line, parse_constant=_no_nan) for line in path.read_text().splitlines()]


def train_args(run: Path, *extra: str) -> list[str]:
    args = ["train", TOY, "--run-dir", str(run), "--seed", "3", *extra]
    for option in OVERRIDES:
        args += ["--set", option]
    return args


def iteration_rows(run: Path) -> dict[int, dict[str, Any]]:
    rows = MetricsLog(run / "metrics.jsonl").read()
    return {int(r["iteration"]): r for r in rows if r.get("type") == "iteration"}


def timeouts(entries: list[dict[str, Any]]) -> int:
    """Attempts that ran past the limit: a fallback's first attempt counts as well."""
    return sum((e["status"] == TIMEOUT_STATUS) + (e["first_status"] == TIMEOUT_STATUS) for e in entries)


# --- training ---------------------------------------------------------------------------------------


def test_training_logs_every_failed_problem_and_verbose_prints_each(
    tmp_path: Path, faults: Callable[[str], None]
) -> None:
    faults(FAULTS)
    run = tmp_path / "run"
    out = CliRunner().invoke(app, train_args(run, "--verbose"))
    assert out.exit_code == 0, out.output
    log = run / "to_problems.jsonl"
    entries = read_log(log)
    rows = iteration_rows(run)
    assert sorted(rows) == [1, 2]
    for iteration, row in rows.items():
        mine = [e for e in entries if e["iteration"] == iteration]
        assert all(e["stage"] == "phase" and e["phase"] == f"TO phase {iteration}" for e in mine)
        assert sum(not e["stored"] for e in mine) == row["to_failures_iteration"]
        assert sum(e["fallback"] for e in mine) == row["to_fallbacks"]
        assert timeouts(mine) == row["to_timeouts"]
    first = [e for e in entries if e["iteration"] == 1]
    second = [e for e in entries if e["iteration"] == 2]
    assert first and timeouts(first) >= 1  # the seed draws one state past 3
    # Phase 1: exactly the naive solves the faults fail, with the status each fault gives.
    for e in first:
        x = e["x0"][0]
        assert x > FAIL_ABOVE and e["warm_start"] == "naive" and e["checkpoint"] is None
        assert e["status"] == (TIMEOUT_STATUS if x > STALL_ABOVE else "Forced_Failure")
        assert not e["fallback"] and e["first_status"] is None
    # Phase 2: every problem failed from the policy's warm start, so every episode is logged once.
    assert sorted(e["episode"] for e in second) == list(range(E_UPDATE))
    for e in second:
        x = e["x0"][0]
        assert e["warm_start"] == "policy" and e["fallback"] and e["checkpoint"] == 15
        assert e["first_status"] == (TIMEOUT_STATUS if x > STALL_ABOVE else "Forced_Failure")
        assert e["stored"] == (x < FAIL_ABOVE)
        assert e["status"] == ("Solve_Succeeded" if x < FAIL_ABOVE else e["first_status"])
        assert e["first_status_text"] == statuses.describe(e["first_status"])
    for number, e in enumerate(entries, start=1):
        assert e["t0_step"] + e["horizon"] == 20 and len(e["x0"]) == 1
        assert e["status_text"] == statuses.describe(e["status"])
        assert (e["max_iter"], e["max_seconds"]) == (500, 1.5)  # the phase's limits
        assert e["reproduce"] == f"cacto solve --from-log {log}:{number}"
        if e["status"] == TIMEOUT_STATUS:
            assert e["cost"] is None and "to.max_seconds = 1.5 s" in e["message"]
    # --verbose: one line per failed attempt, as it happened; a summary line per phase.
    printed = VERBOSE_LINE.findall(out.output)
    expected = [(str(e["iteration"]), str(e["episode"]), e["first_status"]) for e in second]
    expected += [(str(e["iteration"]), str(e["episode"]), e["status"]) for e in entries if not e["stored"]]
    assert sorted(printed) == sorted(expected)
    assert f"TO phase 1: {len(first)} problem" in out.output and f"logged in {log}" in out.output
    assert f"TO phase 2: {len(second)} problems logged in {log}" in out.output
    assert "slowest: 1.50 s timeout from x0 = [" in out.output
    failed = sum(not e["stored"] for e in entries)
    assert f"TO episodes ({failed} failed, listed in {log}); run directory" in out.output

    # cacto solve --from-log solves the logged problem again: the same status, cost and iterations.
    naive = next(
        i for i, e in enumerate(entries, 1) if e["status"] == "Forced_Failure" and e["iteration"] == 1
    )
    solved = CliRunner().invoke(app, ["solve", "--from-log", f"{log}:{naive}", "--json"])
    assert solved.exit_code == 0, solved.output
    got = json.loads(solved.stdout)
    logged = entries[naive - 1]
    assert got["status"] == "Forced_Failure" and got["x0"] == logged["x0"]
    assert got["iterations"] == logged["iterations"]
    assert got["total_cost"] == pytest.approx(logged["cost"], rel=1e-9)
    assert got["from_log"]["status"] == "Forced_Failure" and got["from_log"]["warm_start"] == "naive"
    # A fallback's first attempt, from the policy of checkpoint 15 rolled out again.
    warm = next(i for i, e in enumerate(entries, 1) if e["iteration"] == 2 and e["stored"])
    text = CliRunner().invoke(app, ["solve", "--from-log", f"{log}:{warm}"])
    assert text.exit_code == 0, text.output
    assert "status      Forced_Failure" in text.output
    assert "(TO phase 2, episode" in text.output and "policy warm start)" in text.output
    again = CliRunner().invoke(app, ["solve", "--from-log", f"{log}:{warm}", "--json"])
    record = json.loads(again.stdout)
    assert record["from_log"]["warm_start"] == "policy"
    assert record["total_cost"] == pytest.approx(entries[warm - 1]["first_cost"], rel=1e-6)
    # --naive: the fallback's attempt, from the naive warm start, which solved it.
    assert entries[warm - 1]["reproduce_fallback"] == f"cacto solve --from-log {log}:{warm} --naive"
    second_try = CliRunner().invoke(app, ["solve", "--from-log", f"{log}:{warm}", "--naive", "--json"])
    fallback = json.loads(second_try.stdout)
    assert fallback["status"] == "Solve_Succeeded" and fallback["from_log"]["status"] == "Solve_Succeeded"
    assert fallback["total_cost"] == pytest.approx(entries[warm - 1]["cost"], rel=1e-9)
    # A run directory as CONFIG: its configuration, with solver settings changed by --set only.
    x0 = "-1.0"  # no fault below 0.5 from the naive warm start
    limited = CliRunner().invoke(app, ["solve", str(run), "--x0", x0, "--set", "to.max_iter=1", "--json"])
    assert limited.exit_code == 0, limited.output
    assert json.loads(limited.stdout)["status"] == "Maximum_Iterations_Exceeded"
    refused = CliRunner().invoke(app, ["solve", str(run), "--x0", x0, "--set", "training.k_s=1"])
    assert (
        refused.exit_code == 2 and "training.k_s: a run directory's configuration is fixed" in refused.output
    )


def test_a_phase_redone_on_resume_is_logged_once(tmp_path: Path, faults: Callable[[str], None]) -> None:
    faults(FAULTS)
    run = tmp_path / "run"
    # Killed at the first checkpoint after phase 2 was logged (update 20): the resume restarts from
    # checkpoint 15, which does not hold phase 2, and solves it again.
    env = {**os.environ, "CACTO_CRASH_AT": "buffer:3"}
    killed = subprocess.run(
        [sys.executable, "-m", "cacto_cli", *train_args(run)], env=env, capture_output=True, text=True
    )
    assert killed.returncode == -9, killed.stderr
    before = read_log(run / "to_problems.jsonl")
    assert sorted(e["episode"] for e in before if e["iteration"] == 2) == list(range(E_UPDATE))
    outcome = start_training(None, resume=run, reporter=Reporter(quiet=True))
    assert outcome.finished
    after = read_log(run / "to_problems.jsonl")
    keys = [(e["iteration"], e["stage"], e["episode"]) for e in after]
    assert len(keys) == len(set(keys))  # no line twice

    def timeless(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in e.items() if "seconds" not in k} for e in entries]

    assert timeless(after) == timeless(before)  # the redone phase logged as the first time


def test_a_phase_log_names_challenger_failures_by_episode_and_writes_no_nan(tmp_path: Path) -> None:
    from cacto_cli.learning import to_log

    def result(status: str, seconds: float, success: bool = False) -> SolveResult:
        return SolveResult(
            x_init=np.zeros(1), horizon=20, states=np.zeros((21, 1)), controls=np.zeros((20, 1)),
            node_costs=np.zeros(21), total_cost=-1.0 if success else math.nan, success=success,
            status=status, iterations=3, wall_time=seconds, message=f"solver returned {status}",
            value_gradient=np.zeros((21, 1)) if success else None,
        )  # fmt: skip

    said: list[str] = []
    log = to_log.PhaseLog(3, "TO phase 3", "policy", 40, said.append)
    tasks = [OCPTask(np.array([float(x)]), 20, t0_step=0) for x in (-1.0, 2.0, 4.0)]
    challengers = [tasks[0].naive(), tasks[2].naive()]  # episodes 0 and 2 challenged
    callback = log.callback(challengers, to_log.CHALLENGER_STAGE, [0, 2])
    results = [result("Solve_Succeeded", 0.1, True), result("fatrop_return_flag_4", 2.5)]
    for number, r in enumerate(results):
        callback(number, r, True)
    log.add_challenger(challengers, results, [0, 2])
    (entry,) = log.entries
    assert (entry["episode"], entry["x0"], entry["stage"]) == (2, [4.0], "naive challenger")
    assert entry["warm_start"] == "naive" and entry["checkpoint"] is None and entry["cost"] is None
    assert said == [
        "TO phase 3, naive challenger: episode 2 fatrop_return_flag_4 after 2.50 s from x0 = [4]: "
        + statuses.describe("fatrop_return_flag_4").rstrip(".")
    ]
    path = tmp_path / "to_problems.jsonl"
    to_log.write_phase(path, log)
    assert read_log(path)[0]["reproduce"] == f"cacto solve --from-log {path}:1"
    assert log.summary(path) == (
        f"TO phase 3: 1 problem logged in {path} (fatrop_return_flag_4 × 1); slowest: "
        "2.50 s fatrop_return_flag_4 from x0 = [4]; 0.10 s Solve_Succeeded from x0 = [-1]"
    )
    to_log.truncate_to_checkpoint(path, 2)  # a checkpoint before phase 3: its line goes
    assert path.read_text() == ""


def test_a_new_plugins_real_failures_are_each_logged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No injected faults: an acrobot written as a user would (fake_plugins.ACROBOT_SOURCE) fails in
    its own ways, and the log holds every failure, fallback and timeout the metrics count."""
    root = write_distribution(
        tmp_path / "acrobot", ACROBOT_SOURCE, dist="acrobot", module="acrobot_plugin", entry_name="acrobot"
    )
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    plugins.clear_registry_cache()
    config = tmp_path / "acrobot.yaml"
    config.write_text("system:\n  name: acrobot\ncost:\n  name: tip_up\n")
    run = tmp_path / "run"
    overrides = [
        *TINY_ACROBOT,
        "to.max_seconds=3",
        "to.watchdog=true",  # the solvers' default, with which one of its solves never returns
    ]
    try:
        start_training(config, run, seed=6, overrides=overrides, reporter=Reporter(quiet=True))
    finally:
        plugins.clear_registry_cache()
        sys.modules.pop("acrobot_plugin", None)
    entries = read_log(run / "to_problems.jsonl")
    rows = iteration_rows(run)
    for iteration, row in rows.items():
        mine = [e for e in entries if e["iteration"] == iteration]
        assert sum(not e["stored"] for e in mine) == row["to_failures_iteration"]
        assert sum(e["fallback"] for e in mine) == row["to_fallbacks"]
        assert sum(e["first_status"] == DIVERGED_STATUS for e in mine) == row["to_diverged_warm_starts"]
        assert timeouts(mine) == row["to_timeouts"]
    # Seed 6 draws, for the naive first phase, a state whose solve never returns and one where
    # fatrop's line search fails.
    assert {e["status"] for e in entries if e["iteration"] == 1} == {"fatrop_return_flag_4", TIMEOUT_STATUS}
    assert all(e["status"] in statuses.STATUSES for e in entries)  # each explained


# --- the executor's per-result callback --------------------------------------------------------------


def _toy_tasks() -> list[OCPTask]:
    x0 = np.array([-2.0])
    diverged = OCPTask(x0, 20, np.full((21, 1), 1e6), np.zeros((20, 1)), point=1)
    return [OCPTask(np.array([1.0]), 20, point=0), diverged]


def _calls(pool: Any) -> tuple[list[tuple[int, str, bool]], list[SolveResult], list[SolveResult]]:
    calls: list[tuple[int, str, bool]] = []
    finals: list[SolveResult] = []

    def on_result(index: int, result: SolveResult, final: bool) -> None:
        calls.append((index, result.status, final))
        if final:
            finals.append(result)

    with pool:
        results = pool.solve_all(_toy_tasks(), fallback=True, on_result=on_result)
    return calls, finals, results


def _check_calls(calls: list[tuple[int, str, bool]], finals: list[SolveResult], results: list[Any]) -> None:
    # The diverged warm start: refused (not final, its fallback queued), then solved from naive.
    assert sorted(calls) == [
        (0, "Solve_Succeeded", True),
        (1, DIVERGED_STATUS, False),
        (1, "Solve_Succeeded", True),
    ]
    assert sorted(id(r) for r in finals) == sorted(id(r) for r in results)  # the very results returned
    assert results[1].fallback and results[1].first_status == DIVERGED_STATUS


def test_on_result_reports_every_attempt_on_the_local_pool() -> None:
    spec = load_config(TOY, ["task.horizon=20"]).problem_spec
    _check_calls(*_calls(TOPool(spec, 1, progress="off")))


def test_on_result_reports_every_attempt_on_ray() -> None:
    ray = ray_module()
    if ray is None:
        pytest.skip("Ray is not installed")
    if ray.is_initialized():
        pytest.skip("this process is connected to a Ray already")
    spec = load_config(TOY, ["task.horizon=20"]).problem_spec
    _check_calls(*_calls(RayPool(spec, 1, progress="off")))


# --- statuses in sentences ---------------------------------------------------------------------------


def _status_literals(path: Path) -> set[str]:
    """The status names a module spells out (Capitalised_Words_With_Underscores)."""
    return set(re.findall(r"\"([A-Z][a-z]+(?:_[A-Za-z]+)+)\"", path.read_text()))


def test_every_status_the_engine_and_the_pools_return_has_a_sentence() -> None:
    returned = {engine.TIMEOUT_STATUS, *engine.IPOPT_SUCCESS, *engine.FATROP_STATUS.values()}
    for path in (REPO / "cacto_cli" / "to").glob("*.py"):
        if path.name != "statuses.py":
            returned |= _status_literals(path)
    returned -= {engine.IPOPT_TIMEOUT}  # reported as timeout
    # fatrop's flags the engine does not name itself (1 below max_iter, 3-6, none).
    returned |= {f"{statuses.FATROP_FLAG_PREFIX}{flag}" for flag in (-1, 1, 3, 4, 5, 6)}
    missing = sorted(returned - set(statuses.STATUSES))
    assert missing == []
    assert "Invalid_Warm_Start" in returned and "Error_In_Evaluation" in returned
    assert "line search" in statuses.describe("fatrop_return_flag_4")
    assert "flag 9" in statuses.describe("fatrop_return_flag_9")  # an unknown one still reads


def test_the_docs_table_is_the_modules() -> None:
    text = (REPO / "docs" / "robust-to.md").read_text()
    assert statuses.markdown_table() in text


# --- bad --from-log input ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("{run}/to_problems.jsonl", "expected LOG:LINE"),
        ("{run}/missing.jsonl:1", "no such file"),
        ("{run}/to_problems.jsonl:0", "has 2 lines, no line 0"),
        ("{run}/to_problems.jsonl:3", "has 2 lines, no line 3"),
        ("{run}/to_problems.jsonl:1", "line 1 is not JSON"),
        ("{run}/to_problems.jsonl:2", "line 2 is not a logged TO problem (no x0, t0_step"),
        ("{plain}/log.jsonl:1", "is not a run directory"),
    ],
)
def test_bad_from_log_input_is_one_line_exit_2(tmp_path: Path, spec: str, says: str) -> None:
    run, plain = tmp_path / "run", tmp_path / "plain"
    run.mkdir()
    plain.mkdir()
    (run / "config.yaml").write_text(Path(TOY).read_text())
    (run / "to_problems.jsonl").write_text('{"x0": [1.0\n{"status": "timeout"}\n')
    entry = {"x0": [1.0], "t0_step": 0, "horizon": 20, "warm_start": "naive", "status": "timeout"}
    (plain / "log.jsonl").write_text(json.dumps(entry) + "\n")
    out = CliRunner().invoke(app, ["solve", "--from-log", spec.format(run=run, plain=plain)])
    assert out.exit_code == 2, out.output
    errors = [line for line in out.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and says in errors[0] and "Traceback" not in out.output


def test_from_log_solves_with_the_logged_phases_measured_limits(tmp_path: Path) -> None:
    from cacto_cli.commands.solve import phase_limit_overrides
    from cacto_cli.run_dir import RunDir

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(Path(TOY).read_text().replace("max_iter: 500", "max_iter: auto"))
    entry = {"max_iter": 37, "max_seconds": 2.5}
    # Only the auto limit takes the phase's value; an explicit one, or one the command sets, stays.
    assert phase_limit_overrides(RunDir.open(run), entry, []) == ["to.max_iter=37"]
    assert phase_limit_overrides(RunDir.open(run), entry, ["to.max_iter=9"]) == []


def test_from_log_with_a_config_or_x0_is_refused() -> None:
    out = CliRunner().invoke(app, ["solve", TOY, "--from-log", "run/to_problems.jsonl:1"])
    assert out.exit_code == 2 and "drop CONFIG, --x0 and --t0" in out.output
    out = CliRunner().invoke(app, ["solve"])
    assert out.exit_code == 2 and "or --from-log LOG:LINE" in out.output
    out = CliRunner().invoke(app, ["solve", TOY, "--x0", "1", "--naive"])
    assert out.exit_code == 2 and "--naive goes with --from-log" in out.output
