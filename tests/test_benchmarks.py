"""examples/benchmarks/robot_to.py on the double integrator: its table, and costs that ``cacto solve``
reproduces for the same seeded initial states (crocoddyl's part needs its own venv: not tested)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cacto_cli.app import app

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "examples" / "benchmarks" / "robot_to.py"
DI = REPO / "plugins" / "double_integrator.yaml"
COLUMNS = ["method", "solver", "state", "solve_s", "iters", "cost", "status", "max|u|/u_max"]
HARD = "to.control_bounds=hard"


def run_script(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=600
    )


def cacto_solve(x0: np.ndarray, *overrides: str) -> dict:
    sets = [item for key in overrides for item in ("--set", key)]
    result = CliRunner().invoke(
        app, ["solve", str(DI), "--x0", ",".join(repr(float(v)) for v in x0), "--json", *sets]
    )
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def di_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, dict]:
    figures = tmp_path_factory.mktemp("bench") / "figures.json"
    out = run_script(
        "--systems", "double_integrator", "--states", "2", "--variants", "configured", HARD,
        "--json", str(figures),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return out.stdout, json.loads(figures.read_text())


def table_rows(stdout: str) -> list[list[str]]:
    """The per-state rows of the system's table (between its header and the summary's header)."""
    lines = stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:2] == ["method", "solver"])
    assert lines[start].split() == COLUMNS
    rows = []
    for line in lines[start + 1 :]:
        if line.startswith("method"):
            break
        rows.append(line.split())
    return rows


def test_table_has_every_method_and_state(di_run: tuple[str, dict]) -> None:
    stdout, _ = di_run
    rows = table_rows(stdout)
    # "ipopt (same NLP)" splits into three words; the other labels are one.
    labels = [" ".join(row[: len(row) - 7]) for row in rows]
    assert labels == ["configured"] * 2 + [HARD] * 2 + ["ipopt (same NLP)"] * 2
    assert [row[-7] for row in rows] == ["fatrop"] * 4 + ["ipopt"] * 2
    assert [int(row[-6]) for row in rows] == [0, 1] * 3
    assert "against configured" in stdout and "crocoddyl" not in stdout.lower()
    assert "double_integrator [configured, fatrop]: solved" in stdout
    assert "vs ipopt (same NLP) (" in stdout


def test_costs_and_limits_match_cacto_solve(di_run: tuple[str, dict]) -> None:
    stdout, figures = di_run
    # The DI's sampling box, as in plugins/double_integrator.yaml.
    box = np.array([15.0, 15.0, 6.0, 6.0])
    states = np.random.default_rng(0).uniform(-box, box, (2, 4))
    rows = table_rows(stdout)
    for label, overrides, offset in (("configured", (), 0), (HARD, (HARD,), 2)):
        measured = figures["results"]["double_integrator"][label]["solves"]
        for k, x0 in enumerate(states):
            solved = cacto_solve(x0, *overrides)
            printed = float(rows[offset + k][-3])
            assert printed == pytest.approx(solved["total_cost"], rel=1e-8)
            assert measured[k]["cost"] == pytest.approx(solved["total_cost"], rel=1e-10)
            assert measured[k]["status"] == solved["status"] == rows[offset + k][-2]
            ratio = float(np.max(np.abs(np.asarray(solved["controls"])) / 2.0))  # u_max = 2
            assert float(rows[offset + k][-1]) == pytest.approx(ratio, abs=1e-3)
    hard = figures["results"]["double_integrator"][HARD]["solves"]
    assert all(s["u_ratio"] <= 1 + 1e-6 for s in hard)  # hard bounds hold at every node


def test_bad_variant_is_one_line_and_exit_2() -> None:
    out = run_script("--systems", "double_integrator", "--states", "1", "--variants", "to.bogus=1")
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1].endswith("double_integrator.yaml: to.bogus: unknown key")
    assert "Traceback" not in out.stderr
