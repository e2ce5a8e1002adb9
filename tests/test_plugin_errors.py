"""A plugin function that raises inside CasADi, or Python's math on a CasADi symbol: one line naming
the plugin and the cause, exit 2, and no foreign traceback text on stderr."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fake_plugins import write_distribution

REPO = Path(__file__).resolve().parents[1]

BAD_PLUGINS = """
import math
import casadi as ca
from cacto_cli import hookimpl
from cacto_cli.contracts import Dynamics, SystemPlugin

TASK = {"dt": 0.1, "horizon": 10, "sampling_low": [-1.0, -1.0], "sampling_high": [1.0, 1.0],
        "control_max": [1.0]}


class Boom(ca.Callback):
    def __init__(self):
        ca.Callback.__init__(self)
        self.construct("boom", {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(2, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(2, 1)

    def eval(self, args):
        raise RuntimeError("the model exploded")


KEEP = []  # a Callback must outlive the functions that call it


def build_boom(options):
    KEEP.append(Boom())
    x, u, dt = ca.MX.sym("x", 2), ca.MX.sym("u", 1), ca.MX.sym("dt")
    x_next = x + dt * KEEP[-1](x) + ca.vertcat(0, dt * u)
    return Dynamics(state_names=("p", "v"), control_names=("f",),
                    discrete=ca.Function("f", [x, u, dt], [x_next]), end_effector=ca.Function("e", [x], [x]))


def build_mathsin(options):
    x, u, dt = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("dt")
    x_next = ca.vertcat(x[0] + dt * x[1], x[1] + dt * (u[0] - math.sin(x[0])))
    return Dynamics(state_names=("p", "v"), control_names=("f",),
                    discrete=ca.Function("f", [x, u, dt], [x_next]), end_effector=ca.Function("e", [x], [x]))


@hookimpl
def cacto_register_systems():
    return [SystemPlugin("boom", "raises in CasADi", {}, build_boom, task_defaults=TASK),
            SystemPlugin("mathsin", "math.sin on a symbol", {}, build_mathsin, task_defaults=TASK)]
"""

# What CasADi and Python print around a failing Callback, none of which may reach the user.
FOREIGN = ("Traceback", "casadi", ".cpp", "swig", "Input 0")


@pytest.fixture
def plugin_env(tmp_path: Path) -> dict[str, str]:
    root = write_distribution(
        tmp_path / "dist", BAD_PLUGINS, dist="badplug_dist", module="badplug", entry_name="badplug"
    )
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), str(REPO)]), "OMP_NUM_THREADS": "1"}


def cacto(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cacto_cli", *args], env=env, capture_output=True, text=True, timeout=300
    )


def config(tmp_path: Path, system: str) -> str:
    path = tmp_path / f"{system}.yaml"
    path.write_text(f"system:\n  name: {system}\ncost:\n  name: three_minima\n")
    return str(path)


def test_a_callback_that_raises_is_one_line_for_systems_and_train(
    tmp_path: Path, plugin_env: dict[str, str]
) -> None:
    listing = cacto(plugin_env, "systems")
    assert listing.returncode == 0 and "boom" in listing.stdout
    assert not any(text in listing.stderr for text in FOREIGN), listing.stderr
    shown = cacto(plugin_env, "systems", "boom")
    assert shown.returncode == 2 and "the model exploded" in shown.stderr
    run = tmp_path / "run"
    trained = cacto(plugin_env, "train", config(tmp_path, "boom"), "--run-dir", str(run))
    assert trained.returncode == 2, trained.stderr
    lines = trained.stderr.strip().splitlines()
    assert len(lines) == 1 and "system 'boom'" in lines[0] and "dynamics raised" in lines[0]
    assert "the model exploded" in lines[0] and not any(text in trained.stderr for text in FOREIGN[:4])
    assert not run.exists()


def test_math_on_a_casadi_symbol_is_named_as_the_cause(tmp_path: Path, plugin_env: dict[str, str]) -> None:
    trained = cacto(plugin_env, "train", config(tmp_path, "mathsin"), "--run-dir", str(tmp_path / "run"))
    assert trained.returncode == 2
    lines = trained.stderr.strip().splitlines()
    assert len(lines) == 1 and "system 'mathsin'" in lines[0] and "Python's math module" in lines[0]


def test_the_hint_is_given_only_for_nan_constants() -> None:
    import math

    import casadi as ca

    from cacto_cli.plugin_probe import ProbeError, error_text, evaluate, holds_nan_constant

    x = ca.SX.sym("x")
    assert holds_nan_constant(ca.Function("f", [x], [math.sin(x) + x]))  # type: ignore[arg-type]
    assert not holds_nan_constant(ca.Function("f", [x], [ca.log(x)]))  # NaN at x < 0 only: no hint
    assert np_isnan(evaluate(ca.Function("f", [x], [ca.log(x)]), -1.0))
    with pytest.raises(ProbeError, match=r"^expected 1 arguments"):
        evaluate(lambda *a: (_ for _ in ()).throw(ValueError("expected 1 arguments")), 0.0)
    assert (
        error_text(RuntimeError(".../core/f.cpp:12: Failed for f:\n/work/x.cxx:4: own words")) == "own words"
    )


def np_isnan(values: object) -> bool:
    import numpy as np

    return bool(np.isnan(np.asarray(values)).all())
