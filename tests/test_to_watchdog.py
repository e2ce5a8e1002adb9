"""`to.watchdog`: the solver's watchdog, whose unchecked full steps sent a new plugin's fatrop solves
to iterates from which they never returned; off, such a solve ends by itself with a status."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fake_plugins import ACROBOT_SOURCE, write_distribution

from cacto_cli import plugins
from cacto_cli.config import load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.settings import to_settings
from cacto_cli.to import statuses
from cacto_cli.to.engine import TIMEOUT_STATUS, TrajectoryOptimizer
from cacto_cli.to.nlp import solver_options

# The acrobot's tiny training of tests/test_to_log.py, seed 6: phase 1's naive solve from this
# state over 58 steps took two watchdog steps (controls ~1e5 × control_max) and then never returned.
HANGING_X0 = [-2.8394751945374326, -1.8382133040260147, 2.798925048761695, -0.5400415067597537]
HANGING_HORIZON = 58


@pytest.fixture
def acrobot(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[OptimalControlProblem]:
    root = write_distribution(
        tmp_path / "acrobot", ACROBOT_SOURCE, dist="acrobot", module="acrobot_plugin", entry_name="acrobot"
    )
    monkeypatch.syspath_prepend(str(root))
    plugins.clear_registry_cache()
    config = tmp_path / "acrobot.yaml"
    config.write_text("system:\n  name: acrobot\ncost:\n  name: tip_up\n")
    try:
        loaded = load_config(str(config))
        yield OptimalControlProblem(loaded.system, loaded.cost)
    finally:
        plugins.clear_registry_cache()
        sys.modules.pop("acrobot_plugin", None)


def test_the_acrobots_never_returning_solve_ends_by_itself_with_the_watchdog_off(
    acrobot: OptimalControlProblem,
) -> None:
    x0 = np.array(HANGING_X0)
    off = TrajectoryOptimizer(acrobot, {"watchdog": False, "max_seconds": 30}).solve(x0, HANGING_HORIZON)
    assert off.status != TIMEOUT_STATUS and off.status in statuses.STATUSES
    assert off.iterations > 0 and off.wall_time < 30
    # The watchdog on (the solvers' default): the same solve runs into the limit, here 2 s.
    on = TrajectoryOptimizer(acrobot, {"watchdog": True, "max_seconds": 2}).solve(x0, HANGING_HORIZON)
    assert on.status == TIMEOUT_STATUS and not on.success


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_the_watchdog_is_off_by_default_and_on_passes_nothing(
    acrobot: OptimalControlProblem, solver: str
) -> None:
    def options(**to: object) -> dict[str, object]:
        built = solver_options(acrobot, to_settings({"solver": solver, **to}), 10, False, expand=True)
        return built[solver]

    assert options(watchdog=False)["watchdog_shortened_iter_trigger"] == 0
    assert options()["watchdog_shortened_iter_trigger"] == 0  # off unless a config turns it on
    # On, the solver keeps its own default: the options of runs made before the setting existed.
    assert "watchdog_shortened_iter_trigger" not in options(watchdog=True)


def test_the_benchmark_compares_a_shipped_configuration_with_the_watchdog_on_and_off() -> None:
    repo = Path(__file__).resolve().parents[1]
    script = repo / "examples" / "benchmarks" / "new_plugin_to.py"
    config = repo / "plugins" / "double_integrator.yaml"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")])}
    args = [sys.executable, str(script), "--compare", str(config), "--count", "2", "--horizon", "20"]
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].endswith("2 naive solves, H = 20, to.max_seconds=30; watchdog on | off")
    assert sum(" | Solve_Succeeded " in line for line in lines) == 2  # the DI solves either way
    assert lines[-1].startswith("same status 2/2, ")
