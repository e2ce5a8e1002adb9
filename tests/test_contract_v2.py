"""Contract v2: plugins that cannot stop unrelated commands, costs checked against their own system,
build failures as one line, the autoload switches.

Third-party plugins are written as throw-away distributions on ``sys.path`` (``fake_plugins``).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_plugins import write_distribution
from typer.testing import CliRunner

from cacto_cli import plugins
from cacto_cli.building import system_from_plugin
from cacto_cli.config import load_config
from cacto_cli.contracts import Ellipse, Marker
from cacto_cli.errors import UserInputError

REPO = Path(__file__).resolve().parents[1]
QUICKSTART = REPO / "plugins" / "quickstart.yaml"

# A 4-state system (a cart with a pole-mass option that the build divides by) and a cost that reads
# x[3], the state only a 4-state system has.
FOUR_STATE_PLUGIN = """
import casadi as ca
import numpy as np
from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin, Dynamics, SystemPlugin

TASK = {
    "dt": 0.1, "horizon": 10, "sampling_low": [-1.0, -1.0, -1.0, 2.0],
    "sampling_high": [1.0, 1.0, 1.0, 4.0], "state_scale": [1.0, 1.0, 1.0, 1.0], "control_max": [1.0],
}


def build_cart(options):
    inverse = 1.0 / (options["pole_mass"] - 0.5)  # ZeroDivisionError for pole_mass = 0.5
    x, u, dt = ca.SX.sym("x", 4), ca.SX.sym("u", 1), ca.SX.sym("dt")
    x_next = ca.vertcat(x[0] + dt * x[2], x[1] + dt * x[3], x[2] + dt * u[0], x[3] - dt * inverse * x[1])
    return Dynamics(
        state_names=("p", "q", "v", "w"), control_names=("f",),
        discrete=ca.Function("f", [x, u, dt], [x_next]), end_effector=ca.Function("p", [x], [x[0:2]]),
    )


def build_speed_cost(system, options):
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    # x[3] exists only in a 4-state system; log(x[3] - shift) is NaN at the box centre for shift >= 3.
    log_w = ca.log(x[3] - options["shift"])
    running = ca.Function("l", [x, u], [log_w + ca.sumsqr(x) + ca.sumsqr(u)])
    return Cost("speed", running, ca.Function("l_T", [x], [log_w]))


@hookimpl
def cacto_register_systems():
    options = {"pole_mass": 1.0}
    return [SystemPlugin("cart4", "a 4-state test system", options, build_cart, task_defaults=TASK)]


@hookimpl
def cacto_register_costs():
    return [CostPlugin("speed", "a cost that reads x[3]", {"shift": 0.0}, build_speed_cost)]
"""


def _system_plugin(name: str, label: str) -> str:
    return f"""
from cacto_cli import hookimpl
from cacto_cli.contracts import SystemPlugin


def build(options):
    raise AssertionError("never built in these tests")


@hookimpl
def cacto_register_systems():
    return [SystemPlugin({name!r}, "from {label}", {{}}, build)]
