"""``cacto solve``: output, JSON, plot, and one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.solve import solve_from_config
from cacto_cli.errors import UserInputError

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
DI = str(PLUGINS / "double_integrator.yaml")
SHORT = ["--set", "task.horizon=40"]


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def test_solve_prints_cost_status_iterations_time_and_value_gradient() -> None:
    result = invoke("solve", DI, "--x0", "10,0,0,0", *SHORT)
    assert result.exit_code == 0, result.output
    for label in ("total cost", "status", "iterations", "time", "V_x(0)"):
        assert label in result.stdout
    assert "Solve_Succeeded" in result.stdout or "Acceptable" in result.stdout


def test_solve_json_and_negative_components() -> None:
    result = invoke("solve", DI, "--x0", "-10,8,-1,0", "--t0", "0.5", "--json", *SHORT)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["success"] and out["horizon"] == 30 and out["x0"] == [-10.0, 8.0, -1.0, 0.0]
    assert len(out["value_gradient_0"]) == 4
    assert len(out["states"]) == 31 and len(out["controls"]) == 30
    assert out["total_cost"] == pytest.approx(sum(out["node_costs"]), rel=1e-12)


def test_solve_plot(tmp_path: Path) -> None:
    target = tmp_path / "trajectory.png"
    result = invoke(
        "solve", str(PLUGINS / "dubins.yaml"), "--x0", "10,2,0,0,0", "--plot", str(target), *SHORT
    )
    assert result.exit_code == 0, result.output
    assert target.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--x0", "1,2,3"], "--x0: expected 4 comma-separated numbers (x, y, vx, vy), got 3"),
        (["--x0", "1,2,three,4"], "--x0: vx = 'three' is not a number"),
        (["--x0", "1,2,nan,4"], "--x0: vx must be finite"),
        (["--x0", "1,2,0,0", "--t0", "0.07"], "--t0: 0.07 s is not on the time grid"),
        (["--x0", "1,2,0,0", "--t0", "2"], "--t0: must lie in [0, 1.95]"),
        (["--x0", "1,2,0,0", "--t0", "-0.05"], "--t0: must lie in"),
        (["--x0", "1,2,0,0", "--set", "to.solver=snopt"], "to.solver"),
    ],
)
def test_bad_input_exits_2_with_one_line(args: list[str], needle: str) -> None:
    result = invoke("solve", DI, *args, *SHORT)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert "Traceback" not in result.output


def test_solve_not_converged_reports_status_and_exits_0() -> None:
    result = invoke("solve", DI, "--x0", "12,2,0,0", "--set", "to.max_iter=2", "--json", *SHORT)
    assert result.exit_code == 0
    out = json.loads(result.stdout)
    assert not out["success"] and out["status"] == "Maximum_Iterations_Exceeded"
    assert out["value_gradient_0"] is None and "did not converge" in result.stderr


def test_solve_from_config_plain_function() -> None:
    out = solve_from_config(DI, [5.0, 1.0, 0.0, 0.0], overrides=["task.horizon=20"])
    assert out["success"] and np.isfinite(out["total_cost"])
    with pytest.raises(UserInputError, match="--x0"):
        solve_from_config(DI, "1,2", overrides=["task.horizon=20"])


def test_plot_of_a_failed_solve_with_nan_states_is_written(tmp_path: Path) -> None:
    """A timed-out or failed solve returns NaN states; the plot covers the finite part."""
    from cacto_cli.config import load_config
    from cacto_cli.evaluation.figures import plot_trajectory

    loaded = load_config(PLUGINS / "quickstart.yaml")
    states = np.full((61, 4), np.nan)
    states[:5] = [[10.0 - k, 0.0, 0.0, 0.0] for k in range(5)]
    for label, data in (("partly", states), ("all", np.full((61, 4), np.nan))):
        target = plot_trajectory(loaded, data, tmp_path / f"{label}.png")
        assert Path(target).read_bytes()[:4] == b"\x89PNG"
