"""Third-party plugins for tests, registered without installing anything.

A directory holds a module and a ``*.dist-info`` folder (METADATA, entry_points.txt with group
``cacto``, RECORD); with the directory on ``sys.path`` (or ``PYTHONPATH`` for a subprocess),
``importlib.metadata`` finds it exactly as it finds an installed wheel. Spawned TO workers get the
parent's ``sys.path``, so they load such a plugin too.
"""

from __future__ import annotations

import textwrap
from pathlib import Path


def write_distribution(
    root: Path,
    source: str | None,
    *,
    dist: str,
    module: str,
    entry_name: str,
    entry_value: str | None = None,
    version: str = "0.1",
) -> Path:
    """Write ``module.py`` (unless ``source`` is None) and its dist-info into ``root``; returns ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    module_file = f"{module}.py"
    if source is not None:
        (root / module_file).write_text(textwrap.dedent(source))
    info = root / f"{dist}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[cacto]\n{entry_name} = {entry_value or module}\n")
    if source is not None:
        (info / "RECORD").write_text(f"{module_file},,\n{info.name}/METADATA,,\n")
    return root


# Faults inside a TO worker, chosen by the environment variable CACTO_TEST_TO_FAULT (inherited by
# the spawned workers; several separated by ";"): "stall" stalls every solve, "stall_x0=V" the solves
# from x_init[0] == V, "stall_x0_above=V" those from x_init[0] > V, "stall_warm" the warm-started
# solves; "fail_warm" makes every warm-started solve fail (solved from the naive warm start, then
# marked failed), "fail_x0_above=V" every solve from x_init[0] > V and "fail_warm_x0_below=V" every
# warm-started one from x_init[0] < V (solved as asked, then marked failed: status Forced_Failure,
# the solver's cost and iterations kept). A stalled solve sleeps inside
# TrajectoryOptimizer.solve, as fatrop spun inside its C code when started from a NaN cost. The patch
# applies only in TO worker processes, never in the test process itself.
TO_FAULTS_SOURCE = """
import multiprocessing
import os
import time

import numpy as np

from cacto_cli import hookimpl
import cacto_cli.to.engine as engine

_solve = engine.TrajectoryOptimizer.solve


def _faulty_solve(self, x_init, horizon, warm_states=None, warm_controls=None, *args, **kwargs):
    warm = warm_states is not None or warm_controls is not None
    first = float(np.asarray(x_init).reshape(-1)[0])
    stall = fail_warm = fail = False
    for fault in os.environ.get("CACTO_TEST_TO_FAULT", "").split(";"):
        name, _, value = fault.partition("=")
        stall = stall or name == "stall" or (name == "stall_warm" and warm)
        stall = stall or (name == "stall_x0" and first == float(value))
        stall = stall or (name == "stall_x0_above" and first > float(value))
        fail_warm = fail_warm or (name == "fail_warm" and warm)
        fail = fail or (name == "fail_x0_above" and first > float(value))
        fail = fail or (name == "fail_warm_x0_below" and warm and first < float(value))
    if stall:
        time.sleep(3600)
    if fail_warm:
        warm_states = warm_controls = None
    result = _solve(self, x_init, horizon, warm_states, warm_controls, *args, **kwargs)
    if fail_warm or fail:
        result.success, result.status, result.message = False, "Forced_Failure", "forced by the test"
    return result


if multiprocessing.current_process().name == "cacto-to-worker":
    engine.TrajectoryOptimizer.solve = _faulty_solve


@hookimpl
def cacto_register_systems():
    return []
"""

# Costs that are NaN for x < -5 (sqrt of a negative number) and finite at the load-time sample point:
# ``sqrt_cost`` pulls towards the origin, ``edge_cost`` towards x = -6, so the solver's trial points
# cross into the NaN region (CasADi then prints a warning per evaluation).
NAN_COST_SOURCE = """
import casadi as ca

from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin


