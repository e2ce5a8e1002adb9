"""The plugin's tests: cacto's contract test on the pendulum and the tip-target cost.

Run with ``python -m pytest examples/plugin-pendulum/tests`` (with cacto and this package
importable). ``PluginContractTest`` builds the system with its defaults, checks shapes, finiteness
over the sampling box and the dynamics' Jacobians against finite differences, builds the cost for
the system, checks it the same way and runs one short trajectory optimization.
"""

from __future__ import annotations

from typing import ClassVar

from cacto_pendulum.plugin import PENDULUM, TIP_TARGET

from cacto_cli.testing import PluginContractTest, check_plugin


# --8<-- [start:contract]
class TestPendulumContract(PluginContractTest):
    system_plugin = PENDULUM
    cost_plugin = TIP_TARGET


class TestHeavyPendulumContract(PluginContractTest):
    """Non-default options are checked the same way."""

    system_plugin = PENDULUM
    cost_plugin = TIP_TARGET
    system_options: ClassVar[dict[str, object]] = {"mass": 3.0, "damping": 0.0}
    task: ClassVar[dict[str, object]] = {"control_max": [20.0], "integrator": "rk4", "substeps": 2}
    cost_options: ClassVar[dict[str, object]] = {"goal": [0.0, -1.0]}


def test_check_plugin_reports_what_it_checked() -> None:
    report = check_plugin(PENDULUM, TIP_TARGET, solve_horizon=20)
    assert report.system.state_names == ("theta", "omega")
    assert report.jacobian_error < 1e-6
    assert report.solve is not None and report.solve.success


# --8<-- [end:contract]