"""


@pytest.fixture(autouse=True)
def fresh_registry(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    monkeypatch.delenv("CACTO_DISABLE_PLUGINS", raising=False)
    before = set(sys.modules)
    plugins.clear_registry_cache()
    yield
    plugins.clear_registry_cache()
    for name in set(sys.modules) - before:
        if name.startswith("v2_"):
            del sys.modules[name]


def install(root: Path, monkeypatch: pytest.MonkeyPatch, source: str, module: str, entry: str) -> None:
    write_distribution(root, source, dist=f"{module}_dist", module=module, entry_name=entry)
    monkeypatch.syspath_prepend(str(root))
    plugins.clear_registry_cache()


def cli():
    from cacto_cli.app import app

    return app


def solve_quickstart() -> object:
    return CliRunner().invoke(
        cli(), ["solve", str(QUICKSTART), "--x0", "2,0,0,0", "--set", "task.horizon=10"]
    )


# --- a broken plugin stops nothing that does not use it -------------------------------------------


def test_a_plugin_that_fails_to_import_does_not_affect_the_builtins(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, "raise RuntimeError('half-installed')\n", "v2_broken", "broken")
    result = solve_quickstart()
    assert result.exit_code == 0, result.output
    listed = CliRunner().invoke(cli(), ["systems", "--json"])
    assert listed.exit_code == 0, listed.output
    rows = {row["name"]: row for row in json.loads(listed.stdout)}
    assert rows["broken"]["status"] == "broken: failed to import: RuntimeError: half-installed"
    assert rows["double_integrator"]["status"] == "ok"


def test_a_plugin_that_breaks_the_contract_does_not_affect_the_builtins_and_using_it_is_exit_2(
    tmp_path, monkeypatch
) -> None:
    source = FOUR_STATE_PLUGIN.replace("[x[0:2]]", "[x[0:3]]")  # a 3-D end effector is fine ...
    source = source.replace("x[3] - dt * inverse * x[1])", "x[3])[0:3]")
    assert "[0:3]" in source  # ... a 3-D x_next is not
    install(tmp_path, monkeypatch, source, "v2_bad", "bad")
    assert solve_quickstart().exit_code == 0
    config = tmp_path / "bad.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n")
    result = CliRunner().invoke(cli(), ["solve", str(config), "--x0", "0,0,0,3"])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0] == (
        f"error: {config}: system: plugin 'bad': system 'cart4' refused: discrete dynamics output 0 "
        "must have shape (4, 1), got (3, 1)"
    )
    rows = {r["name"]: r for r in json.loads(CliRunner().invoke(cli(), ["systems", "--json"]).stdout)}
    assert rows["cart4"]["status"].startswith(
        "broken: plugin 'bad': system 'cart4' refused: discrete dynamics output 0"
    )


# --- duplicate names name both providers ----------------------------------------------------------


def test_two_third_party_plugins_with_one_name_name_both(tmp_path, monkeypatch) -> None:
    install(tmp_path / "a", monkeypatch, _system_plugin("twin", "a"), "v2_twin_a", "twin_a")
    install(tmp_path / "b", monkeypatch, _system_plugin("twin", "b"), "v2_twin_b", "twin_b")
    registry = plugins.get_registry()
    with pytest.raises(UserInputError) as info:
        registry.system("twin")
    message = str(info.value)
    assert "system 'twin' cannot be used: system 'twin' is provided by both" in message
    assert "v2_twin_a (v2_twin_a_dist 0.1)" in message and "v2_twin_b (v2_twin_b_dist 0.1)" in message
    assert "CACTO_DISABLE_PLUGINS" in message
    # Leaving one of them out makes the other one the system of that name.
    monkeypatch.setenv("CACTO_DISABLE_PLUGINS", "twin_b")
    entry = plugins.get_registry().entry("system", "twin")
    assert entry.module == "v2_twin_a" and entry.problem == ""


def test_a_third_party_reusing_a_builtin_name_names_both_and_the_builtin_stays(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, _system_plugin("dubins", "x"), "v2_clash", "clash")
    registry = plugins.get_registry()
    assert registry.systems["dubins"].module == "cacto_plugins.systems"
    (refused,) = registry.refused
    assert refused.problem.startswith("system 'dubins' is provided by both cacto_plugins.systems (cacto ")
    assert "and v2_clash (v2_clash_dist 0.1); the built-in is used, this one is ignored" in refused.problem
    listed = json.loads(CliRunner().invoke(cli(), ["systems", "--json"]).stdout)
    statuses = [row["status"] for row in listed if row["name"] == "dubins"]
    assert statuses[0] == "ok" and statuses[1].startswith("broken: system 'dubins' is provided by both")


# --- a cost is built for and checked against the system it is paired with -------------------------


def test_a_cost_for_a_four_state_system_validates_against_that_system(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    config = tmp_path / "four.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n")
    loaded = load_config(config)
    x, u = np.array([0.1, 0.2, 0.3, 3.0]), np.array([0.5])
    expected = np.log(3.0) + float(x @ x) + 0.25
    assert float(loaded.cost.running(x, u)) == pytest.approx(expected, rel=1e-12)
    # The same cost with a built-in 4-state system works too ...
    config.write_text(
        "system:\n  name: double_integrator\n  horizon: 10\ncost:\n  name: speed\n  shift: -10.0\n"
    )
    assert load_config(config).system.n == 4
    # ... and with a 2-state one it is a one-line error naming the system it was paired with.
    config.write_text("system:\n  name: single_integrator\ncost:\n  name: speed\n")
    with pytest.raises(UserInputError) as info:
        load_config(config)
    message = str(info.value)
    assert message.startswith(f"{config}: cost: plugin 'four': cost 'speed' failed to build: ")
    assert "(building it for system 'single_integrator')" in message and "\n" not in message


def test_a_nan_cost_names_the_system_actually_used(tmp_path, monkeypatch) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    config = tmp_path / "four.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n  shift: 3.5\n")
    with pytest.raises(UserInputError) as info:
        load_config(config)
    assert str(info.value) == (
        f"{config}: cost.shift: plugin 'four': cost 'speed' refused with shift=3.5: running cost is not "
        "finite at the sample point of system 'cart4' (p=0, q=0, v=0, w=3)"
    )


# --- every build failure is exit 2 with one line naming the plugin and the option -----------------


def test_a_build_that_raises_for_a_non_default_option_is_exit_2_naming_plugin_and_option(
    tmp_path, monkeypatch
) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    config = tmp_path / "four.yaml"
    config.write_text("system:\n  name: cart4\ncost:\n  name: speed\n")
    ok = CliRunner().invoke(cli(), ["solve", str(config), "--x0", "0,0,0,3"])
    assert ok.exit_code == 0, ok.output
    result = CliRunner().invoke(
        cli(), ["solve", str(config), "--x0", "0,0,0,3", "--set", "system.pole_mass=0.5"]
    )
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert lines == [
        f"error: {config}: system.pole_mass: plugin 'four': system 'cart4' failed to build with "
        "pole_mass=0.5: ZeroDivisionError: float division by zero"
    ]


# --- the autoload switches ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "loaded"), [("1", False), ("true", False), ("0", True), ("false", True), ("", True)]
)
def test_autoload_switch_values(tmp_path, monkeypatch, value: str, loaded: bool) -> None:
    install(tmp_path, monkeypatch, FOUR_STATE_PLUGIN, "v2_four", "four")
    monkeypatch.setenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", value)
    registry = plugins.get_registry()
    assert ("cart4" in registry.systems) is loaded
    assert ("four" in registry.skipped) is not loaded
    assert "dubins" in registry.systems


def test_an_unknown_autoload_value_is_exit_2(monkeypatch) -> None:
    monkeypatch.setenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", "maybe")
    result = CliRunner().invoke(cli(), ["systems"])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        "error: CACTO_DISABLE_PLUGIN_AUTOLOAD='maybe': expected 1 (only the built-in plugins) or 0 "
        "(every plugin)"
    )


def test_loading_the_registry_builds_no_system(tmp_path, monkeypatch) -> None:
    """No plugin is built (and no adam-robotics imported) until a command uses it."""
    install(tmp_path, monkeypatch, _system_plugin("never_built", "x"), "v2_lazy", "lazy")
    registry = plugins.get_registry()
    assert "never_built" in registry.systems and "ur5" in registry.systems
    assert registry.systems["never_built"].status == "ok"  # its build would raise
    load_config(QUICKSTART)


def test_a_builtin_config_does_not_import_the_robot_dependencies() -> None:
    import os
    import subprocess

    code = (
        "import sys; from cacto_cli.config import load_config; from cacto_cli.plugins import get_registry; "
        f"load_config({str(QUICKSTART)!r}); get_registry().systems['ur5']; "
        "print(sorted(m for m in ('adam', 'pinocchio.casadi', 'urdf_parser_py') if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


# --- options typed by a schema: nested values checked by the framework ----------------------------

OBSTACLE_CASES = {
    "negative-axis": ("{center: [0, 0], a: -1, b: 2}", "cost.obstacles[0].a: must be > 0, got -1"),
    "not-a-number": ("{center: [0, 0], a: x, b: 2}", "cost.obstacles[0].a: expected a number, got 'x'"),
    "unknown-key": (
        "{center: [0, 0], a: 1, b: 2, radius: 3}",
        "cost.obstacles[0].radius: unknown key",
    ),
    "missing-key": ("{center: [0, 0], a: 1}", "cost.obstacles[0].b: missing"),
    "short-center": (
        "{center: [0], a: 1, b: 2}",
        "cost.obstacles[0].center: expected a list of 2 numbers, got [0]",
    ),
    "not-a-mapping": ("3", "cost.obstacles[0]: expected a mapping, got 3"),
}


@pytest.mark.parametrize("case", sorted(OBSTACLE_CASES))
def test_nested_options_are_checked_by_the_schema(tmp_path, case: str) -> None:
    item, expected = OBSTACLE_CASES[case]
    config = tmp_path / "c.yaml"
    config.write_text(
        f"system:\n  name: double_integrator\ncost:\n  name: reach_avoid\n  obstacles:\n    - {item}\n"
    )
    with pytest.raises(UserInputError) as info:
        load_config(config)
    assert str(info.value) == f"{config}: {expected}"
    # At the command line: exit 2, that line.
    result = CliRunner().invoke(cli(), ["solve", str(config), "--x0", "1,0,0,0"])
    assert result.exit_code == 2
    assert result.stderr.strip() == f"error: {config}: {expected}"


def test_schema_options_keep_the_stored_form_and_reach_build_typed(tmp_path) -> None:
    from cacto_plugins.costs import Obstacle, ReachAvoidOptions

    config = tmp_path / "c.yaml"
    config.write_text(
        "system:\n  name: double_integrator\n  horizon: 10\ncost:\n  name: reach_avoid\n  w_d: 50\n"
        "  obstacles:\n    - {center: [1, 2], a: 6, b: 10}\n"
    )
    loaded = load_config(config)
    cost = loaded.data["cost"]
    # Stored as written (a hash of an existing run does not move), top-level floats as floats.
    assert cost["obstacles"] == [{"center": [1, 2], "a": 6, "b": 10}]
    assert isinstance(cost["w_d"], float) and cost["w_d"] == 50.0
    options = {k: v for k, v in cost.items() if k != "name"}
    typed = plugins.get_registry().cost("reach_avoid").build_input(options)
    assert isinstance(typed, ReachAvoidOptions)
    assert typed.obstacles == [Obstacle((1.0, 2.0), 6.0, 10.0)] and typed.goal == (-7.0, 0.0)
    # The cost built from it is the one of the same obstacle given as floats.
    config.write_text(config.read_text().replace("[1, 2], a: 6, b: 10", "[1.0, 2.0], a: 6.0, b: 10.0"))
    again = load_config(config)
    x, u = np.array([1.5, 2.5, 0.0, 0.0]), np.array([0.1, 0.2])
    assert float(again.cost.running(x, u)) == float(loaded.cost.running(x, u))


def test_systems_name_shows_schema_options_with_types_and_help() -> None:
    result = CliRunner().invoke(cli(), ["systems", "reach_avoid", "--json"])
    assert result.exit_code == 0, result.output
    detail = json.loads(result.stdout)
    assert detail["kind"] == "cost" and detail["provider"].startswith("cacto_plugins.costs (cacto ")
    assert detail["options"]["w_u"] == {
        "default": 10.0,
        "type": "float",
        "rule": "> 0",
        "help": "weight of the control effort; the bound penalty has weight 1/w_u",
    }
    assert detail["options"]["obstacles"]["type"] == "list of Obstacle"
    assert detail["options"]["goal"]["type"] == "(float, float)"


# --- cacto_cli.testing: the contract test for plugin authors --------------------------------------

EXAMPLE = REPO / "examples" / "plugin-pendulum"


def _double_integrator_with(dynamics_of) -> object:
    """The built-in double integrator whose discrete step f(x, u, dt) ``dynamics_of(f)`` replaces."""
    import dataclasses

    from cacto_plugins.systems import DOUBLE_INTEGRATOR

    def build(options):
        dynamics = DOUBLE_INTEGRATOR.build(options)
        return dataclasses.replace(dynamics, discrete=dynamics_of(dynamics.discrete))

    return dataclasses.replace(DOUBLE_INTEGRATOR, build=build)


def test_the_contract_test_catches_a_wrong_jacobian() -> None:
    import casadi as ca

    from cacto_cli.testing import ContractViolation, check_system

    def with_wrong_jacobian(step):
        # The right values, with a hand-written Jacobian that has 0.5 where dt = 0.05 belongs.
        x, u, dt, out = ca.MX.sym("x", 4), ca.MX.sym("u", 2), ca.MX.sym("dt"), ca.MX.sym("out", 4)
        a = np.eye(4)
        a[0, 2] = a[1, 3] = 0.5
        b = np.vstack([np.zeros((2, 2)), 0.05 * np.eye(2)])
        jac = ca.Function(
            "jac_f",
            [x, u, dt, out],
            [ca.DM(a), ca.DM(b), ca.DM.zeros(4, 1)],
            ["x", "u", "dt", "out_o0"],
            ["jac_o0_x", "jac_o0_u", "jac_o0_dt"],
        )
        options = {"custom_jacobian": jac, "jac_penalty": 0, "never_inline": True}
        return ca.Function("f", [x, u, dt], [step(x, u, dt)], ["x", "u", "dt"], ["o0"], options)

    plugin = _double_integrator_with(with_wrong_jacobian)
    with pytest.raises(ContractViolation) as info:
        check_system(plugin)
    message = str(info.value)
    assert message.startswith("dynamics: ∂dynamics/∂x[0, 2] from its own derivative (MX) is 0.5, ")
    assert "finite differences give 0.05" in message
    # The same system with CasADi's own derivative passes.
    from cacto_plugins.systems import DOUBLE_INTEGRATOR

    assert check_system(DOUBLE_INTEGRATOR).n == 4


def test_the_contract_test_catches_dynamics_not_finite_inside_the_box() -> None:
    import casadi as ca

    from cacto_cli.testing import ContractViolation, check_system

    def with_sqrt(step):
        x, u, dt = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("dt")
        return ca.Function("f", [x, u, dt], [step(x, u, dt) + ca.sqrt(x[0])])  # NaN for x < 0

    with pytest.raises(ContractViolation, match=r"dynamics is not finite at x=\[-"):
        check_system(_double_integrator_with(with_sqrt))


def test_the_contract_test_catches_a_failing_solve() -> None:
    import dataclasses

    import casadi as ca

    from cacto_cli.contracts import Cost
    from cacto_cli.testing import ContractViolation, check_short_solve
    from cacto_plugins.systems import DOUBLE_INTEGRATOR

    system = system_from_plugin(DOUBLE_INTEGRATOR)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    unbounded = Cost(
        "unbounded", ca.Function("l", [x, u], [-u[0] - ca.sumsqr(x)]), ca.Function("l_T", [x], [0])
    )
    with pytest.raises(ContractViolation, match=r"a 5-step solve of 'double_integrator' with 'unbounded'"):
        check_short_solve(dataclasses.replace(system, horizon=5), unbounded, 5)


def test_the_example_plugin_passes_its_contract_tests(monkeypatch) -> None:
    import importlib.util

    monkeypatch.syspath_prepend(str(EXAMPLE))
    for name in [m for m in sys.modules if m.startswith("cacto_pendulum")]:
        monkeypatch.delitem(sys.modules, name)
    spec = importlib.util.spec_from_file_location("example_contract", EXAMPLE / "tests" / "test_contract.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.PENDULUM.schema is not None  # the example is the v2 one of this tree
    for cls in (module.TestPendulumContract, module.TestHeavyPendulumContract):
        case = cls()
        case.test_system_contract()
        case.test_cost_contract()
        case.test_short_solve()
    module.test_check_plugin_reports_what_it_checked()


def test_an_end_effector_of_any_dimension_is_accepted() -> None:
    import dataclasses

    import casadi as ca

    from cacto_cli.contract_checks import validate_system
    from cacto_cli.evaluation.plotting import end_effector_path
    from cacto_plugins.systems import DOUBLE_INTEGRATOR

    system = system_from_plugin(DOUBLE_INTEGRATOR)
    x = ca.SX.sym("x", 4)
    for rows in (1, 3):
        p = ca.Function("p", [x], [x[0:rows]])
        built = validate_system(dataclasses.replace(system, end_effector=p))
        states = np.arange(8.0).reshape(2, 4)
        expected = states[:, :2] if rows == 3 else np.column_stack([states[:, 0], np.zeros(2)])
        np.testing.assert_array_equal(end_effector_path(built, states), expected)


def test_hooks_get_a_context_and_may_leave_it_out(tmp_path, monkeypatch) -> None:
    source = """