def build_cost(system, options):
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    p = system.end_effector(x)
    running = ca.sqrt(p[0] + 5.0) + ca.sumsqr(p) + 1e-2 * ca.sumsqr(u)
    return Cost(
        name="sqrt_cost",
        running=ca.Function("l", [x, u], [running]),
        terminal=ca.Function("l_T", [x], [ca.sumsqr(p)]),
    )


def build_edge_cost(system, options):
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    p = system.end_effector(x)
    running = ca.sqrt(p[0] + 5.0) + 10 * (p[0] + 6.0) ** 2 + 1e-2 * ca.sumsqr(u)
    return Cost(
        name="edge_cost",
        running=ca.Function("l", [x, u], [running]),
        terminal=ca.Function("l_T", [x], [10 * (p[0] + 6.0) ** 2]),
    )


@hookimpl
def cacto_register_costs():
    return [
        CostPlugin("sqrt_cost", "NaN left of x = -5", {}, build_cost),
        CostPlugin("edge_cost", "NaN left of x = -5, minimum beyond it", {}, build_edge_cost),
    ]
"""

# An acrobot written as a new user would (two links, the torque at the elbow only, q = 0 hanging
# down) with a cost that brings the tip up: an underactuated system whose TO phases fail in every way
# a real plugin's do (fatrop's line search, diverged policy warm starts, solves that never return).
ACROBOT_SOURCE = """
import math

import casadi as ca

from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin, Dynamics, SystemPlugin

TASK = {
    "dt": 0.05,
    "horizon": 100,
    "integrator": "semi_implicit_euler",
    "sampling_low": [-math.pi, -math.pi, -4.0, -4.0],
    "sampling_high": [math.pi, math.pi, 4.0, 4.0],
    "control_max": [4.0],
}


def build_acrobot(options):
    # Unit masses and lengths, centres of mass at mid-link, thin-rod inertias, g = 9.81.
    m, l, c, inertia, g = 1.0, 1.0, 0.5, 1.0 / 12.0, 9.81
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    d11 = m * c**2 + m * (l**2 + c**2 + 2 * l * c * ca.cos(q2)) + 2 * inertia
    d12 = m * (c**2 + l * c * ca.cos(q2)) + inertia
    d22 = m * c**2 + inertia
    coriolis1 = -m * l * c * ca.sin(q2) * (w2**2 + 2 * w1 * w2)
    coriolis2 = m * l * c * ca.sin(q2) * w1**2
    gravity2 = m * c * g * ca.sin(q1 + q2)
    gravity1 = (m * c + m * l) * g * ca.sin(q1) + gravity2
    r1, r2 = -coriolis1 - gravity1, u[0] - coriolis2 - gravity2
    det = d11 * d22 - d12**2
    accelerations = ca.vertcat((d22 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det)
    f = ca.Function("f", [x, u], [ca.vertcat(w1, w2, accelerations)], ["x", "u"], ["x_dot"])
    tip = ca.vertcat(l * ca.sin(q1) + l * ca.sin(q1 + q2), -l * ca.cos(q1) - l * ca.cos(q1 + q2))
    return Dynamics(
        state_names=("q1", "q2", "w1", "w2"),
        control_names=("tau",),
        continuous=f,
        second_order=True,
        end_effector=ca.Function("p", [x], [tip], ["x"], ["p"]),
        angle_states=("q1", "q2"),
    )


def build_tip_up(system, options):
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    miss = system.end_effector(x) - ca.DM([0.0, 2.0])
    ratio = u / ca.DM(list(system.control_max))
    effort = 0.01 * ca.sumsqr(ratio) + ca.sum1(ratio**10)  # quadratic, and steep past the bound
    return Cost(
        name="tip_up",
        running=ca.Function("l", [x, u], [ca.sumsqr(miss) + effort]),
        terminal=ca.Function("l_T", [x], [10.0 * ca.sumsqr(miss)]),
    )


@hookimpl
def cacto_register_systems():
    return [SystemPlugin("acrobot", "acrobot, elbow torque", {}, build_acrobot, task_defaults=TASK)]


@hookimpl
def cacto_register_costs():
    return [CostPlugin("tip_up", "the acrobot's tip straight up", {}, build_tip_up)]
"""
