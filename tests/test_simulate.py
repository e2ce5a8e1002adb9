"""`cacto simulate`: closed loop in the three modes, from a run and from its ONNX export."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import ONE_ITERATION as TINY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.evaluation.warm_starts import PolicyWarmStart
from cacto_cli.learning.reporting import Reporter
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.run_dir import RunDir
from cacto_cli.to.executor import make_executor
from cacto_cli.to.runner import OCPTask

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
QUIET = Reporter(quiet=True)
SYSTEMS = {"di": ("quickstart.yaml", 16, "10,0,0,0"), "car": ("dubins.yaml", 12, "10,2,3.14,0,0")}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    pytest.importorskip("onnxruntime")
    base = tmp_path_factory.mktemp("simulate_runs")
    out = {}
    for name, (config, horizon, _) in SYSTEMS.items():
        run = base / name
        start_training(
            PLUGINS / config, run, seed=0, overrides=[*TINY, f"task.horizon={horizon}"], reporter=QUIET
        )
        result = CliRunner().invoke(app, ["export", str(run), "--format", "onnx", "--what", "actor"])
        assert result.exit_code == 0, result.output
        out[name] = run
    return out


def _onnx(run: Path) -> Path:
    (found,) = (run / "export").glob("*/actor.onnx")
    return found


def _simulate(args: list[str]) -> dict:
    result = CliRunner().invoke(app, ["simulate", *args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _policy_and_to_costs(run: Path, x0: np.ndarray) -> tuple[float, float]:
    """The noiseless rollout's cost and TO's from it, computed without the simulation code."""
    opened = RunDir.open(run)
    loaded = opened.loaded
    policy = opened.load_policy(opened.select("latest"))
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    horizon = loaded.system.horizon
    warm = PolicyWarmStart(policy.actor, problem, 0, horizon)
    states, controls = warm(x0[None, :])
    with make_executor(loaded.problem_spec, loaded.settings.executor, 1, "off") as pool:
        (solved,) = pool.solve_all([OCPTask(x0, horizon, states[0], controls[0])])
    return float(warm.costs()[0]), float(solved.total_cost)


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_the_three_modes_from_a_run_and_from_its_onnx_file(
    runs: dict[str, Path], tmp_path: Path, name: str
) -> None:
    run = runs[name]
    _, horizon, x0 = SYSTEMS[name]
    rollout_cost, to_cost = _policy_and_to_costs(run, np.array([float(v) for v in x0.split(",")]))
    found = {}
    for mode in ("policy", "to", "mpc"):
        for source, args in (
            ("run", [str(run)]),
            ("onnx", ["--onnx", str(_onnx(run)), "--config", str(run / "config.yaml")]),
        ):
            out = tmp_path / f"{mode}_{source}"
            printed = _simulate([*args, "--x0", x0, "--mode", mode, "--out", str(out)])
            (sim,) = printed["simulations"]
            assert sim["steps"] == horizon and sim["mode"] == mode
            found[mode, source] = sim
            stored = json.loads((out / "simulate.json").read_text())
            assert len(stored["simulations"][0]["per_step"]) == horizon
            with (out / "simulate.csv").open() as handle:
                rows = list(csv.DictReader(handle))
            assert len(rows) == horizon
            # The total is the sum of the per-step running costs and the terminal cost.
            total = sum(float(r["running_cost"]) for r in rows) + sim["terminal_cost"]
            assert total == pytest.approx(sim["total_cost"], rel=1e-12)
    assert found["policy", "run"]["total_cost"] == pytest.approx(rollout_cost, rel=1e-9)
    assert found["policy", "onnx"]["total_cost"] == pytest.approx(rollout_cost, rel=1e-5)
    assert found["policy", "run"]["solves"] == 0
    assert found["to", "run"]["total_cost"] == pytest.approx(to_cost, rel=1e-6)
    assert found["to", "run"]["solves"] == 1
    assert found["mpc", "run"]["solves"] == horizon and found["mpc", "onnx"]["solves"] == horizon
    # Noiseless MPC re-solves the rest of the horizon at every step: never worse than the policy alone.
    assert found["mpc", "run"]["total_cost"] <= found["policy", "run"]["total_cost"] + 1e-6


def test_noise_is_seeded_and_moves_the_trajectory(runs: dict[str, Path], tmp_path: Path) -> None:
    run, (_, _, x0) = runs["di"], SYSTEMS["di"]

    def final(seed: int, noise: float) -> list[float]:
        printed = _simulate([str(run), "--x0", x0, "--noise", str(noise), "--seed", str(seed),
                             "--out", str(tmp_path / f"{seed}_{noise}")])  # fmt: skip
        return printed["simulations"][0]["final_state"]

    assert final(1, 0.3) == final(1, 0.3)
    assert final(1, 0.3) != final(2, 0.3) != final(1, 0.0)


def test_steps_the_mpc_window_and_the_animation(runs: dict[str, Path], tmp_path: Path) -> None:
    iio = pytest.importorskip("imageio.v3")
    run, (_, _, x0) = runs["di"], SYSTEMS["di"]
    args = [str(run), "--x0", x0, "--mode", "mpc", "--steps", "12", "--horizon", "5", "--max-iter", "50"]
    printed = _simulate([*args, "--animate", "--out", str(tmp_path)])
    (sim,) = printed["simulations"]
    assert sim["steps"] == 12 and sim["solves"] == 12 and printed["options"]["mpc_horizon"] == 5
    frames = iio.imread(tmp_path / "simulate.gif", index=None)
    assert frames.shape[0] == 13 and np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum() > 0


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--mode", "lqr"], ("--mode", "lqr")),
        (["--steps", "999"], ("--steps", "999")),
        (["--noise", "-1"], ("--noise",)),
        (["--x0", "1,2"], ("--x0",)),
    ],
)
def test_bad_simulate_options_are_one_line_and_exit_2(
    runs: dict[str, Path], args: list[str], words: tuple
) -> None:
    base = ["--x0", SYSTEMS["di"][2]] if "--x0" not in args else []
    result = CliRunner().invoke(app, ["simulate", str(runs["di"]), *base, *args])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and all(w in result.output for w in words), result.output


def test_an_onnx_file_needs_its_config_and_a_matching_system(runs: dict[str, Path]) -> None:
    car_onnx = str(_onnx(runs["car"]))
    result = CliRunner().invoke(app, ["simulate", "--onnx", car_onnx, "--x0", "1,0,0,0,0"])
    assert result.exit_code == 2 and "--config" in result.output
    di_config = str(runs["di"] / "config.yaml")
    result = CliRunner().invoke(
        app, ["simulate", "--onnx", car_onnx, "--config", di_config, "--x0", "1,0,0,0"]
    )
    assert result.exit_code == 2 and "--onnx" in result.output and "double_integrator" in result.output
    assert "Traceback" not in result.output