from cacto_cli import hookimpl
from cacto_cli.contracts import SystemPlugin

SEEN = []


def build(options):
    raise AssertionError


@hookimpl
def cacto_register_systems(context):
    SEEN.append(context)
    return [SystemPlugin(f"ctx_v{context.contract_version}", "named by the context", {}, build)]
"""
    install(tmp_path, monkeypatch, source, "v2_context", "context")
    registry = plugins.get_registry()
    import cacto_cli

    module = sys.modules["v2_context"]
    assert [c.cacto_version for c in module.SEEN] == [cacto_cli.__version__]
    assert "ctx_v2" in registry.systems
    assert "dubins" in registry.systems  # the built-ins' hooks take no argument


# --- a cost as a sum of named weighted terms ------------------------------------------------------


def test_cost_sum_with_the_framework_control_limit_penalty() -> None:
    import casadi as ca

    from cacto_cli.contract_checks import validate_cost
    from cacto_cli.cost_terms import CostSum
    from cacto_plugins.systems import DOUBLE_INTEGRATOR

    system = system_from_plugin(DOUBLE_INTEGRATOR)  # control_max = (2, 2)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    speed = ca.Function("speed", [x, u], [ca.sumsqr(x[2:4])])
    position = ca.Function("position", [x], [ca.sumsqr(x[0:2])])
    cost = (
        CostSum(system)
        .add("speed", speed, weight=0.5)
        .add("position", weight=3.0, terminal=position)
        .add_control_limit_penalty(weight=2.0)
        .build("mine")
    )
    validate_cost(cost, system)
    assert [t.name for t in cost.terms] == ["speed", "position", "control_limit"]
    xv, uv = np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, -4.0])
    assert float(cost.running(xv, uv)) == pytest.approx(0.5 * 25.0 + 2.0 * (0.5**10 + 2.0**10), rel=1e-14)
    assert float(cost.terminal(xv)) == pytest.approx(3.0 * 5.0, rel=1e-14)
    with pytest.raises(Exception, match="added twice"):
        CostSum(system).add("speed", speed).add("speed", speed)


def test_terms_that_do_not_sum_to_the_cost_are_refused() -> None:
    import dataclasses

    from cacto_cli.contract_checks import validate_cost
    from cacto_cli.contracts import CostTerm, PluginContractError
    from cacto_cli.cost_terms import control_limit_penalty
    from cacto_plugins.costs import REACH_AVOID
    from cacto_plugins.systems import DUBINS

    system = system_from_plugin(DUBINS)
    cost = REACH_AVOID.build(system, REACH_AVOID.build_input(REACH_AVOID.defaults()))
    assert [t.name for t in cost.terms] == [
        "goal_distance", "goal_valley", "obstacles", "control_effort", "control_limit",
    ]  # fmt: skip
    validate_cost(cost, system)
    extra = CostTerm("extra", 1.0, control_limit_penalty(system))
    with pytest.raises(PluginContractError, match="the weighted running terms sum to"):
        validate_cost(dataclasses.replace(cost, terms=(*cost.terms, extra)), system)


def test_builtin_cost_terms_sum_to_the_cost_over_the_box() -> None:
    loaded = load_config(REPO / "plugins" / "dubins.yaml")
    system, cost = loaded.system, loaded.cost
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = rng.uniform(system.sampling_low, system.sampling_high)
        u = rng.uniform(-2 * system.control_max, 2 * system.control_max)
        running = sum(t.weight * float(t.running(x, u)) for t in cost.terms if t.running is not None)
        terminal = sum(t.weight * float(t.terminal(x)) for t in cost.terms if t.terminal is not None)
        assert running == pytest.approx(float(cost.running(x, u)), rel=1e-12, abs=1e-12)
        assert terminal == pytest.approx(float(cost.terminal(x)), rel=1e-12, abs=1e-12)


# --- a cost's geometry: plain shapes the framework draws ------------------------------------------


def test_reach_avoid_geometry_is_its_obstacles_and_goal_and_the_figures_draw_it() -> None:
    from cacto_cli.evaluation.plotting import draw_cost, pyplot

    loaded = load_config(REPO / "plugins" / "double_integrator.yaml")
    obstacles = loaded.data["cost"]["obstacles"]
    expected = tuple(Ellipse(tuple(o["center"]), o["a"], o["b"]) for o in obstacles)
    assert loaded.cost.geometry == (*expected, Marker((-7.0, 0.0)))
    plt = pyplot()
    fig, ax = plt.subplots()
    try:
        draw_cost(ax, loaded.cost)
        patches = [(p.center, p.width, p.height) for p in ax.patches]
        assert patches == [(tuple(o["center"]), o["a"], o["b"]) for o in obstacles]
        (star,) = ax.lines
        assert (
            star.get_marker() == "*" and list(star.get_xdata()) == [-7.0] and list(star.get_ydata()) == [0.0]
        )
    finally:
        plt.close(fig)


@pytest.mark.parametrize(
    ("shape", "needle"),
    [
        (Ellipse((0.0, 0.0), 0.0, 1.0), "geometry[0]: an Ellipse needs positive finite widths"),
        (Ellipse((0.0, float("nan")), 1.0, 1.0), "geometry[0] needs a finite (x, y) point"),
        (Marker((1.0, 2.0, 3.0)), "geometry[0] needs a finite (x, y) point"),  # type: ignore[arg-type]
        ("circle", "geometry[0] must be an Ellipse or a Marker, got str"),
    ],
)
def test_bad_geometry_is_refused_naming_the_shape(shape: object, needle: str) -> None:
    import dataclasses

    from cacto_cli.contract_checks import validate_cost
    from cacto_cli.contracts import PluginContractError

    loaded = load_config(QUICKSTART)
    with pytest.raises(PluginContractError, match=re.escape(needle)):
        validate_cost(dataclasses.replace(loaded.cost, geometry=(shape,)), loaded.system)
